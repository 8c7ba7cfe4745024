//! `meshflow reconstruct` in its default mode: the fitted surface
//! ([`meshflow_mesh::surface::reconstruct_surface`]) — a template with the cloud's topology
//! (or the icosphere, or the user's mesh) carried onto the points by a certified flow.
//! Every mesh it writes passes the exact checker; when none can, it says why and writes
//! nothing.
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context;
use meshflow_mesh::progress::Progress;
use meshflow_mesh::surface::{reconstruct_surface, Surface, SurfaceOptions, TopologyChoice};
use meshflow_mesh::{io, MeshError, PointCloud};

use super::reconstruct::{print_reconstructed, ReconstructArgs, TopologyArg};
use crate::interrupt::{self, EXIT_CANCELLED};

/// The options `args` ask for; the template mesh is read here.
fn options(args: &ReconstructArgs) -> anyhow::Result<SurfaceOptions> {
    let topology = match (&args.template, args.topology) {
        (Some(path), _) => {
            let mesh = io::read_mesh(path).with_context(|| format!("reading the template {}", path.display()))?;
            TopologyChoice::Template(mesh)
        }
        (None, TopologyArg::Auto) => TopologyChoice::Auto,
        (None, TopologyArg::Sphere) => TopologyChoice::Sphere,
    };
    let mut options = SurfaceOptions { topology, faces: args.faces, close_gaps: args.close_gaps, seed: args.seed, ..SurfaceOptions::default() };
    if let Some(seconds) = args.time_budget {
        options.time_budget = seconds;
    }
    Ok(options)
}

/// One progress line per tenth of the job on stderr (not with --json), until `done`.
fn watch(progress: Arc<Progress>, done: Arc<AtomicBool>, quiet: bool) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut shown = -1i32;
        while !quiet && !done.load(Ordering::Relaxed) {
            let tenth = (progress.fraction() * 10.0) as i32;
            if tenth > shown && tenth < 10 {
                eprintln!("meshflow: {:>3}%", tenth * 10);
                shown = tenth;
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    })
}

/// Reconstructs `points` (read from `args.input` in `read_ms`, reported beside the
/// reconstruction's own timings) and writes the result.
pub fn run(args: &ReconstructArgs, points: &PointCloud, kind: &str, read_ms: f64) -> anyhow::Result<()> {
    let options = options(args)?;
    let progress = Arc::new(Progress::new());
    interrupt::cancel_job(&progress);
    let done = Arc::new(AtomicBool::new(false));
    let watcher = watch(progress.clone(), done.clone(), args.json);
    let outcome = reconstruct_surface(&points.positions, &options, &progress);
    done.store(true, Ordering::Relaxed);
    watcher.join().ok();
    let surface = match outcome {
        Err(MeshError::Cancelled) => {
            eprintln!("meshflow: cancelled; {} was not written", args.output.display());
            std::process::exit(EXIT_CANCELLED);
        }
        other => other.with_context(|| format!("reconstructing {}", args.input.display()))?,
    };
    interrupt::finish_writing(|| write(&args.output, &surface))?;
    let r = &surface.report;
    if args.json {
        let summary = serde_json::json!({
            "input": args.input,
            "input_kind": kind,
            "input_points": points.len(),
            "read_ms": read_ms,
            "output": args.output,
            "mode": "surface",
            "vertices": surface.mesh.vertex_count(),
            "faces": surface.mesh.face_count(),
            "certified": r.certified,
            "surface": r,
            "report": surface.check.to_json(),
        });
        println!("{summary}");
    } else {
        print_reconstructed(args, points.len(), kind, &surface.mesh, r.timings.total_ms);
        println!("  topology {}: genus {}, {} shell(s) ({})", r.topology, r.genus, r.shells, r.genus_reason);
        if let Some(why) = &r.subdivision_stopped {
            println!("  {why}");
        }
        for (i, stage) in r.stages.iter().enumerate() {
            let f = &stage.flow;
            println!(
                "  stage {}: {} faces, {} steps ({} rejected), fit energy {:.3e} -> {:.3e}, stopped by {:?}, {:.2} s",
                i + 1,
                stage.faces,
                f.steps_accepted,
                f.steps_rejected,
                f.energy_start,
                f.energy_end,
                f.stopped_by,
                f.seconds
            );
        }
        let q = &r.quality;
        println!(
            "  triangles: smallest angle {:.1} deg, {:.2}% under 10 deg, edges {:.4}..{:.4}",
            q.min_angle_deg,
            100.0 * q.share_under_10deg,
            q.shortest_edge,
            q.longest_edge
        );
        println!("{}", surface.check.summary());
        println!("certified: closed, manifold, outward-oriented, no self-intersections");
    }
    Ok(())
}

/// An .obj gets the sphere UVs when the topology has them.
fn write(path: &Path, surface: &Surface) -> anyhow::Result<()> {
    let is_obj = path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("obj"));
    match (&surface.uvs, is_obj) {
        (Some(uvs), true) => io::write_mesh_uv_obj(path, &surface.mesh, uvs)?,
        _ => io::write_mesh(path, &surface.mesh)?,
    }
    Ok(())
}
