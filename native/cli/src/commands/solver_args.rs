//! The solver flags every command that runs the network shares (`forward`, `reconstruct`,
//! `image`), and their translation into the library's [`Solver`] and [`Dynamics`].
use clap::{Args, ValueEnum};
use meshflow_nmf::network::PAPER_TOLERANCE;
use meshflow_nmf::{Dynamics, Solver};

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

/// Solver flags shared by `forward`, `reconstruct` and `image`.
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
