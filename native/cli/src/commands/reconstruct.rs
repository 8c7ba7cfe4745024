//! `meshflow reconstruct INPUT -o OUT.(obj|ply|stl)`: the user-facing path.
//! The input is a point cloud (.ply, .obj `v` lines, .xyz, .npy) or a mesh to re-mesh
//! (its surface is sampled).
//!
//! `--mode surface` (the default, [`super::surface`]): the fitted surface, with
//! `--topology auto|sphere` or `--template PATH` (a closed mesh of any genus), `--faces N`
//! and `--close-gaps X`; always certified, or nothing is written.
//!
//! `--mode preview`: the pretrained network alone (`--model`), instant; the result keeps
//! the icosphere template's faces and an .obj carries its sphere UVs. The checker's report
//! and the certification verdict are printed; an uncertified result is always announced on
//! stderr. `--mode network-fit` first fits the network's flow to this one cloud
//! (`meshflow_nmf::fit`) within `--time-budget` seconds and `--iterations` steps, then
//! certifies the fitted network's output the same way. Ctrl-C cancels every mode cleanly:
//! exit status 130 and no output file.
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::{io, sample, PointCloud};
use meshflow_nmf::network::checkpoint;
use meshflow_nmf::fit::{fit_with_observer, FitIteration, FitOptions, FitStats, DEFAULT_TIME_BUDGET};
use meshflow_nmf::reconstruct::{DEFAULT_ENCODER_POINTS, DEFAULT_TEMPLATE_LEVEL};
use meshflow_nmf::{reconstruct, NeuralMeshFlow, NmfError, ReconstructOptions, Reconstruction, Solver, Template};

use super::solver_args::SolverArgs;
use crate::interrupt::{self, EXIT_CANCELLED};

/// Surface samples taken from a mesh input before the encoder's resampling.
const MESH_INPUT_SAMPLES: usize = 10_000;
/// Exit status of a run cancelled with Ctrl-C (128 + SIGINT, as a shell reports it).

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Mode {
    /// The fitted surface: a template with the chosen topology flowed onto the points, certified
    Surface,
    /// The pretrained network alone: an instant, rough preview (genus 0)
    #[value(alias = "infer")]
    Preview,
    /// Fit the network's flow to this cloud first (per-shape optimisation), then reconstruct
    #[value(alias = "fit")]
    NetworkFit,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Surface => "surface",
            Mode::Preview => "preview",
            Mode::NetworkFit => "network-fit",
        }
    }
}

/// `--topology` of the surface mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TopologyArg {
    /// The genus and shells the points support (a template built from the cloud)
    Auto,
    /// Genus 0 from the icosphere: one vertex order, sphere UVs, morph targets
    Sphere,
}

#[derive(Args, Debug)]
pub struct ReconstructArgs {
    /// Point cloud (.ply, .obj, .xyz, .txt, .npy) or mesh (.obj, .ply, .stl) to re-mesh
    pub input: PathBuf,
    /// Output mesh (.obj with UVs, .ply or .stl)
    #[arg(short, long)]
    pub output: PathBuf,
    /// Preview / network-fit: weights, .safetensors (+ .json config) or an official torch
    /// checkpoint. Default: $MESHFLOW_MODEL, else the shipped models/nmf-small.safetensors
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Preview / network-fit: icosphere template level (4: 2562 vertices, the paper's test template)
    #[arg(long, default_value_t = DEFAULT_TEMPLATE_LEVEL)]
    pub template_level: u32,
    /// A closed template mesh instead of the icosphere: any genus in surface mode, genus 0
    /// for the network
    #[arg(long, conflicts_with_all = ["template_level", "topology"])]
    pub template: Option<PathBuf>,
    /// Surface mode: auto (the cloud's genus and shells) or sphere (genus 0, sphere UVs)
    #[arg(long, value_enum, default_value = "auto")]
    pub topology: TopologyArg,
    /// Surface mode: face budget of the result
    #[arg(long, default_value_t = meshflow_mesh::surface::DEFAULT_FACES, value_name = "N")]
    pub faces: usize,
    /// Surface mode, auto topology: close gaps and holes up to this width (input units;
    /// default: derived from the point spacing)
    #[arg(long, value_name = "WIDTH")]
    pub close_gaps: Option<f32>,
    /// Points fed to the encoder (the input is resampled to this count)
    #[arg(long, default_value_t = DEFAULT_ENCODER_POINTS)]
    pub encoder_points: usize,
    /// Seed of the resampling
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Re-solves with a stricter solver allowed when the mesh is not clean
    #[arg(long, default_value_t = 3)]
    pub max_rounds: usize,
    #[command(flatten)]
    pub solver: SolverArgs,
    /// Exit with status 1 when the result could not be certified
    #[arg(long)]
    pub require_certified: bool,
    /// Print one JSON object instead of the human-readable report
    #[arg(long)]
    pub json: bool,
    /// surface: the fitted surface; preview: the pretrained network alone; network-fit:
    /// optimise the network's flow on this cloud first
    #[arg(long, value_enum, default_value = "surface")]
    pub mode: Mode,
    /// Seconds of fitting allowed (surface: 8, network-fit: 30)
    #[arg(long, value_name = "SECONDS")]
    pub time_budget: Option<f64>,
    /// Network-fit: optimisation steps allowed (default: no limit; whichever budget ends first stops the fit)
    #[arg(long, value_name = "N")]
    pub iterations: Option<usize>,
    /// Network-fit: Adam learning rate
    #[arg(long)]
    pub learning_rate: Option<f64>,
}

/// One progress line every this many seconds of fitting (and at the first step).
const PROGRESS_LINE_SECONDS: f64 = 2.0;

/// A mesh file with faces is re-meshed from surface samples; anything else is read as points.
fn read_input(path: &Path, seed: u64) -> anyhow::Result<(PointCloud, &'static str)> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    if matches!(ext.as_str(), "obj" | "ply" | "stl") {
        if let Ok(mesh) = io::read_mesh(path) {
            if mesh.face_count() > 0 {
                mesh.validate().with_context(|| format!("input mesh {}", path.display()))?;
                return Ok((sample::sample_surface(&mesh, MESH_INPUT_SAMPLES, seed), "mesh surface samples"));
            }
        }
    }
    Ok((io::read_points(path)?, "points"))
}

/// File name of the model this project trains and ships (`models/`, see MODEL_CARD.md).
pub const SHIPPED_MODEL: &str = "nmf-small.safetensors";

/// The places the shipped model is looked for, in order: `$MESHFLOW_MODEL`, a `models/`
/// folder beside the executable (an installed copy), and the repository's `models/`
/// (`target/release/meshflow` in a checkout, two levels below it).
pub fn default_model_candidates() -> Vec<PathBuf> {
    let mut candidates = Vec::new();
    if let Some(path) = std::env::var_os("MESHFLOW_MODEL") {
        candidates.push(PathBuf::from(path));
    }
    if let Some(dir) = std::env::current_exe().ok().and_then(|exe| exe.parent().map(Path::to_path_buf)) {
        candidates.push(dir.join("models").join(SHIPPED_MODEL));
        candidates.push(dir.join("../../models").join(SHIPPED_MODEL));
    }
    candidates
}

pub fn resolve_model(given: Option<&Path>, candidates: &[PathBuf]) -> anyhow::Result<PathBuf> {
    if let Some(path) = given {
        return Ok(path.to_path_buf());
    }
    if let Some(found) = candidates.iter().find(|p| p.is_file()) {
        return Ok(found.clone());
    }
    let tried: Vec<String> = candidates.iter().map(|p| p.display().to_string()).collect();
    bail!(
        "no model given and the shipped model was not found (looked in: {}): pass --model PATH \
         (a .safetensors file with its .json config, or an official NMF torch checkpoint) or set MESHFLOW_MODEL",
        tried.join(", ")
    )
}

pub fn run(args: ReconstructArgs) -> anyhow::Result<()> {
    let read = Instant::now();
    let (points, kind) = read_input(&args.input, args.seed)?;
    let read_ms = read.elapsed().as_secs_f64() * 1e3;
    if points.is_empty() {
        bail!("{} holds no points", args.input.display());
    }
    if args.mode == Mode::Surface {
        return super::surface::run(&args, &points, kind, read_ms);
    }
    let model_path = &resolve_model(args.model.as_deref(), &default_model_candidates())?;
    let loaded = checkpoint::load(model_path)?;
    let template = match &args.template {
        Some(path) => Template::from_file(path)?,
        None => Template::icosphere(args.template_level)?,
    };
    let solver: Solver = args.solver.solver();
    let options = ReconstructOptions {
        encoder_points: args.encoder_points,
        seed: args.seed,
        template,
        solver,
        dynamics: args.solver.dynamics(),
        max_certification_rounds: args.max_rounds,
        ..ReconstructOptions::default()
    };
    let progress = Arc::new(Progress::new());
    interrupt::cancel_job(&progress);
    let outcome = match args.mode {
        Mode::Surface => unreachable!("handled above"),
        Mode::Preview => {
            let model = NeuralMeshFlow::from_tensors(&loaded.config, loaded.tensors)?;
            reconstruct(&model, &points, &options, &progress).map(|r| (r, None))
        }
        Mode::NetworkFit => {
            let time_budget = args.time_budget.unwrap_or(DEFAULT_TIME_BUDGET);
            let mut fit_options = FitOptions {
                reconstruct: options,
                time_budget,
                max_iterations: args.iterations.unwrap_or(usize::MAX),
                seed: args.seed,
                ..FitOptions::default()
            };
            if let Some(rate) = args.learning_rate {
                fit_options.learning_rate = rate;
            }
            let quiet = args.json;
            let mut last_line: Option<Instant> = None;
            let mut report_iteration = |it: &FitIteration| {
                if quiet || last_line.is_some_and(|t| t.elapsed().as_secs_f64() < PROGRESS_LINE_SECONDS) {
                    return;
                }
                last_line = Some(Instant::now());
                let of = match args.iterations {
                    Some(n) => format!("/{n}"),
                    None => String::new(),
                };
                eprintln!(
                    "meshflow fit: iteration {}{of}, loss {:.4}e-3, {:.1} s of {:.0} s",
                    it.iteration,
                    it.loss * 1e3,
                    it.seconds,
                    time_budget
                );
            };
            if !quiet {
                eprintln!("meshflow fit: pretrained reconstruction, then fitting the flow (Ctrl-C cancels)");
            }
            fit_with_observer(&loaded, &points, &fit_options, &progress, &mut report_iteration)
                .map(|f| (f.reconstruction, Some(f.stats)))
        }
    };
    let (result, fit_stats): (Reconstruction, Option<FitStats>) = match outcome {
        Err(NmfError::Cancelled) => {
            eprintln!("meshflow: cancelled; {} was not written", args.output.display());
            std::process::exit(EXIT_CANCELLED);
        }
        other => other.with_context(|| format!("reconstructing {}", args.input.display()))?,
    };

    let is_obj = args.output.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("obj"));
    interrupt::finish_writing(|| {
        if is_obj {
            io::write_mesh_uv_obj(&args.output, &result.mesh, &result.uvs)
        } else {
            io::write_mesh(&args.output, &result.mesh)
        }
    })?;

    if args.json {
        let mut summary = result.to_json();
        let extra = serde_json::json!({
            "input": args.input,
            "input_kind": kind,
            "input_points": points.len(),
            "output": args.output,
            "vertices": result.mesh.vertex_count(),
            "faces": result.mesh.face_count(),
            "mode": args.mode.name(),
            "fit": fit_stats.as_ref().map(fit_json),
        });
        merge(&mut summary, extra);
        println!("{summary}");
    } else {
        print_reconstructed(&args, points.len(), kind, &result.mesh, result.timings.total_ms);
        print_attempts(&result);
        if let Some(stats) = &fit_stats {
            println!("{}", fit_summary(stats));
        }
        println!("{}", result.report.summary());
    }
    announce_certification(&result, args.json, args.require_certified);
    Ok(())
}

/// One line per solve of the certified path: solver, evaluations, time, and what was wrong.
/// The human-readable report's first line, the same for every mode.
pub fn print_reconstructed(args: &ReconstructArgs, points: usize, kind: &str, mesh: &meshflow_mesh::Mesh, total_ms: f64) {
    println!(
        "reconstructed {} ({points} {kind}) -> {}: {} vertices, {} faces in {total_ms:.0} ms",
        args.input.display(),
        args.output.display(),
        mesh.vertex_count(),
        mesh.face_count(),
    );
}

pub fn print_attempts(result: &Reconstruction) {
    for (i, a) in result.attempts.iter().enumerate() {
        let verdict = if a.defects.is_empty() { "clean".to_string() } else { a.defects.join("; ") };
        println!("  solve {}: {:?}, nfe {:?}, {:.0} ms: {verdict}", i + 1, a.solver, a.nfe, a.forward_ms);
    }
}

/// Says whether the result is certified; an uncertified result is always announced on
/// stderr, and ends the process with status 1 under `--require-certified`.
pub fn announce_certification(result: &Reconstruction, json: bool, require_certified: bool) {
    if result.certified {
        if !json {
            println!("certified: no self-intersections, no flipped faces, positive volume");
        }
    } else {
        eprintln!(
            "meshflow: warning: certification FAILED after {} re-solve(s): {}",
            result.certification_rounds,
            result.defects().join("; ")
        );
        if require_certified {
            std::process::exit(1);
        }
    }
}

/// Adds the fields of `extra` (a JSON object) to `summary` (another), replacing equal keys.
pub fn merge(summary: &mut serde_json::Value, extra: serde_json::Value) {
    if let (Some(summary), serde_json::Value::Object(extra)) = (summary.as_object_mut(), extra) {
        summary.extend(extra);
    }
}

/// The fit statistics in the JSON report (Chamfer-L2 in the input's unit sphere).
fn fit_json(stats: &FitStats) -> serde_json::Value {
    serde_json::to_value(stats).expect("fit statistics serialise")
}

fn fit_summary(stats: &FitStats) -> String {
    format!(
        "  fit: {} iterations in {:.1} s (stopped by the {}), Chamfer-L2 x1e3 {:.3} -> {:.3} ({:+.1}%), {:.3e} per second",
        stats.iterations,
        stats.seconds,
        stats.stopped_by.as_str(),
        stats.chamfer_before * 1e3,
        stats.chamfer_after * 1e3,
        100.0 * (stats.chamfer_after - stats.chamfer_before) / stats.chamfer_before,
        stats.improvement_per_second
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::forward::tests::{nmf_fixture, paper_solver, scratch};

    fn args(input: PathBuf, output: PathBuf, model: Option<PathBuf>) -> ReconstructArgs {
        ReconstructArgs {
            input,
            output,
            model,
            template_level: 3,
            template: None,
            topology: TopologyArg::Auto,
            faces: meshflow_mesh::surface::DEFAULT_FACES,
            close_gaps: None,
            encoder_points: 500,
            seed: 0,
            max_rounds: 1,
            solver: paper_solver(),
            require_certified: false,
            json: true,
            mode: Mode::Preview,
            time_budget: None,
            iterations: None,
            learning_rate: None,
        }
    }

    #[test]
    fn reconstructs_points_and_meshes_with_the_template_topology() {
        let out = scratch("points.obj");
        run(args(nmf_fixture("points.npy"), out.clone(), Some(nmf_fixture("nmf_small.pt")))).unwrap();
        let mesh = io::read_mesh(&out).unwrap();
        assert_eq!((mesh.vertex_count(), mesh.face_count()), (642, 1280));
        assert_eq!(mesh.triangles, Template::icosphere(3).unwrap().mesh().triangles);
        assert!(std::fs::read_to_string(&out).unwrap().lines().filter(|l| l.starts_with("vt ")).count() == 642);

        // A mesh input is re-meshed from its surface; a custom template sets the topology.
        let out = scratch("remeshed.stl");
        let mut a = args(nmf_fixture("template.obj"), out.clone(), Some(nmf_fixture("nmf_small.pt")));
        a.template = Some(nmf_fixture("template.obj"));
        run(a).unwrap();
        assert_eq!(io::read_mesh(&out).unwrap().face_count(), 320);
    }

    #[test]
    fn missing_model_and_unreadable_input_are_errors() {
        let nowhere = [scratch("no-such-model.safetensors")];
        let err = resolve_model(None, &nowhere).unwrap_err().to_string();
        assert!(err.contains("no model given") && err.contains("--model") && err.contains("no-such-model"), "{err}");
        let given = nmf_fixture("nmf_small.pt");
        assert_eq!(resolve_model(Some(&given), &nowhere).unwrap(), given);
        let shipped = [nowhere[0].clone(), given.clone()];
        assert_eq!(resolve_model(None, &shipped).unwrap(), given, "the first existing candidate is used");
        let err = run(args(nmf_fixture("missing.npy"), scratch("b.obj"), Some(nmf_fixture("nmf_small.pt"))))
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing.npy"), "{err}");
    }
}
