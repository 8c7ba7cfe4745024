//! `meshflow`: the command line for pipelines. Each subcommand lives in its own
//! module under `commands/`. Exit codes: 0 when the input was read (whatever it
//! contains), 2 when an input cannot be read or an argument is wrong, 130 when Ctrl-C
//! stopped it (`interrupt`).
use clap::{Parser, Subcommand};

mod allocator;
mod commands;
mod interrupt;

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
    /// Run the raw NMF network on an N×3 .npy and a template; write the vertices as .npy.
    Forward(commands::forward::ForwardArgs),
    /// Reconstruct a certified manifold mesh of a point cloud or a mesh (default: the fitted surface).
    Reconstruct(commands::reconstruct::ReconstructArgs),
    /// Reconstruct a certified manifold mesh from one image (PNG or JPEG; alpha is the mask).
    Image(commands::image::ImageArgs),
    /// Convert an NMF checkpoint (official torch.save or safetensors) to safetensors + JSON.
    ConvertCheckpoint(commands::convert_checkpoint::ConvertCheckpointArgs),
    /// Evaluate a method on a data set split: the paper's metrics per shape and a summary.
    Eval(commands::eval::EvalArgs),
    /// Train NMF on the built data set (resumes an existing run directory).
    Train(commands::train::TrainArgs),
    /// Train the single-view (image → points) network on the built renders (resumes).
    TrainSvr(commands::train_svr::TrainSvrArgs),
}

fn main() {
    allocator::keep_freed_memory();
    interrupt::install();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Check(args) => commands::check::run(args),
        Command::Forward(args) => commands::forward::run(args),
        Command::Reconstruct(args) => commands::reconstruct::run(args),
        Command::Image(args) => commands::image::run(args),
        Command::ConvertCheckpoint(args) => commands::convert_checkpoint::run(args),
        Command::Eval(args) => commands::eval::run(args),
        Command::Train(args) => commands::train::run(args),
        Command::TrainSvr(args) => commands::train_svr::run(args),
    };
    if let Err(err) = result {
        eprintln!("meshflow: error: {}", one_line(&err));
        std::process::exit(2);
    }
}

/// The whole cause chain on one line, so that pipelines can log it. A cause whose text
/// the previous message already quotes (our error types spell out their I/O cause) is
/// not repeated.
fn one_line(err: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if line.contains(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}
