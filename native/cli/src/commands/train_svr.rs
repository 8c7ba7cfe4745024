//! `meshflow train-svr`: train the small single-view network on the built renders
//! (`make data`: `.cache/data/renders/`). Resumes the run directory's latest checkpoint, so the
//! same command continues an interrupted run. `--bench N` times N steps without writing
//! anything; `--export OUT.safetensors` ships a run's best weights (f16 with `--f16`).
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use meshflow_nmf::svr::train::{export, RenderSet, SvrTrainConfig, SvrTrainer};
use meshflow_nmf::svr::{EncoderConfig, SvrModel};

#[derive(Args, Debug)]
pub struct TrainSvrArgs {
    /// The built data set with its renders (`make data`)
    #[arg(long, default_value = ".cache/data")]
    pub data: PathBuf,
    /// Run directory: checkpoints, logs, best weights. An existing run is resumed.
    #[arg(long, default_value = ".cache/train/svr-small")]
    pub run_dir: PathBuf,
    /// Widths of the encoder's strided convolutions, e.g. 16,32,64,128
    #[arg(long, value_delimiter = ',')]
    pub channels: Option<Vec<usize>>,
    /// Encoder feature width
    #[arg(long)]
    pub feature: Option<usize>,
    /// Decoder hidden width (both layers)
    #[arg(long)]
    pub hidden: Option<usize>,
    /// Predicted points
    #[arg(long)]
    pub points: Option<usize>,
    /// Images per Adam step
    #[arg(long)]
    pub batch: Option<usize>,
    /// Target points drawn per shape for the Chamfer loss
    #[arg(long)]
    pub target_points: Option<usize>,
    #[arg(long)]
    pub lr: Option<f64>,
    /// Steps between learning-rate decays (×0.7 each)
    #[arg(long)]
    pub lr_step: Option<u64>,
    /// Stop after this many Adam steps in total
    #[arg(long)]
    pub steps: Option<u64>,
    #[arg(long)]
    pub val_every: Option<u64>,
    #[arg(long)]
    pub checkpoint_secs: Option<f64>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Measure training speed over N steps (after one warm-up step), write nothing, print JSON
    #[arg(long, value_name = "N")]
    pub bench: Option<usize>,
    /// Copy the run's best weights to this .safetensors (+ .json) and exit
    #[arg(long, value_name = "OUT")]
    pub export: Option<PathBuf>,
    /// With --export: store the weights as float16
    #[arg(long)]
    pub f16: bool,
    /// Predict the points of every render of this split (its first view) with --model, write
    /// them to --predict-out as <id>.npy (N×3 f32, centred) + times.json, and exit
    #[arg(long, value_name = "SPLIT")]
    pub predict_split: Option<String>,
    /// SVR weights for --predict-split
    #[arg(long, default_value = "models/svr-small.safetensors")]
    pub model: PathBuf,
    /// Folder for --predict-split's clouds
    #[arg(long, value_name = "DIR")]
    pub predict_out: Option<PathBuf>,
}

fn config_from(args: &TrainSvrArgs) -> SvrTrainConfig {
    let mut c = SvrTrainConfig::cpu_default();
    if let EncoderConfig::Small { channels, feature } = &mut c.model.encoder {
        if let Some(v) = &args.channels {
            *channels = v.clone();
        }
        if let Some(v) = args.feature {
            *feature = v;
        }
    }
    if let Some(v) = args.hidden {
        c.model.decoder_hidden = [v, v];
    }
    if let Some(v) = args.points {
        c.model.points = v;
    }
    if let Some(v) = args.batch {
        c.batch = v;
    }
    if let Some(v) = args.target_points {
        c.target_points = v;
    }
    if let Some(v) = args.lr {
        c.learning_rate = v;
    }
    if let Some(v) = args.lr_step {
        c.lr_step = v;
    }
    if let Some(v) = args.steps {
        c.max_steps = v;
    }
    if let Some(v) = args.val_every {
        c.val_every = v;
    }
    if let Some(v) = args.checkpoint_secs {
        c.checkpoint_seconds = v;
    }
    if let Some(v) = args.seed {
        c.seed = v;
    }
    c
}

pub fn run(args: TrainSvrArgs) -> anyhow::Result<()> {
    if let Some(output) = &args.export {
        if output.extension().and_then(|e| e.to_str()) != Some("safetensors") {
            bail!("--export {} must end in .safetensors", output.display());
        }
        let source = export(&args.run_dir, output, args.f16).with_context(|| format!("exporting {}", args.run_dir.display()))?;
        println!("exported {} -> {}", source.display(), output.display());
        return Ok(());
    }
    if let Some(split) = &args.predict_split {
        let Some(out) = &args.predict_out else { bail!("--predict-split needs --predict-out DIR") };
        return predict(&args, split, out);
    }
    let config = config_from(&args);
    if let Some(steps) = args.bench {
        if steps == 0 {
            bail!("--bench needs at least 1 step");
        }
        let train = RenderSet::load(&args.data, "train")?;
        let val = RenderSet::load(&args.data, "val")?;
        let mut trainer = SvrTrainer::new(config.clone(), train, val, None)?;
        trainer.step()?;
        let start = Instant::now();
        let mut last = 0.0;
        for _ in 0..steps {
            last = trainer.step()?;
        }
        let seconds = start.elapsed().as_secs_f64();
        let parameters: usize = meshflow_nmf::svr::train::expected_tensors(&config.model)?
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum();
        println!(
            "{}",
            serde_json::json!({
                "model": config.model,
                "parameters": parameters,
                "batch": config.batch,
                "target_points": config.target_points,
                "threads": std::env::var("RAYON_NUM_THREADS").ok(),
                "steps": steps,
                "seconds_per_step": seconds / steps as f64,
                "samples_per_s": (steps * config.batch) as f64 / seconds,
                "last_loss": last,
            })
        );
        return Ok(());
    }
    let mut trainer = SvrTrainer::open(&args.run_dir, &args.data, config)?;
    trainer.run()?;
    Ok(())
}

/// The network's points for each shape's first render of `split`, as the point-cloud path's
/// inputs (`meshflow eval --inputs DIR`), with the seconds each prediction took.
fn predict(args: &TrainSvrArgs, split: &str, out: &std::path::Path) -> anyhow::Result<()> {
    let model = SvrModel::load(&args.model).with_context(|| format!("loading {}", args.model.display()))?;
    let set = RenderSet::load(&args.data, split)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut times = serde_json::Map::new();
    for (shape, id) in set.ids.iter().enumerate() {
        let image = set.images(&[set.views[shape][0]], model.background())?;
        let started = Instant::now();
        let points = model.predict_points(&image)?;
        times.insert(id.clone(), serde_json::json!(started.elapsed().as_secs_f64()));
        let flat: Vec<f32> = points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
        let path = out.join(format!("{id}.npy"));
        write_npy_f32(&path, &flat, points.len()).with_context(|| format!("writing {}", path.display()))?;
    }
    let times_path = out.join("times.json");
    std::fs::write(&times_path, serde_json::to_string_pretty(&times)?)?;
    let total: f64 = times.values().filter_map(|v| v.as_f64()).sum();
    println!("predicted {} {split} shapes into {} ({:.1} ms per image)", set.ids.len(), out.display(), 1e3 * total / set.ids.len() as f64);
    Ok(())
}

/// A little-endian f32 (rows, 3) .npy, version 1.0.
fn write_npy_f32(path: &std::path::Path, values: &[f32], rows: usize) -> std::io::Result<()> {
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, 3), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in values {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, bytes)
}
