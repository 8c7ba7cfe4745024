//! Timings of the full check suite on icospheres of 20k, 80k, 330k and 1.3M
//! triangles (levels 5 to 8; levels 7 and 8 are subdivided here because the
//! template generator stops at 6), clean and with a few planted defects.
//!
//! `cargo run --release -p meshflow-mesh --example check_bench [-- REPEATS [MAX_LEVEL]]`
//! Prints wall time (the 2-core target) and process CPU time (robust to other load).
use std::collections::HashMap;
use std::time::Instant;

use meshflow_mesh::check::{check, CheckOptions};
use meshflow_mesh::icosphere::icosphere;
use meshflow_mesh::{Mesh, Vec3};

/// One 4-to-1 midpoint subdivision, midpoints projected onto the unit sphere.
fn subdivide(mesh: &Mesh) -> Mesh {
    let mut positions = mesh.positions.clone();
    let mut midpoint: HashMap<(u32, u32), u32> = HashMap::with_capacity(mesh.triangles.len() * 3 / 2);
    let mut mid = |a: u32, b: u32, positions: &mut Vec<Vec3>| {
        *midpoint.entry((a.min(b), a.max(b))).or_insert_with(|| {
            positions.push(((positions[a as usize] + positions[b as usize]) * 0.5).normalize());
            positions.len() as u32 - 1
        })
    };
    let mut triangles = Vec::with_capacity(mesh.triangles.len() * 4);
    for &[a, b, c] in &mesh.triangles {
        let (ab, bc, ca) = (mid(a, b, &mut positions), mid(b, c, &mut positions), mid(c, a, &mut positions));
        triangles.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
    }
    Mesh::new(positions, triangles)
}

fn sphere(level: u32) -> Mesh {
    let mut mesh = icosphere(level.min(6)).unwrap();
    for _ in 6..level {
        mesh = subdivide(&mesh);
    }
    mesh
}

/// A hole, a flipped face, a duplicate face and a second, piercing copy of a few faces.
fn with_defects(mesh: &Mesh) -> Mesh {
    let mut m = mesh.clone();
    m.triangles.swap_remove(0);
    m.triangles[1].swap(1, 2);
    m.triangles.push(m.triangles[2]);
    let base = m.positions.len() as u32;
    for f in 3..13 {
        let [a, b, c] = m.triangles[f];
        m.positions.extend([a, b, c].map(|v| m.positions[v as usize] * 0.999 + Vec3::splat(0.001)));
        let k = base + 3 * (f as u32 - 3);
        m.triangles.push([k, k + 1, k + 2]);
    }
    m
}

/// CPU time of the whole process (all threads), from /proc, in milliseconds.
fn cpu_ms() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return f64::NAN };
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(f64::NAN);
    // utime and stime, in clock ticks of 10 ms.
    (ticks(11) + ticks(12)) * 10.0
}

fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse::<u64>().ok().map(|kb| kb * 1024)
}

fn main() {
    let repeats: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(3);
    println!("threads: {}", rayon::current_num_threads());
    let max_level: u32 = std::env::args().nth(2).and_then(|a| a.parse().ok()).unwrap_or(8);
    for level in 5..=max_level {
        let clean = sphere(level);
        for (label, mesh) in [("clean", clean.clone()), ("defects", with_defects(&clean))] {
            let rss_before = peak_rss_bytes().unwrap_or(0);
            let mut best = f64::INFINITY;
            let mut cpu_best = f64::INFINITY;
            let mut report = None;
            for _ in 0..repeats {
                let (t, cpu) = (Instant::now(), cpu_ms());
                let r = check(&mesh, &CheckOptions::default()).unwrap();
                best = best.min(t.elapsed().as_secs_f64() * 1e3);
                cpu_best = cpu_best.min(cpu_ms() - cpu);
                report = Some(r);
            }
            let r = report.unwrap();
            let rss_after = peak_rss_bytes().unwrap_or(0);
            println!(
                "{:>8} triangles {:>7}: best of {repeats} {:8.1} ms wall, {:6.0} ms CPU | self-intersection {:7.1} ms | pairs {} boundary {} inconsistent {} duplicates {} ready {}",
                mesh.triangles.len(),
                label,
                best,
                cpu_best,
                r.timings_ms["self_intersection"],
                r.self_intersecting_pairs,
                r.boundary_edges,
                r.inconsistent_edges,
                r.duplicate_faces,
                r.soft_body_ready
            );
            let stages: Vec<String> = r.timings_ms.iter().map(|(k, v)| format!("{k} {v:.1}")).collect();
            println!("    stages (ms): {}", stages.join(", "));
            if rss_after > rss_before {
                println!("    peak RSS grew by {:.1} bytes/triangle", (rss_after - rss_before) as f64 / mesh.triangles.len() as f64);
            }
        }
    }
}
