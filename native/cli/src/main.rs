//! `meshflow`: the command line for pipelines. Each subcommand lives in its own
//! module under `commands/`. Exit codes: 0 when the input was read (whatever it
//! contains), 2 when an input cannot be read or an argument is wrong.
use clap::{Parser, Subcommand};

mod commands;

#[derive(Parser)]
#[command(name = "meshflow", version, about = "Manifold meshes by Neural Mesh Flow")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check a mesh: manifoldness, self-intersections, soft-body readiness.
    Check(commands::check::CheckArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Check(args) => commands::check::run(args),
    };
    if let Err(err) = result {
        // One line, the whole cause chain, so that pipelines can log it.
        eprintln!("meshflow: error: {err:#}");
        std::process::exit(2);
    }
}
