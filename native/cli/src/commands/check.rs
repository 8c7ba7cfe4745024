//! `meshflow check MESH [--json] [--weld]` (in progress).
use clap::Args;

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
}

pub fn run(_args: CheckArgs) -> anyhow::Result<()> {
    anyhow::bail!("check is not implemented yet")
}
