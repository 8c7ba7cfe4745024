//! `meshflow eval`: the paper's evaluation table for one method on one split
//! (definitions and quirks: docs/metrics.md).
//!
//! A method is either run here (`--method surface`: the default fitted surface, with
//! `--topology`, `--faces`, `--close-gaps`, `--time-budget` as `meshflow reconstruct` takes
//! them; `--method nmf`: the certified NMF reconstruction, optionally
//! followed by `--smooth N` Laplacian iterations; `--method mlp`: the MLP-deformation
//! baseline, uncertified) or given as a folder of meshes named `<shape id>.{obj,ply,stl}`
//! (`--method meshes`, e.g. Poisson or fitted NMF, with `--times` giving seconds per shape).
//! Inputs are the data set's points (`--inputs` overrides them with `<id>.npy` clouds, e.g.
//! the noisy sparse set); the ground truth is always the data set's 10,000 points + normals.
//!
//! Output: one JSON line per shape appended to `--out` (shapes already there are skipped, so
//! an interrupted run resumes), and a summary per genus class printed and written to
//! `--summary`. Metrics: [`meshflow_mesh::metrics`] (geometry) and the checker's
//! [`PaperMetrics`](meshflow_mesh::check::PaperMetrics) (manifoldness, computed on the raw mesh).
use std::collections::{BTreeMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use meshflow_mesh::check::{check, CheckOptions};
use meshflow_mesh::metrics::{geometric_metrics, PAPER_SAMPLES};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::surface::{reconstruct_surface, SurfaceOptions, TopologyChoice};
use meshflow_mesh::{io, smooth, Mesh, PointCloud, Vec3};
use meshflow_nmf::reconstruct::{prepare_input, reconstruct, ReconstructOptions};
use meshflow_nmf::train::dataset::{load_points, load_points_with_normals, split_ids};
use meshflow_nmf::train::flow::{deform, Arch};
use meshflow_nmf::NeuralMeshFlow;
use serde_json::{json, Value};

use super::reconstruct::TopologyArg;

#[derive(Clone, Copy, Debug, PartialEq, ValueEnum)]
pub enum Method {
    /// The default path: a template flowed onto the points, certified (--topology, --faces)
    Surface,
    /// Certified NMF reconstruction with --model (default: the shipped model)
    Nmf,
    /// The MLP-deformation baseline with --model (no ODE, not certified)
    Mlp,
    /// Meshes from --meshes DIR, named <id>.obj/.ply/.stl
    Meshes,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// The built data set (manifest.csv, splits/, points/)
    #[arg(long, default_value = ".cache/data")]
    pub data: PathBuf,
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Only the shape ids listed in this file (one a line), in the split's order
    #[arg(long)]
    pub ids: Option<PathBuf>,
    /// At most this many shapes
    #[arg(long)]
    pub limit: Option<usize>,
    #[arg(long, value_enum)]
    pub method: Method,
    /// Name written in each row (default: the method)
    #[arg(long)]
    pub label: Option<String>,
    /// Weights for nmf / mlp (nmf default: models/nmf-small.safetensors)
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Folder of predicted meshes (--method meshes)
    #[arg(long)]
    pub meshes: Option<PathBuf>,
    /// JSON object {id: seconds} of the time each mesh took (--method meshes)
    #[arg(long)]
    pub times: Option<PathBuf>,
    /// Folder of input clouds <id>.npy (N×3 or N×6 float32); default the data set's points
    #[arg(long)]
    pub inputs: Option<PathBuf>,
    /// Surface method: auto (the cloud's genus) or sphere (genus 0 from the icosphere)
    #[arg(long, value_enum, default_value = "auto")]
    pub topology: TopologyArg,
    /// Surface method: face budget
    #[arg(long, default_value_t = meshflow_mesh::surface::DEFAULT_FACES)]
    pub faces: usize,
    /// Surface method, auto topology: close gaps up to this width (unit-sphere units)
    #[arg(long)]
    pub close_gaps: Option<f32>,
    /// Surface method: seconds of fitting allowed per shape
    #[arg(long)]
    pub time_budget: Option<f64>,
    /// Laplacian smoothing iterations applied to the method's meshes (λ = 0.5)
    #[arg(long, default_value_t = 0)]
    pub smooth: u32,
    /// Write each predicted mesh here as <id>.obj
    #[arg(long)]
    pub save_meshes: Option<PathBuf>,
    /// Per-shape JSON lines (appended; shapes already present are skipped)
    #[arg(long)]
    pub out: PathBuf,
    /// Summary JSON (default: OUT with .summary.json)
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Samples per side for the geometric metrics
    #[arg(long, default_value_t = PAPER_SAMPLES)]
    pub samples: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// The manifest columns the tables need.
#[derive(Clone, Debug, Default)]
struct ShapeInfo {
    category: String,
    closed: bool,
    genus: Option<i64>,
    shells: Option<i64>,
}

fn read_manifest(data: &Path) -> anyhow::Result<BTreeMap<String, ShapeInfo>> {
    let path = data.join("manifest.csv");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no `{name}` column", path.display()))
    };
    let (id, category, closed, genus) = (column("id")?, column("category")?, column("closed")?, column("genus")?);
    // Older manifests have no shell count; right topology is then not judged.
    let shells = header.iter().position(|h| *h == "shells");
    let mut shapes = BTreeMap::new();
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').collect();
        let get = |i: usize| f.get(i).copied().unwrap_or("");
        shapes.insert(
            get(id).to_string(),
            ShapeInfo {
                category: get(category).to_string(),
                closed: get(closed).eq_ignore_ascii_case("true"),
                genus: get(genus).trim().parse().ok(),
                shells: shells.and_then(|i| get(i).trim().parse().ok()),
            },
        );
    }
    Ok(shapes)
}

fn genus_class(genus: Option<i64>) -> &'static str {
    match genus {
        Some(0) => "genus 0",
        Some(_) => "genus > 0",
        None => "genus unknown",
    }
}

/// Whether the output has the ground truth's topology: one closed manifold shell of the ground
/// truth's genus. Judged only where that genus is the genus of one closed shell (a closed,
/// one-shell source mesh); None elsewhere (open sources, several shells whose genus is summed
/// over overlapping parts, unions of convex parts).
fn right_topology(info: &ShapeInfo, single_closed_shell: bool, genus: Option<i64>) -> Option<bool> {
    match (info.closed, info.shells, info.genus) {
        (true, Some(1), Some(g)) => Some(single_closed_shell && genus == Some(g)),
        _ => None,
    }
}

fn to_vec3(flat: &[f32]) -> Vec<Vec3> {
    flat.chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2])).collect()
}

fn find_mesh(dir: &Path, id: &str) -> Option<PathBuf> {
    ["obj", "ply", "stl"].iter().map(|e| dir.join(format!("{id}.{e}"))).find(|p| p.is_file())
}

/// What a method produced for one shape.
struct Prediction {
    mesh: Mesh,
    seconds: f64,
    certified: Option<bool>,
}

struct Runner {
    method: Method,
    model: Option<NeuralMeshFlow>,
    options: ReconstructOptions,
    surface: SurfaceOptions,
    times: BTreeMap<String, f64>,
}

impl Runner {
    fn predict(&self, args: &EvalArgs, id: &str, input: &PointCloud) -> anyhow::Result<Prediction> {
        let start = Instant::now();
        let mut prediction = match self.method {
            Method::Surface => {
                let s = reconstruct_surface(&input.positions, &self.surface, &Progress::new())?;
                Prediction { mesh: s.mesh, seconds: 0.0, certified: Some(s.report.certified) }
            }
            Method::Nmf => {
                let model = self.model.as_ref().expect("loaded for nmf");
                let r = reconstruct(model, input, &self.options, &Progress::new())?;
                Prediction { mesh: r.mesh, seconds: 0.0, certified: Some(r.certified) }
            }
            Method::Mlp => {
                let model = self.model.as_ref().expect("loaded for mlp");
                let prepared = prepare_input(input, &self.options)?;
                let vertices = deform(
                    model,
                    &prepared.encoder_input,
                    &self.options.template.flat_vertices(),
                    1,
                    Arch::Mlp,
                )?;
                let positions = to_vec3(&vertices).into_iter().map(|p| p * prepared.scale + prepared.centre).collect();
                Prediction {
                    mesh: Mesh::new(positions, self.options.template.mesh().triangles.clone()),
                    seconds: 0.0,
                    certified: None,
                }
            }
            Method::Meshes => {
                let dir = args.meshes.as_ref().expect("checked");
                let path = find_mesh(dir, id).with_context(|| format!("no mesh {id}.obj/.ply/.stl in {}", dir.display()))?;
                let mesh = io::read_mesh(&path)?;
                Prediction { mesh, seconds: self.times.get(id).copied().unwrap_or(f64::NAN), certified: None }
            }
        };
        if self.method != Method::Meshes {
            prediction.seconds = start.elapsed().as_secs_f64();
        }
        if args.smooth > 0 {
            let t = Instant::now();
            prediction.mesh = smooth::laplacian(&prediction.mesh, args.smooth, 0.5);
            prediction.seconds += t.elapsed().as_secs_f64();
            // Smoothing changes the geometry the certificate was about.
            prediction.certified = None;
        }
        Ok(prediction)
    }
}

fn load_input(args: &EvalArgs, id: &str) -> anyhow::Result<PointCloud> {
    let path = match &args.inputs {
        Some(dir) => {
            let p = dir.join(format!("{id}.npy"));
            let cloud = io::read_points(&p).with_context(|| format!("input {}", p.display()))?;
            return Ok(PointCloud { positions: cloud.positions, normals: None });
        }
        None => args.data.join("points").join(format!("{id}.npy")),
    };
    Ok(PointCloud { positions: to_vec3(&load_points(&path)?), normals: None })
}

/// Every metric of one shape as a JSON row.
fn evaluate_shape(args: &EvalArgs, runner: &Runner, id: &str, info: &ShapeInfo, label: &str, input_name: &str) -> Value {
    let mut row = json!({
        "id": id,
        "method": label,
        "input": input_name,
        "category": info.category,
        "gt_closed": info.closed,
        "gt_genus": info.genus,
        "gt_shells": info.shells,
        "genus_class": genus_class(info.genus),
    });
    let result = (|| -> anyhow::Result<Value> {
        let input = load_input(args, id)?;
        let prediction = runner.predict(args, id, &input)?;
        if let Some(dir) = &args.save_meshes {
            io::write_mesh(&dir.join(format!("{id}.obj")), &prediction.mesh)?;
        }
        let gt_path = args.data.join("points").join(format!("{id}.npy"));
        let (xyz, normals) = load_points_with_normals(&gt_path)?;
        let truth = PointCloud { positions: to_vec3(&xyz), normals: Some(to_vec3(&normals)) };
        let g = geometric_metrics(&prediction.mesh, &truth, args.samples, args.seed)?;
        let report = check(&prediction.mesh, &CheckOptions { collect_indices: false, ..CheckOptions::default() })?;
        let single_closed_shell =
            report.shells == 1 && report.watertight && report.non_manifold_vertices == 0 && report.non_manifold_edges == 0;
        let q = &report.triangle_quality;
        Ok(json!({
            "chamfer_l2": g.chamfer_l2,
            "chamfer_x1e3": g.chamfer_l2 * 1e3,
            "normal_consistency": g.normal_consistency,
            "abs_normal_consistency": g.abs_normal_consistency,
            "precision": g.precision,
            "recall": g.recall,
            "fscore": g.fscore,
            "vertices": report.vertices,
            "faces": report.faces,
            "nm_vertices": report.non_manifold_vertices,
            "nm_edges_open3d": report.non_manifold_edges_open3d,
            "nm_face_pairs": report.nm_faces,
            "self_intersecting_pairs": report.self_intersecting_pairs,
            "nm_vertices_1e5": report.paper.nm_vertices_1e5,
            "nm_edges_1e5": report.paper.nm_edges_1e5,
            "nm_faces_percent": report.paper.nm_faces_percent,
            "self_intersection_percent": report.paper.self_intersection_percent,
            "shells": report.shells,
            "watertight": report.watertight,
            "genus": report.genus,
            "single_closed_shell": single_closed_shell,
            "right_topology": right_topology(info, single_closed_shell, report.genus),
            "min_angle_deg": q.min_angle_deg,
            "min_angle_p5_deg": q.min_angle_p5_deg,
            "min_angle_median_deg": q.min_angle_median_deg,
            "under_10_deg_percent": q.under_10_deg_percent,
            "edge_ratio_median": q.edge_ratio_median,
            "edge_ratio_p95": q.edge_ratio_p95,
            "longest_over_shortest_edge": q.longest_over_shortest_edge,
            "certified": prediction.certified,
            "seconds": prediction.seconds,
        }))
    })();
    match result {
        Ok(Value::Object(fields)) => row.as_object_mut().expect("object").extend(fields),
        Ok(_) => unreachable!("metrics are an object"),
        Err(e) => {
            row["error"] = json!(format!("{e:#}"));
        }
    }
    row
}

/// Mean of each numeric field, the share of rows that are single closed shells, and counts,
/// over all rows and per genus class. Failed rows count as failures, not as absent.
fn summarise(rows: &[Value]) -> Value {
    let fields = [
        "chamfer_x1e3",
        "normal_consistency",
        "abs_normal_consistency",
        "fscore",
        "nm_vertices_1e5",
        "nm_edges_1e5",
        "nm_faces_percent",
        "self_intersection_percent",
        "shells",
        "under_10_deg_percent",
        "min_angle_median_deg",
        "seconds",
    ];
    let group = |rows: Vec<&Value>| -> Value {
        let ok: Vec<&&Value> = rows.iter().filter(|r| r.get("error").is_none()).collect();
        let mut out = serde_json::Map::new();
        out.insert("shapes".into(), json!(rows.len()));
        out.insert("failed".into(), json!(rows.len() - ok.len()));
        for f in fields {
            let values: Vec<f64> = ok.iter().filter_map(|r| r[f].as_f64()).filter(|v| v.is_finite()).collect();
            let mean = if values.is_empty() { None } else { Some(values.iter().sum::<f64>() / values.len() as f64) };
            out.insert(f.into(), json!(mean));
        }
        let closed = ok.iter().filter(|r| r["single_closed_shell"].as_bool() == Some(true)).count();
        let percent = |n: usize| if rows.is_empty() { None } else { Some(100.0 * n as f64 / rows.len() as f64) };
        out.insert("single_closed_shell_percent".into(), json!(percent(closed)));
        let certified = ok.iter().filter(|r| r["certified"].as_bool() == Some(true)).count();
        out.insert("certified_percent".into(), json!(percent(certified)));
        // Over the rows where the ground truth's topology is known; a failed row counts as wrong.
        let judged = rows
            .iter()
            .filter(|r| r["gt_closed"] == true && r["gt_shells"] == 1 && !r["gt_genus"].is_null())
            .count();
        let right = ok.iter().filter(|r| r["right_topology"].as_bool() == Some(true)).count();
        out.insert("right_topology_judged".into(), json!(judged));
        out.insert(
            "right_topology_percent".into(),
            json!(if judged == 0 { None } else { Some(100.0 * right as f64 / judged as f64) }),
        );
        let with_nm = ok.iter().filter(|r| r["nm_vertices"].as_u64().unwrap_or(0) + r["nm_edges_open3d"].as_u64().unwrap_or(0) > 0).count();
        out.insert("shapes_with_nm_vertices_or_edges".into(), json!(with_nm));
        let with_si = ok.iter().filter(|r| r["self_intersecting_pairs"].as_u64().unwrap_or(0) > 0).count();
        out.insert("shapes_with_self_intersections".into(), json!(with_si));
        Value::Object(out)
    };
    let mut summary = serde_json::Map::new();
    summary.insert("all".into(), group(rows.iter().collect()));
    for class in ["genus 0", "genus > 0", "genus unknown"] {
        summary.insert(class.into(), group(rows.iter().filter(|r| r["genus_class"] == class).collect()));
    }
    Value::Object(summary)
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    if args.samples == 0 {
        bail!("--samples must be at least 1");
    }
    if args.method == Method::Meshes && args.meshes.is_none() {
        bail!("--method meshes needs --meshes DIR");
    }
    if let Some(dir) = &args.meshes {
        if !dir.is_dir() {
            bail!("--meshes {}: not a folder", dir.display());
        }
    }
    let manifest = read_manifest(&args.data)?;
    let mut ids = split_ids(&args.data, &args.split)?;
    if let Some(list) = &args.ids {
        let text = std::fs::read_to_string(list).with_context(|| format!("reading --ids {}", list.display()))?;
        let wanted: HashSet<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
        ids.retain(|id| wanted.contains(id.as_str()));
    }
    if let Some(n) = args.limit {
        ids.truncate(n);
    }
    let model = match args.method {
        Method::Nmf => {
            let path = args.model.clone().unwrap_or_else(|| PathBuf::from("models/nmf-small.safetensors"));
            Some(NeuralMeshFlow::load(&path).with_context(|| format!("loading {}", path.display()))?)
        }
        Method::Mlp => {
            let path = args.model.clone().context("--method mlp needs --model (e.g. .cache/models/mlp-small.safetensors)")?;
            Some(NeuralMeshFlow::load(&path).with_context(|| format!("loading {}", path.display()))?)
        }
        Method::Meshes | Method::Surface => None,
    };
    let times = match &args.times {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading --times {}", path.display()))?;
            serde_json::from_str(&text).with_context(|| format!("--times {}: expected {{id: seconds}}", path.display()))?
        }
        None => BTreeMap::new(),
    };
    let surface = SurfaceOptions {
        topology: match args.topology {
            TopologyArg::Auto => TopologyChoice::Auto,
            TopologyArg::Sphere => TopologyChoice::Sphere,
        },
        faces: args.faces,
        close_gaps: args.close_gaps,
        time_budget: args.time_budget.unwrap_or(meshflow_mesh::surface::DEFAULT_TIME_BUDGET),
        seed: args.seed,
    };
    let runner = Runner { method: args.method, model, options: ReconstructOptions::default(), surface, times };
    if let Some(dir) = &args.save_meshes {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let label = args.label.clone().unwrap_or_else(|| format!("{:?}", args.method).to_lowercase());
    let input_name = args.inputs.as_ref().map_or("clean".to_string(), |d| {
        d.file_name().map_or("custom".into(), |n| n.to_string_lossy().into_owned())
    });

    let mut rows: Vec<Value> = Vec::new();
    if args.out.is_file() {
        let text = std::fs::read_to_string(&args.out)?;
        rows = text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    }
    let done: HashSet<String> = rows.iter().filter_map(|r| r["id"].as_str().map(String::from)).collect();
    let mut out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&args.out)
        .with_context(|| format!("opening {}", args.out.display()))?;
    let todo: Vec<&String> = ids.iter().filter(|id| !done.contains(*id)).collect();
    eprintln!("meshflow eval: {label} on {} ({input_name}): {} shapes, {} already done", args.split, ids.len(), ids.len() - todo.len());
    for (k, id) in todo.iter().enumerate() {
        let info = manifest.get(*id).cloned().unwrap_or_default();
        let row = evaluate_shape(&args, &runner, id, &info, &label, &input_name);
        writeln!(out, "{row}")?;
        out.flush()?;
        match row.get("error") {
            Some(e) => eprintln!("meshflow eval: [{}/{}] {id}: error {e}", k + 1, todo.len()),
            None => eprintln!(
                "meshflow eval: [{}/{}] {id}: CD×1e3 {:.3} F {:.3} SI {:.2}% shells {} {:.2}s",
                k + 1,
                todo.len(),
                row["chamfer_x1e3"].as_f64().unwrap_or(f64::NAN),
                row["fscore"].as_f64().unwrap_or(f64::NAN),
                row["self_intersection_percent"].as_f64().unwrap_or(f64::NAN),
                row["shells"],
                row["seconds"].as_f64().unwrap_or(f64::NAN)
            ),
        }
        rows.push(row);
    }
    let wanted: HashSet<&String> = ids.iter().collect();
    let selected: Vec<Value> = rows.into_iter().filter(|r| r["id"].as_str().is_some_and(|i| wanted.contains(&i.to_string()))).collect();
    let summary = json!({
        "method": label,
        "input": input_name,
        "split": args.split,
        "groups": summarise(&selected),
    });
    let summary_path = args.summary.clone().unwrap_or_else(|| args.out.with_extension("summary.json"));
    std::fs::write(&summary_path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("writing {}", summary_path.display()))?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_counts_failures_and_splits_by_genus() {
        let rows = vec![
            json!({"id": "a", "genus_class": "genus 0", "chamfer_x1e3": 2.0, "single_closed_shell": true, "certified": true}),
            json!({"id": "b", "genus_class": "genus > 0", "chamfer_x1e3": 4.0, "single_closed_shell": false}),
            json!({"id": "c", "genus_class": "genus 0", "error": "no mesh"}),
        ];
        let s = summarise(&rows);
        assert_eq!(s["all"]["shapes"], 3);
        assert_eq!(s["all"]["failed"], 1);
        assert_eq!(s["all"]["chamfer_x1e3"], 3.0);
        assert_eq!(s["genus 0"]["single_closed_shell_percent"], 50.0);
        assert_eq!(s["genus > 0"]["chamfer_x1e3"], 4.0);
        assert_eq!(s["genus unknown"]["shapes"], 0);
    }

    #[test]
    fn right_topology_needs_one_closed_shell_of_the_truths_genus() {
        let torus = ShapeInfo { category: "t".into(), closed: true, genus: Some(1), shells: Some(1) };
        assert_eq!(right_topology(&torus, true, Some(1)), Some(true));
        assert_eq!(right_topology(&torus, true, Some(0)), Some(false));
        assert_eq!(right_topology(&torus, false, Some(1)), Some(false));
        assert_eq!(right_topology(&torus, true, None), Some(false));
        let parts = ShapeInfo { shells: Some(3), ..torus.clone() };
        assert_eq!(right_topology(&parts, true, Some(1)), None);
        let open = ShapeInfo { closed: false, genus: None, ..torus };
        assert_eq!(right_topology(&open, true, Some(0)), None);
        let rows = vec![
            json!({"id": "a", "genus_class": "genus > 0", "right_topology": true, "gt_closed": true, "gt_shells": 1, "gt_genus": 2}),
            json!({"id": "b", "genus_class": "genus > 0", "right_topology": false, "gt_closed": true, "gt_shells": 1, "gt_genus": 1}),
            json!({"id": "c", "genus_class": "genus > 0", "error": "no mesh", "gt_closed": true, "gt_shells": 1, "gt_genus": 1}),
            json!({"id": "d", "genus_class": "genus > 0", "right_topology": null, "gt_closed": true, "gt_shells": 4, "gt_genus": 3}),
        ];
        let s = summarise(&rows);
        assert_eq!(s["genus > 0"]["right_topology_judged"], 3);
        assert!((s["genus > 0"]["right_topology_percent"].as_f64().unwrap() - 100.0 / 3.0).abs() < 1e-9);
    }
}
