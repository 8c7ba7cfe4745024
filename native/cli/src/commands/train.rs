//! `meshflow train`: train NMF on the built data set (`make data`) on the CPU, through the
//! fit engine's hand-written backward (`--backend engine`, the default) or candle autograd. Resumes from the run directory's latest checkpoint by default, so the
//! same command continues an interrupted run. `--bench N` measures training samples/s for a
//! model size without writing anything; `--export OUT.safetensors` copies a run's best weights.
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use meshflow_nmf::fit::Scheme;
use meshflow_nmf::train::flow::Arch;
use meshflow_nmf::train::trainer::{export, TrainBackend};
use meshflow_nmf::train::{TrainConfig, Trainer};
use meshflow_nmf::NmfConfig;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ModelSize {
    /// hidden 64, latent 128
    Tiny,
    /// hidden 128, latent 256 (NmfConfig::small)
    Small,
    /// hidden 256, latent 512
    Medium,
    /// hidden 512, latent 1000 (the paper's network, NmfConfig::paper)
    Paper,
}

impl ModelSize {
    pub fn config(self) -> NmfConfig {
        let small = NmfConfig::small();
        match self {
            ModelSize::Tiny => NmfConfig {
                hidden: 64,
                latent: 128,
                encoder_conv: [32, 32, 64, 128],
                encoder_fc: [64, 64],
                norm_hidden: 32,
                ..small
            },
            ModelSize::Small => small,
            ModelSize::Medium => NmfConfig {
                hidden: 256,
                latent: 512,
                encoder_conv: [64, 128, 256, 512],
                encoder_fc: [256, 256],
                norm_hidden: 128,
                ..small
            },
            ModelSize::Paper => NmfConfig::paper(),
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ArchArg {
    Nmf,
    Mlp,
}

impl From<ArchArg> for Arch {
    fn from(a: ArchArg) -> Arch {
        match a {
            ArchArg::Nmf => Arch::Nmf,
            ArchArg::Mlp => Arch::Mlp,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum BackendArg {
    /// The fit engine's forward and hand-written backward per shape, the encoder by candle (NMF only)
    Engine,
    /// candle autograd over the batched graph (the MLP baseline's only backend)
    Autograd,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum SchemeArg {
    /// Kutta's 3/8 rule, 4 dynamics evaluations per step
    Rk4,
    /// The explicit midpoint rule, 2 dynamics evaluations per step
    Midpoint,
}

impl From<SchemeArg> for Scheme {
    fn from(s: SchemeArg) -> Scheme {
        match s {
            SchemeArg::Rk4 => Scheme::Rk4,
            SchemeArg::Midpoint => Scheme::Midpoint,
        }
    }
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// The built data set (`make data`)
    #[arg(long, default_value = ".cache/data")]
    pub data: PathBuf,
    /// Run directory: checkpoints, logs, best weights. An existing run is resumed.
    #[arg(long, default_value = ".cache/train/nmf-small")]
    pub run_dir: PathBuf,
    #[arg(long, value_enum, default_value_t = ModelSize::Small)]
    pub size: ModelSize,
    /// nmf: the flow (shipped model); mlp: the MLP-deformation baseline with the same
    /// networks and parameter count, each block one residual step x + f(x, z), no ODE
    #[arg(long, value_enum, default_value_t = ArchArg::Nmf)]
    pub arch: ArchArg,
    /// How each step's gradient is computed (default: engine for nmf, autograd for mlp)
    #[arg(long, value_enum)]
    pub backend: Option<BackendArg>,
    /// Shapes per Adam step
    #[arg(long)]
    pub batch: Option<usize>,
    /// Points drawn per shape (encoder input and Chamfer target)
    #[arg(long)]
    pub points: Option<usize>,
    /// Points sampled from each predicted surface (L_p1, L_p2)
    #[arg(long)]
    pub samples: Option<usize>,
    /// How each NODE solve is integrated in training: rk4 (the shipped model's) or midpoint
    /// (half the dynamics evaluations per step; inference solves with dopri5 either way)
    #[arg(long, value_enum)]
    pub scheme: Option<SchemeArg>,
    /// Steps of the scheme per NODE solve
    #[arg(long)]
    pub rk4_steps: Option<usize>,
    #[arg(long)]
    pub lr: Option<f64>,
    /// Stop after this many Adam steps in total
    #[arg(long)]
    pub steps: Option<u64>,
    #[arg(long)]
    pub val_every: Option<u64>,
    #[arg(long)]
    pub val_shapes: Option<usize>,
    /// Seconds between checkpoints
    #[arg(long)]
    pub checkpoint_secs: Option<f64>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Start a new run from these weights (a model .safetensors of the same size, e.g.
    /// models/nmf-small.safetensors) instead of the seeded initialisation; Adam's moments,
    /// the step count and the learning-rate schedule start afresh
    #[arg(long, value_name = "MODEL")]
    pub init_weights: Option<PathBuf>,
    /// Fail unless the run directory holds a checkpoint to resume from
    #[arg(long)]
    pub resume: bool,
    /// Measure training speed over N steps (after one warm-up step), write nothing, print JSON
    #[arg(long, value_name = "N")]
    pub bench: Option<usize>,
    /// Copy the run's best weights to this .safetensors (+ .json) and exit
    #[arg(long, value_name = "OUT")]
    pub export: Option<PathBuf>,
}

fn config_from(args: &TrainArgs) -> TrainConfig {
    let mut c = TrainConfig::cpu_default();
    c.model = args.size.config();
    c.arch = args.arch.into();
    c.backend = match (args.backend, args.arch) {
        (Some(BackendArg::Engine), _) | (None, ArchArg::Nmf) => TrainBackend::Engine,
        (Some(BackendArg::Autograd), _) | (None, ArchArg::Mlp) => TrainBackend::Autograd,
    };
    if let Some(v) = args.batch {
        c.batch = v;
    }
    if let Some(v) = args.points {
        c.input_points = v;
    }
    if let Some(v) = args.samples {
        c.surface_samples = v;
    }
    if let Some(v) = args.scheme {
        c.scheme = v.into();
    }
    if let Some(v) = args.rk4_steps {
        c.rk4_steps = v;
    }
    if let Some(v) = args.lr {
        c.learning_rate = v;
    }
    if let Some(v) = args.steps {
        c.max_steps = v;
    }
    if let Some(v) = args.val_every {
        c.val_every = v;
    }
    if let Some(v) = args.val_shapes {
        c.val_shapes = v;
    }
    if let Some(v) = args.checkpoint_secs {
        c.checkpoint_seconds = v;
    }
    if let Some(v) = args.seed {
        c.seed = v;
    }
    c.init_weights = args.init_weights.clone();
    c
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    if let Some(output) = &args.export {
        if output.extension().and_then(|e| e.to_str()) != Some("safetensors") {
            bail!("--export {} must end in .safetensors", output.display());
        }
        let source = export(&args.run_dir, output)
            .with_context(|| format!("exporting {}", args.run_dir.display()))?;
        println!("exported {} -> {}", source.display(), output.display());
        return Ok(());
    }
    if !args.data.join("splits").join("train.txt").is_file() {
        bail!(
            "{}: no built data set (splits/train.txt missing); run `make data`",
            args.data.display()
        );
    }
    let config = config_from(&args);
    if let Some(steps) = args.bench {
        if steps == 0 {
            bail!("--bench needs at least 1 step");
        }
        // Enough shapes for the measured steps; loading all 2,000 is not needed to time them.
        let limit = config.batch * (steps + 1);
        let mut trainer = Trainer::in_memory(&args.data, config.clone(), Some(limit))?;
        trainer.step()?;
        let start = Instant::now();
        let mut last = None;
        for _ in 0..steps {
            last = Some(trainer.step()?);
        }
        let seconds = start.elapsed().as_secs_f64();
        let samples = (steps * config.batch) as f64;
        let result = serde_json::json!({
            "size": format!("{:?}", args.size).to_lowercase(),
            "arch": format!("{:?}", args.arch).to_lowercase(),
            "backend": format!("{:?}", config.backend).to_lowercase(),
            "parameters": config.model.parameter_count(),
            "hidden": config.model.hidden,
            "latent": config.model.latent,
            "batch": config.batch,
            "input_points": config.input_points,
            "surface_samples": config.surface_samples,
            "scheme": config.scheme.name(),
            "rk4_steps": config.rk4_steps,
            "template_level": config.template_level,
            "threads": candle_core_threads(),
            "steps": steps,
            "seconds": seconds,
            "seconds_per_step": seconds / steps as f64,
            "samples_per_s": samples / seconds,
            "last_loss": last.map(|l| l.total),
        });
        println!("{result}");
        return Ok(());
    }
    if args.resume && !args.run_dir.join("latest").is_file() {
        bail!(
            "--resume: {} has no checkpoint (no `latest` file)",
            args.run_dir.display()
        );
    }
    let mut trainer = Trainer::open(&args.run_dir, &args.data, config)?;
    trainer.run()?;
    Ok(())
}

/// The thread count candle's matmuls use (RAYON_NUM_THREADS, else all cores).
fn candle_core_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrapper {
        #[command(flatten)]
        args: TrainArgs,
    }

    fn parse(extra: &[&str]) -> TrainArgs {
        let mut argv = vec!["meshflow-train"];
        argv.extend_from_slice(extra);
        Wrapper::try_parse_from(argv).unwrap().args
    }

    #[test]
    fn flags_reach_the_config_and_bad_input_is_named() {
        let args = parse(&[
            "--size",
            "tiny",
            "--batch",
            "3",
            "--scheme",
            "midpoint",
            "--rk4-steps",
            "4",
            "--lr",
            "0.001",
            "--steps",
            "7",
        ]);
        let c = config_from(&args);
        assert_eq!(
            (c.model.hidden, c.batch, c.rk4_steps, c.max_steps),
            (64, 3, 4, 7)
        );
        assert_eq!(c.learning_rate, 0.001);
        assert_eq!(c.scheme, Scheme::Midpoint);
        assert_eq!(config_from(&parse(&[])).scheme, Scheme::Rk4);
        assert_eq!(config_from(&parse(&[])).init_weights, None);
        let c = config_from(&parse(&["--init-weights", "models/nmf-small.safetensors"]));
        assert_eq!(c.init_weights, Some(PathBuf::from("models/nmf-small.safetensors")));

        let err = run(parse(&["--data", "/nonexistent-meshflow-data"]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("make data"), "{err}");
        let err = run(parse(&["--export", "/tmp/model.bin"]))
            .unwrap_err()
            .to_string();
        assert!(err.contains(".safetensors"), "{err}");
        let dir = std::env::temp_dir().join(format!("meshflow-train-cli-{}", std::process::id()));
        let err = format!(
            "{:#}",
            run(parse(&[
                "--run-dir",
                dir.to_str().unwrap(),
                "--export",
                "/tmp/m.safetensors"
            ]))
            .unwrap_err()
        );
        assert!(err.contains("latest"), "{err}");
        assert!(Wrapper::try_parse_from(["x", "--size", "huge"]).is_err());
    }
}
