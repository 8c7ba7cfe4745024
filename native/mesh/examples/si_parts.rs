//! Where the self-intersection time goes (default level 8, 1.3M triangles): BVH
//! build, traversal alone, the whole check; median and best wall time and mean
//! process CPU time of N runs.
//!
//! `cargo run --release -p meshflow-mesh --example si_parts [-- LEVEL [N]]`;
//! `ONLY_BUILD=1` times the BVH build alone, `WHOLE=1` the whole check (for
//! `perf record` or callgrind); `MESH=path` reads the mesh from a file instead;
//! `WALLS=1` also prints every run's wall time in run order (the first run of a
//! process pays for faulting in fresh memory).
use std::collections::HashMap;
use std::time::Instant;

use meshflow_mesh::bvh::{face_boxes, Bvh};
use meshflow_mesh::check::geometry::{exactly_degenerate_mask, unwelded_and_canonical_vertices};
use meshflow_mesh::check::self_intersection;
use meshflow_mesh::icosphere::icosphere;
use meshflow_mesh::{Mesh, Vec3};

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

/// CPU time of the whole process (all threads), from /proc, in milliseconds.
fn cpu_ms() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return f64::NAN };
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (ticks(11) + ticks(12)) * 10.0
}

/// Median and best wall time of `n` runs, and the mean CPU time per run.
fn best<T>(n: usize, mut f: impl FnMut() -> T) -> (String, T) {
    let mut walls = Vec::with_capacity(n);
    let mut out = None;
    let cpu = cpu_ms();
    for _ in 0..n {
        let t = Instant::now();
        let r = f();
        walls.push(t.elapsed().as_secs_f64() * 1e3);
        out = Some(r);
    }
    if std::env::var("WALLS").is_ok() {
        eprintln!("walls in run order (ms): {walls:.0?}");
    }
    walls.sort_by(f64::total_cmp);
    let (median, best) = (walls[walls.len() / 2], walls[0]);
    (format!("{median:.1} ms median wall (best {best:.1}), {:.0} ms CPU", (cpu_ms() - cpu) / n as f64), out.unwrap())
}

fn main() {
    let level: u32 = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(8);
    let mut mesh = icosphere(level.min(6)).unwrap();
    for _ in 6..level {
        mesh = subdivide(&mesh);
    }
    if let Ok(path) = std::env::var("MESH") {
        mesh = meshflow_mesh::io::read_mesh(std::path::Path::new(&path)).unwrap();
    }
    let n: usize = std::env::args().nth(2).and_then(|a| a.parse().ok()).unwrap_or(10);
    if std::env::var("ONLY_BUILD").is_ok() {
        let (t, _) = best(n, || Bvh::over_faces(&mesh));
        println!("over_faces {t}");
        return;
    }
    let degenerate = exactly_degenerate_mask(&mesh);
    let canonical = unwelded_and_canonical_vertices(&mesh).1;
    if std::env::var("WHOLE").is_ok() {
        let (t, pairs) = best(n, || self_intersection::find_with(&mesh, &degenerate, canonical.as_deref()));
        println!("find_with {t} pairs {}", pairs.len());
        return;
    }
    let (t, boxes) = best(n, || face_boxes(&mesh));
    println!("face_boxes {t}");
    let (t, bvh) = best(n, || Bvh::build(&boxes));
    println!("build {t}");
    let (t, _) = best(n, || Bvh::over_faces(&mesh));
    println!("over_faces {t}");
    let (t, pairs) = best(n, || bvh.self_overlaps(|p, q| p ^ q == 1).len());
    println!("traversal, trivial accept {t} {pairs}");
    let (t, pairs) = best(n, || self_intersection::find_with(&mesh, &degenerate, canonical.as_deref()));
    println!("find_with (whole check: local copy, BVH, both passes) {t} pairs {}", pairs.len());
}
