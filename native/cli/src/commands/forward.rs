//! `meshflow forward`: the raw network, for parity checks and benchmarks. The points are fed
//! to the encoder as given (no normalisation) and the template's vertices are flowed.
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use meshflow_mesh::io;
use meshflow_mesh::progress::Progress;
use meshflow_nmf::network::model::{ProgressSpan, PAPER_TOLERANCE};
use meshflow_nmf::{Dynamics, NeuralMeshFlow, Solver};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum SolverName {
    Dopri5,
    Rk4,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ErrorNormName {
    /// The official run's norm over the [x | z] state (paper settings)
    Official,
    /// RMS over the 3-D positions only (stricter by about sqrt(1003/3))
    State,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum DynamicsName {
    Fused,
    Candle,
}

/// Solver flags shared by `forward` and `reconstruct`.
#[derive(Args, Debug, Clone)]
pub struct SolverArgs {
    /// ODE solver for the six NODE solves
    #[arg(long, value_enum, default_value = "dopri5")]
    pub solver: SolverName,
    /// dopri5 relative tolerance
    #[arg(long, default_value_t = PAPER_TOLERANCE)]
    pub rtol: f64,
    /// dopri5 absolute tolerance
    #[arg(long, default_value_t = PAPER_TOLERANCE)]
    pub atol: f64,
    /// dopri5 error norm
    #[arg(long, value_enum, default_value = "official")]
    pub norm: ErrorNormName,
    /// rk4 steps per solve
    #[arg(long, default_value_t = 10)]
    pub steps: usize,
    /// Dynamics evaluator (candle is the slow reference)
    #[arg(long, value_enum, default_value = "fused")]
    pub dynamics: DynamicsName,
}

impl SolverArgs {
    pub fn solver(&self) -> Solver {
        match self.solver {
            SolverName::Dopri5 => Solver::Dopri5 {
                rtol: self.rtol,
                atol: self.atol,
                official_norm: matches!(self.norm, ErrorNormName::Official),
            },
            SolverName::Rk4 => Solver::Rk4 { steps: self.steps },
        }
    }

    pub fn dynamics(&self) -> Dynamics {
        match self.dynamics {
            DynamicsName::Fused => Dynamics::Fused,
            DynamicsName::Candle => Dynamics::Candle,
        }
    }
}

#[derive(Args, Debug)]
pub struct ForwardArgs {
    /// Weights: .safetensors (+ .json config) or a torch.save'd official checkpoint
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Encoder input: float32 .npy of shape N×3, fed as given
    #[arg(long)]
    pub points: PathBuf,
    /// Template mesh (.obj, .ply, .stl) whose vertices are flowed
    #[arg(long)]
    pub template: PathBuf,
    /// Output .npy: float32 V×3 final vertices in template order
    #[arg(long)]
    pub out: PathBuf,
    /// Write all three stages (M_p0, M_p1, M_p2) as [3, V, 3]
    #[arg(long)]
    pub stages: bool,
    #[command(flatten)]
    pub solver: SolverArgs,
    /// Print a JSON summary (nfe per solve, timings) on stdout
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ForwardArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let model = NeuralMeshFlow::load(&args.checkpoint)?;
    let load_ms = start.elapsed().as_secs_f64() * 1e3;
    let (shape, points) = io::npy::read_f32(&args.points)?;
    if shape.len() != 2 || shape[1] != 3 {
        bail!("{}: points must be a float32 array of shape N×3, got {shape:?}", args.points.display());
    }
    let template = io::read_mesh(&args.template)?;
    let template: Vec<f32> = template.positions.iter().flat_map(|p| p.to_array()).collect();
    let progress = Progress::new();
    let t = Instant::now();
    let out = model
        .forward(&points, &template, &args.solver.solver(), args.solver.dynamics(), ProgressSpan::whole(&progress))
        .with_context(|| format!("forward pass on {}", args.points.display()))?;
    let forward_ms = t.elapsed().as_secs_f64() * 1e3;
    let v = template.len() / 3;
    if args.stages {
        let all: Vec<f32> = out.stages.concat();
        io::npy::write_f32(&args.out, &[3, v, 3], &all)?;
    } else {
        io::npy::write_f32(&args.out, &[v, 3], out.vertices())?;
    }
    let nfe = out.nfe();
    if args.json {
        let summary = serde_json::json!({
            "out": args.out,
            "vertices": v,
            "points": points.len() / 3,
            "nfe": nfe,
            "nfe_total": nfe.iter().sum::<usize>(),
            "accepted": out.solves.iter().map(|s| s.accepted).collect::<Vec<_>>(),
            "rejected": out.solves.iter().map(|s| s.rejected).collect::<Vec<_>>(),
            "load_ms": load_ms,
            "forward_ms": forward_ms,
            "encode_ms": out.encode_ms,
            "solve_ms": out.solve_ms,
            "norm_ms": out.norm_ms,
        });
        println!("{summary}");
    } else {
        println!(
            "forward: {v} vertices -> {} in {forward_ms:.1} ms (nfe per solve {nfe:?}, total {})",
            args.out.display(),
            nfe.iter().sum::<usize>()
        );
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use std::path::{Path, PathBuf};

    use super::*;

    pub(crate) fn nmf_fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../nmf/tests/fixtures").join(name)
    }

    pub(crate) fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("meshflow-cli-nmf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    pub(crate) fn paper_solver() -> SolverArgs {
        SolverArgs {
            solver: SolverName::Dopri5,
            rtol: PAPER_TOLERANCE,
            atol: PAPER_TOLERANCE,
            norm: ErrorNormName::Official,
            steps: 10,
            dynamics: DynamicsName::Fused,
        }
    }

    fn args(points: PathBuf, out: PathBuf, stages: bool) -> ForwardArgs {
        ForwardArgs {
            checkpoint: nmf_fixture("nmf_small.pt"),
            points,
            template: nmf_fixture("template.obj"),
            out,
            stages,
            solver: paper_solver(),
            json: true,
        }
    }

    #[test]
    fn writes_what_the_network_computes() {
        let out = scratch("stages.npy");
        run(args(nmf_fixture("points.npy"), out.clone(), true)).unwrap();
        let (shape, data) = io::npy::read_f32(&out).unwrap();
        assert_eq!(shape, vec![3, 162, 3]);

        let model = NeuralMeshFlow::load(&nmf_fixture("nmf_small.pt")).unwrap();
        let (_, points) = io::npy::read_f32(&nmf_fixture("points.npy")).unwrap();
        let template = io::read_mesh(&nmf_fixture("template.obj")).unwrap();
        let template: Vec<f32> = template.positions.iter().flat_map(|p| p.to_array()).collect();
        let direct = model
            .forward(&points, &template, &Solver::default(), Dynamics::Fused, ProgressSpan::whole(&Progress::new()))
            .unwrap();
        assert_eq!(data, direct.stages.concat());

        let last = scratch("final.npy");
        run(args(nmf_fixture("points.npy"), last.clone(), false)).unwrap();
        let (shape, data) = io::npy::read_f32(&last).unwrap();
        assert_eq!(shape, vec![162, 3]);
        assert_eq!(data, direct.stages[2]);
    }

    #[test]
    fn wrong_points_shape_and_bad_checkpoint_are_errors() {
        let flat = scratch("flat.npy");
        io::npy::write_f32(&flat, &[900], &vec![0.5; 900]).unwrap();
        let err = run(args(flat, scratch("x.npy"), false)).unwrap_err().to_string();
        assert!(err.contains("N×3"), "{err}");
        let mut bad = args(nmf_fixture("points.npy"), scratch("y.npy"), false);
        bad.checkpoint = nmf_fixture("points.npy");
        let err = format!("{:#}", run(bad).unwrap_err());
        assert!(err.contains("neither a safetensors file nor a torch.save checkpoint"), "{err}");
    }
}
