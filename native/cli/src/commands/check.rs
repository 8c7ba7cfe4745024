//! `meshflow check MESH [--json] [--weld]`: the manifold and soft-body-readiness
//! report. The mesh is checked as it was read (a soup stays a soup) unless `--weld`
//! asks for an exact weld first, which is then reported too.
use clap::Args;
use meshflow_mesh::check::{check, CheckOptions};
use meshflow_mesh::{io, weld};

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
    let (mesh, weld_report) = if args.weld {
        let (welded, report) = weld::weld_exact(&mesh);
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
    let report = check(&mesh, &options).map_err(|e| anyhow::anyhow!("{}: {e}", args.mesh.display()))?;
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
