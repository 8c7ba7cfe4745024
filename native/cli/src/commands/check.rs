//! `meshflow check MESH [--json] [--weld]`: the manifold and soft-body-readiness
//! report. The mesh is checked as it was read (a soup stays a soup) unless `--weld`
//! asks for an exact weld first, which is then reported too. Ctrl-C stops the weld and
//! the check within one checkpoint (exit 130, nothing printed).
use std::sync::Arc;

use clap::Args;
use meshflow_mesh::check::{check_with, CheckOptions};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::{io, weld, MeshError};

use crate::interrupt::{self, EXIT_CANCELLED};

#[derive(Args)]
pub struct CheckArgs {
    /// Mesh file (.obj, .ply, .stl)
    pub mesh: std::path::PathBuf,
    /// Print one JSON object instead of the human-readable report
    #[arg(long)]
    pub json: bool,
    /// Weld vertices at identical positions before checking (reported)
    #[arg(long)]
    pub weld: bool,
    /// Also count faces with an area below this fraction of the mean face area as
    /// degenerate (default: only exactly zero-area faces)
    #[arg(long, default_value_t = 0.0, value_name = "FRACTION")]
    pub degenerate_area: f64,
    /// Skip the self-intersection check (the verdict then cannot be "ready")
    #[arg(long)]
    pub no_self_intersections: bool,
}

pub fn run(args: CheckArgs) -> anyhow::Result<()> {
    if !(args.degenerate_area >= 0.0 && args.degenerate_area.is_finite()) {
        anyhow::bail!("--degenerate-area must be a finite fraction >= 0, got {}", args.degenerate_area);
    }
    // MeshError's message already names the file and the cause; converting it to a
    // plain message keeps anyhow from printing the cause a second time.
    let mesh = io::read_mesh(&args.mesh).map_err(|e| anyhow::anyhow!("{e}"))?;
    let progress = Arc::new(Progress::new());
    interrupt::cancel_job(&progress);
    let stop = || -> ! {
        eprintln!("meshflow: cancelled");
        std::process::exit(EXIT_CANCELLED)
    };
    let (mesh, weld_report) = if args.weld {
        let Ok((welded, report)) = weld::weld_exact_with(&mesh, &progress) else { stop() };
        (welded, Some(report))
    } else {
        (mesh, None)
    };
    let options = CheckOptions {
        degenerate_relative_area: args.degenerate_area,
        self_intersections: !args.no_self_intersections,
        collect_indices: false,
        ..CheckOptions::default()
    };
    let report = match check_with(&mesh, &options, &progress) {
        Err(MeshError::Cancelled) => stop(),
        other => other.map_err(|e| anyhow::anyhow!("{}: {e}", args.mesh.display()))?,
    };
    interrupt::job_done();
    if args.json {
        let mut json = report.to_json();
        if let (Some(w), Some(object)) = (weld_report, json.as_object_mut()) {
            object.insert(
                "weld".into(),
                serde_json::json!({
                    "vertices_before": w.vertices_before,
                    "vertices_after": w.vertices_after,
                    "merged": w.merged,
                    "collapsed_faces": w.collapsed_faces,
                }),
            );
        }
        println!("{json}");
    } else {
        println!("{}", args.mesh.display());
        if let Some(w) = weld_report {
            println!("welded exactly: {} -> {} vertices ({} merged)", w.vertices_before, w.vertices_after, w.merged);
        }
        println!("{}", report.summary());
    }
    Ok(())
}
