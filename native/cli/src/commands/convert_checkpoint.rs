//! `meshflow convert-checkpoint IN -o OUT.safetensors`: an authors' torch checkpoint (zip or
//! legacy format, DataParallel `module.` keys) or any readable checkpoint to this project's
//! safetensors + JSON config. Every tensor is checked on the way.
use std::path::PathBuf;

use clap::Args;
use meshflow_nmf::network::checkpoint;

#[derive(Args, Debug)]
pub struct ConvertCheckpointArgs {
    /// Input checkpoint (torch.save file or .safetensors)
    pub input: PathBuf,
    /// Output .safetensors (its config is written next to it as .json)
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(args: ConvertCheckpointArgs) -> anyhow::Result<()> {
    let loaded = checkpoint::convert(&args.input, &args.output)?;
    let c = &loaded.config;
    println!(
        "converted {} ({:?}): {} tensors, {} parameters (hidden {}, latent {}) -> {} + {}",
        args.input.display(),
        loaded.format,
        loaded.tensors.len(),
        c.parameter_count(),
        c.hidden,
        c.latent,
        args.output.display(),
        checkpoint::config_path(&args.output).display()
    );
    if !loaded.ignored_keys.is_empty() {
        println!("not converted (unused by the network): {}", loaded.ignored_keys.join(", "));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::forward::tests::{nmf_fixture, scratch};

    #[test]
    fn converts_the_legacy_official_format_to_safetensors_and_json() {
        let output = scratch("converted.safetensors");
        run(ConvertCheckpointArgs { input: nmf_fixture("nmf_small_legacy.pt"), output: output.clone() }).unwrap();
        let config = std::fs::read_to_string(checkpoint::config_path(&output)).unwrap();
        assert!(config.contains("\"hidden\": 32"), "{config}");
        let reloaded = checkpoint::load(&output).unwrap();
        assert_eq!(reloaded.format, checkpoint::CheckpointFormat::Safetensors);
        let err = run(ConvertCheckpointArgs { input: nmf_fixture("nmf_small.pt"), output: scratch("out.bin") })
            .unwrap_err()
            .to_string();
        assert!(err.contains(".safetensors"), "{err}");
    }
}
