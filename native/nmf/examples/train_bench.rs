//! Training-throughput benchmark and short equal-budget training runs (bench/train/).
//!
//! `train_bench speed --data DIR --size small|paper --via trainer|engine --backend
//! autograd|engine --scheme rk4|midpoint|euler --steps-per-solve K --batch B --steps N`
//! times N training steps after one warm-up step and prints one JSON line with each step's
//! on-CPU time (every thread of the process, `/proc/self/task/*/schedstat`, so other jobs
//! on the machine do not count) and wall time.
//! - `--via trainer` runs `Trainer::step` itself (`Trainer::in_memory`: the trainer's batch
//!   order, draws and Adam), so only RK4 (what `TrainConfig` can express) with either backend;
//! - `--via engine` runs the same step as the trainer's engine branch (draw the batch, the
//!   gradient by `EngineStep`, `Adam::step`) with any scheme, and adds the phases of each step.
//!
//! `train_bench score --weights PATH --val N` scores saved weights the same three ways.
//!
//! `train_bench train --data DIR --size small --scheme S --steps-per-solve K --batch B
//! --budget-cpu SECONDS --val N [--seed S] [--lr LR]` trains from the trainer's seeded
//! initial weights through the engine until the steps have used SECONDS of on-CPU time,
//! then scores the first N val-split shapes (spread over the split, as the trainer) three
//! ways: integrated by the training scheme, by RK4 × 2 (the shipped model's training), and
//! by dopri5 at rtol = atol = 1e-5 (what `meshflow reconstruct` uses). One JSON line.
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::rng::SplitMix64;
use meshflow_nmf::fit::engine::LossSettings;
use meshflow_nmf::fit::Scheme;
use meshflow_nmf::network::model::ProgressSpan;
use meshflow_nmf::train::adam::Adam;
use meshflow_nmf::train::chamfer::{batch_tensor, chamfer_distance};
use meshflow_nmf::train::dataset::ShapeSet;
use meshflow_nmf::train::engine_step::EngineStep;
use meshflow_nmf::train::flow::{forward_scheme, Arch};
use meshflow_nmf::train::surface_sampling::sample_surface;
use meshflow_nmf::train::trainer::{initial_varmap, TrainBackend};
use meshflow_nmf::train::{TrainConfig, Trainer};
use meshflow_nmf::{Dynamics, NeuralMeshFlow, NmfConfig, Solver, Template};

/// On-CPU nanoseconds of every thread of this process so far.
fn process_cpu_ns() -> u64 {
    let mut total = 0u64;
    for entry in std::fs::read_dir("/proc/self/task").expect("/proc/self/task").flatten() {
        if let Ok(s) = std::fs::read_to_string(entry.path().join("schedstat")) {
            total += s.split_whitespace().next().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
        }
    }
    total
}

struct Args(HashMap<String, String>);

impl Args {
    fn parse(argv: &[String]) -> Args {
        let mut map = HashMap::new();
        let mut it = argv.iter();
        while let Some(key) = it.next() {
            let key = key.strip_prefix("--").unwrap_or_else(|| panic!("expected --option, got {key}"));
            let value = it.next().unwrap_or_else(|| panic!("--{key} needs a value"));
            map.insert(key.to_string(), value.clone());
        }
        Args(map)
    }
    fn get(&self, key: &str, default: &str) -> String {
        self.0.get(key).cloned().unwrap_or_else(|| default.to_string())
    }
    fn num<T: std::str::FromStr>(&self, key: &str, default: &str) -> T
    where
        T::Err: std::fmt::Debug,
    {
        self.get(key, default).parse().unwrap_or_else(|e| panic!("--{key}: {e:?}"))
    }
}

fn size_config(name: &str) -> NmfConfig {
    match name {
        "small" => NmfConfig::small(),
        "paper" => NmfConfig::paper(),
        other => panic!("--size {other}: small or paper"),
    }
}

fn scheme_arg(args: &Args) -> Scheme {
    let name = args.get("scheme", "rk4");
    Scheme::parse(&name).unwrap_or_else(|| panic!("--scheme {name}: rk4, midpoint or euler"))
}

/// The trainer's state for an engine step outside `Trainer`: weights from the trainer's
/// seeded initialisation, Adam over the same parameters, the training template.
struct EngineRun {
    config: TrainConfig,
    varmap: VarMap,
    model: NeuralMeshFlow,
    adam: Adam,
    step: EngineStep,
    template: Vec<f32>,
    faces: Vec<[u32; 3]>,
    train: ShapeSet,
    steps_done: u64,
}

impl EngineRun {
    fn new(config: TrainConfig, scheme: Scheme, train: ShapeSet) -> EngineRun {
        let mut rng = SplitMix64::new(config.seed);
        let varmap = initial_varmap(&config.model, &mut rng).expect("initial weights");
        let model = NeuralMeshFlow::new(&config.model, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu))
            .expect("model");
        let params: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .unwrap()
            .iter()
            .filter(|(k, _)| !k.contains("running_"))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let adam = Adam::new(params).expect("adam");
        let mesh = Template::icosphere(config.template_level).expect("template");
        let template = mesh.flat_vertices();
        let faces = mesh.mesh().triangles.clone();
        let step = EngineStep::with_scheme(
            &config.model,
            template.clone(),
            faces.clone(),
            scheme,
            config.rk4_steps,
            LossSettings::chamfer(config.surface_samples, config.loss_weights),
        );
        EngineRun { config, varmap, model, adam, step, template, faces, train, steps_done: 0 }
    }

    /// One step as `Trainer::step`'s engine branch: the batch's clouds, their gradient,
    /// Adam. Returns the loss (NaN for a skipped step) and Adam's seconds.
    fn step(&mut self) -> (f64, f64) {
        let step = self.steps_done;
        let b = self.config.batch;
        // Shapes drawn with replacement, seeded by (seed, step) as the trainer's draws.
        let mut order = SplitMix64::new(self.config.seed ^ 0xE90C_0000 ^ step.wrapping_mul(0xD1B5_4A32_D192_ED03));
        let indices: Vec<usize> = (0..b).map(|_| order.below(self.train.len())).collect();
        let mut rng = SplitMix64::new(self.config.seed ^ 0x5EED_0000_0000 ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let clouds: Vec<Vec<f32>> =
            indices.iter().map(|&i| self.train.draw(i, self.config.input_points, &mut rng)).collect();
        let lr = self.config.learning_rate_at(step);
        self.steps_done += 1;
        match self.step.gradients(&self.model, &self.varmap, &clouds, &mut rng).expect("engine step") {
            Some((losses, grads)) => {
                let clock = Instant::now();
                self.adam.step(&grads, lr).expect("adam step");
                (losses.total, clock.elapsed().as_secs_f64())
            }
            None => (f64::NAN, 0.0),
        }
    }
}

fn speed(args: &Args) {
    let data = PathBuf::from(args.get("data", ".cache/data"));
    let size = args.get("size", "small");
    let via = args.get("via", "engine");
    let scheme = scheme_arg(args);
    let steps: usize = args.num("steps", "2");
    let mut config = TrainConfig::cpu_default();
    config.model = size_config(&size);
    config.batch = args.num("batch", "8");
    config.rk4_steps = args.num("steps-per-solve", "2");
    config.backend = match args.get("backend", "engine").as_str() {
        "engine" => TrainBackend::Engine,
        "autograd" => TrainBackend::Autograd,
        other => panic!("--backend {other}"),
    };
    let limit = config.batch * (steps + 1);
    let mut cpu_ms = Vec::new();
    let mut wall_ms = Vec::new();
    let mut losses = Vec::new();
    let mut phases: Vec<serde_json::Value> = Vec::new();
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    match via.as_str() {
        "trainer" => {
            assert_eq!(scheme, Scheme::Rk4, "the trainer integrates with RK4 only");
            let mut trainer = Trainer::in_memory(&data, config.clone(), Some(limit)).expect("trainer");
            for i in 0..=steps {
                let (c0, w0) = (process_cpu_ns(), Instant::now());
                let l = trainer.step().expect("step");
                if i > 0 {
                    cpu_ms.push((process_cpu_ns() - c0) as f64 / 1e6);
                    wall_ms.push(w0.elapsed().as_secs_f64() * 1e3);
                    losses.push(l.total);
                }
            }
        }
        "engine" => {
            assert_eq!(config.backend, TrainBackend::Engine, "--via engine runs the engine backend");
            let train = ShapeSet::load(&data, "train", Some(limit)).expect("train split");
            let mut run = EngineRun::new(config.clone(), scheme, train);
            for i in 0..=steps {
                let (c0, w0) = (process_cpu_ns(), Instant::now());
                let (loss, adam) = run.step();
                if i > 0 {
                    cpu_ms.push((process_cpu_ns() - c0) as f64 / 1e6);
                    wall_ms.push(w0.elapsed().as_secs_f64() * 1e3);
                    losses.push(loss);
                    let t = run.step.times;
                    phases.push(serde_json::json!({
                        "encode_ms": t.encode * 1e3,
                        "gather_ms": t.gather * 1e3,
                        "flow_forward_ms": t.flow_forward * 1e3,
                        "loss_ms": t.loss * 1e3,
                        "flow_backward_ms": t.flow_backward * 1e3,
                        "encoder_backward_ms": t.encoder_backward * 1e3,
                        "adam_ms": adam * 1e3,
                    }));
                }
            }
        }
        other => panic!("--via {other}: trainer or engine"),
    }
    let mut sorted = cpu_ms.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let line = serde_json::json!({
        "mode": "speed",
        "size": size,
        "via": via,
        "backend": format!("{:?}", config.backend).to_lowercase(),
        "scheme": scheme.name(),
        "steps_per_solve": config.rk4_steps,
        "parameters": config.model.parameter_count(),
        "batch": config.batch,
        "input_points": config.input_points,
        "surface_samples": config.surface_samples,
        "template_level": config.template_level,
        "threads": rayon::current_num_threads(),
        "cpu_ms": cpu_ms,
        "wall_ms": wall_ms,
        "losses": losses,
        "phases": phases,
        "median_cpu_ms_per_step": median,
        "samples_per_cpu_s": config.batch as f64 / (median / 1e3),
        "load_before": load.trim(),
        "load_after": std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim(),
    });
    println!("{line}");
}

/// How the val forward passes integrate each NODE block.
enum Integration {
    Fixed(Scheme, usize),
    Dopri5,
}

/// Mean Chamfer of M_p0's vertices and of M_p2's surface samples to each val cloud (as
/// `Trainer::validate`: the first `points` of each, `samples` draws on M_p2, a fixed seed),
/// every NODE block integrated as `how` says; and the on-CPU seconds it took.
fn validate(model: &NeuralMeshFlow, val: &ShapeSet, template: &[f32], faces: &[[u32; 3]], how: &Integration, points: usize, samples: usize) -> (f64, f64, f64) {
    let mut rng = SplitMix64::new(0x7A1_1DA7E);
    let (mut sum0, mut sum2) = (0.0, 0.0);
    let clock = process_cpu_ns();
    let v = template.len() / 3;
    let template_t = Tensor::from_slice(template, (v, 3), &Device::Cpu).unwrap();
    for i in 0..val.len() {
        let cloud = val.first(i, points);
        let (v0, v2) = match how {
            Integration::Fixed(scheme, steps) => {
                let batch = batch_tensor(std::slice::from_ref(&cloud), &Device::Cpu).unwrap();
                let out = forward_scheme(model, &batch, &template_t, *scheme, *steps, Arch::Nmf).unwrap();
                (out.stages[0].flatten_all().unwrap().to_vec1::<f32>().unwrap(), out.stages[2].clone())
            }
            Integration::Dopri5 => {
                let progress = Progress::new();
                let out = model
                    .forward(&cloud, template, &Solver::default(), Dynamics::Fused, ProgressSpan::whole(&progress))
                    .expect("dopri5 forward");
                let m2 = Tensor::from_slice(&out.stages[2], (1, v, 3), &Device::Cpu).unwrap();
                (out.stages[0].clone(), m2)
            }
        };
        let s2 = sample_surface(&v2, faces, samples, &mut rng).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        sum0 += chamfer_distance(&v0, &cloud);
        sum2 += chamfer_distance(&s2, &cloud);
    }
    let n = val.len() as f64;
    (sum0 / n, sum2 / n, (process_cpu_ns() - clock) as f64 / 1e9)
}

fn train(args: &Args) {
    let data = PathBuf::from(args.get("data", ".cache/data"));
    let size = args.get("size", "small");
    let scheme = scheme_arg(args);
    let budget: f64 = args.num("budget-cpu", "120");
    let mut config = TrainConfig::cpu_default();
    config.model = size_config(&size);
    config.batch = args.num("batch", "8");
    config.rk4_steps = args.num("steps-per-solve", "2");
    config.seed = args.num("seed", "1");
    config.learning_rate = args.num("lr", "3e-4");
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let started = chrono_now();
    let train = ShapeSet::load(&data, "train", None).expect("train split");
    let val = ShapeSet::load_spread(&data, "val", args.num("val", "24")).expect("val split");
    let train_shapes = train.len();
    let mut run = EngineRun::new(config.clone(), scheme, train);
    let mut used = 0.0f64;
    let mut curve = Vec::new();
    let mut window = Vec::new();
    while used < budget {
        let c0 = process_cpu_ns();
        let (loss, _) = run.step();
        used += (process_cpu_ns() - c0) as f64 / 1e9;
        window.push(loss);
        if window.len() == 10 {
            let mean = window.iter().sum::<f64>() / window.len() as f64;
            curve.push(serde_json::json!([run.steps_done, used, mean]));
            window.clear();
        }
    }
    // The trained weights in a fresh model: `NeuralMeshFlow::forward` (dopri5 below) runs the
    // fused dynamics kernel on a copy of the weights made when the model was built, which
    // the training model's candle variables do not update.
    let tensors: HashMap<String, Tensor> =
        run.varmap.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().copy().unwrap())).collect();
    let trained = NeuralMeshFlow::from_tensors(&config.model, tensors).expect("trained model");
    let mut scores = serde_json::Map::new();
    let (points, samples) = (config.input_points, config.surface_samples);
    let ways = [
        (format!("{}x{}", scheme.name(), config.rk4_steps), Integration::Fixed(scheme, config.rk4_steps)),
        ("rk4x2".to_string(), Integration::Fixed(Scheme::Rk4, 2)),
        ("dopri5".to_string(), Integration::Dopri5),
    ];
    for (name, how) in ways {
        if scores.contains_key(&name) {
            continue;
        }
        let (c0, c2, cpu) = validate(&trained, &val, &run.template, &run.faces, &how, points, samples);
        scores.insert(name, serde_json::json!({"chamfer_p0": c0, "chamfer_p2": c2, "cpu_s": cpu}));
    }
    let line = serde_json::json!({
        "mode": "train",
        "started": started,
        "size": size,
        "scheme": scheme.name(),
        "steps_per_solve": config.rk4_steps,
        "batch": config.batch,
        "learning_rate": config.learning_rate,
        "seed": config.seed,
        "budget_cpu_s": budget,
        "train_cpu_s": used,
        "steps": run.steps_done,
        "samples": run.steps_done as usize * config.batch,
        "train_shapes": train_shapes,
        "val_shapes": val.len(),
        "loss_curve": curve,
        "val": scores,
        "load_before": load.trim(),
        "load_after": std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim(),
    });
    println!("{line}");
    if let Some(out) = args.0.get("save") {
        save(&run.varmap, &config.model, Path::new(out));
    }
}

/// `score --weights PATH --val N [--ways rk4:2,midpoint:1,dopri5]`: a saved model's val
/// Chamfer, integrated each way.
fn score(args: &Args) {
    let data = PathBuf::from(args.get("data", ".cache/data"));
    let weights = args.get("weights", "models/nmf-small.safetensors");
    let model = NeuralMeshFlow::load(Path::new(&weights)).expect("weights");
    let val = ShapeSet::load_spread(&data, "val", args.num("val", "24")).expect("val split");
    let config = TrainConfig::cpu_default();
    let mesh = Template::icosphere(config.template_level).expect("template");
    let faces = mesh.mesh().triangles.clone();
    let mut scores = serde_json::Map::new();
    for way in args.get("ways", "rk4:2,midpoint:1,dopri5").split(',') {
        let how = match way.split_once(':') {
            Some((s, k)) => Integration::Fixed(Scheme::parse(s).expect("scheme"), k.parse().expect("steps")),
            None => Integration::Dopri5,
        };
        let (c0, c2, cpu) =
            validate(&model, &val, &mesh.flat_vertices(), &faces, &how, config.input_points, config.surface_samples);
        scores.insert(way.to_string(), serde_json::json!({"chamfer_p0": c0, "chamfer_p2": c2, "cpu_s": cpu}));
    }
    println!("{}", serde_json::json!({"mode": "score", "weights": weights, "val_shapes": val.len(), "val": scores}));
}

fn save(varmap: &VarMap, config: &NmfConfig, path: &Path) {
    let tensors: HashMap<String, Tensor> =
        varmap.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect();
    meshflow_nmf::network::checkpoint::save_safetensors(path, config, &tensors).expect("save weights");
}

/// UTC time of day from the system clock (no date crate in this workspace's examples).
fn chrono_now() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format!("{:02}:{:02}:{:02}Z", secs / 3600 % 24, secs / 60 % 60, secs % 60)
}

fn main() {
    let argv: Vec<String> = std::env::args().collect();
    let mode = argv.get(1).map(String::as_str).unwrap_or("");
    let args = Args::parse(&argv[2.min(argv.len())..]);
    match mode {
        "speed" => speed(&args),
        "train" => train(&args),
        "score" => score(&args),
        _ => {
            eprintln!("usage: train_bench speed|train --option value ... (see the file's documentation)");
            std::process::exit(2);
        }
    }
}
