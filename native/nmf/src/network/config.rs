//! Network sizes. The official checkpoint has no config of its own, so every size can
//! also be read back from the tensor shapes ([`NmfConfig::infer`]).
use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::{NmfError, Result};

/// Flow time of each NODE block (official `--toi`, docs/ode-solvers.md §1).
pub const PAPER_TIME: f64 = 0.2;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NmfConfig {
    /// Width of the dynamics network (`ODEFunc(num_hidden)`).
    pub hidden: usize,
    /// Shape code size z (`--latent_len`).
    pub latent: usize,
    /// Output widths of the PointNet 1×1 convolutions conv1..conv4.
    pub encoder_conv: [usize; 4],
    /// Output widths of the encoder head fc1, fc2 (fc3 maps to `latent`).
    pub encoder_fc: [usize; 2],
    /// Hidden width of each InstanceNorm scale MLP (`norm.0`).
    pub norm_hidden: usize,
    /// Integration time of each NODE block, t ∈ [0, time].
    #[serde(default = "paper_time")]
    pub time: f64,
}

fn paper_time() -> f64 {
    PAPER_TIME
}

/// One NODE block's dynamics keys under `db{1,2,3}.l{1,2}.odefunc.`.
pub const NODE_BLOCKS: [&str; 6] = ["db1.l1", "db1.l2", "db2.l1", "db2.l2", "db3.l1", "db3.l2"];

impl NmfConfig {
    /// The paper's network (docs/nmf-architecture.md §1): hidden 512, latent 1000, encoder
    /// 128-128-256-1000 with head 256-128, InstanceNorm MLP 256.
    pub fn paper() -> Self {
        NmfConfig {
            hidden: 512,
            latent: 1000,
            encoder_conv: [128, 128, 256, 1000],
            encoder_fc: [256, 128],
            norm_hidden: 256,
            time: PAPER_TIME,
        }
    }

    /// A network of width 16 everywhere (InstanceNorm MLP `norm_hidden`), for tests that
    /// build, train or differentiate a whole model in milliseconds.
    #[cfg(test)]
    pub(crate) fn tiny(norm_hidden: usize) -> Self {
        NmfConfig { hidden: 16, latent: 16, encoder_conv: [16; 4], encoder_fc: [16, 16], norm_hidden, time: PAPER_TIME }
    }

    /// A compact network for weights this project trains on a CPU: ~16× fewer dynamics
    /// FLOPs than the paper's, same structure.
    pub fn small() -> Self {
        NmfConfig {
            hidden: 128,
            latent: 256,
            encoder_conv: [64, 64, 128, 256],
            encoder_fc: [128, 128],
            norm_hidden: 64,
            time: PAPER_TIME,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let widths = [
            ("hidden", self.hidden),
            ("latent", self.latent),
            ("encoder_conv[0]", self.encoder_conv[0]),
            ("encoder_conv[1]", self.encoder_conv[1]),
            ("encoder_conv[2]", self.encoder_conv[2]),
            ("encoder_conv[3]", self.encoder_conv[3]),
            ("encoder_fc[0]", self.encoder_fc[0]),
            ("encoder_fc[1]", self.encoder_fc[1]),
            ("norm_hidden", self.norm_hidden),
        ];
        for (name, w) in widths {
            if w == 0 || w > 1 << 16 {
                return Err(NmfError::Config(format!("{name} = {w} is outside 1..=65536")));
            }
        }
        if !(self.time.is_finite() && self.time > 0.0) {
            return Err(NmfError::Config(format!("time = {} must be a positive finite number", self.time)));
        }
        Ok(())
    }

    /// Every tensor the network reads, by official key (without DataParallel's `module.`),
    /// with its shape. `num_batches_tracked` is not read and so not listed.
    pub fn expected_tensors(&self) -> BTreeMap<String, Vec<usize>> {
        let mut t = BTreeMap::new();
        let mut put = |k: String, s: &[usize]| {
            t.insert(k, s.to_vec());
        };
        let (h, z) = (self.hidden, self.latent);
        for block in NODE_BLOCKS {
            let p = format!("{block}.odefunc");
            put(format!("{p}.l1.weight"), &[h, 3]);
            put(format!("{p}.l1.bias"), &[h]);
            put(format!("{p}.cond.weight"), &[h, z]);
            put(format!("{p}.cond.bias"), &[h]);
            for l in ["l2", "l3"] {
                put(format!("{p}.{l}.weight"), &[h, h]);
                put(format!("{p}.{l}.bias"), &[h]);
            }
            put(format!("{p}.l4.weight"), &[3, h]);
            put(format!("{p}.l4.bias"), &[3]);
        }
        let c = self.encoder_conv;
        let inputs = [3, c[0], c[1], c[2]];
        for i in 0..4 {
            put(format!("encoder.conv{}.weight", i + 1), &[c[i], inputs[i], 1]);
            put(format!("encoder.conv{}.bias", i + 1), &[c[i]]);
            for p in ["weight", "bias", "running_mean", "running_var"] {
                put(format!("encoder.bn{}.{p}", i + 1), &[c[i]]);
            }
        }
        let f = self.encoder_fc;
        put("encoder.fc1.weight".into(), &[f[0], c[3]]);
        put("encoder.fc1.bias".into(), &[f[0]]);
        put("encoder.fc2.weight".into(), &[f[1], f[0]]);
        put("encoder.fc2.bias".into(), &[f[1]]);
        put("encoder.fc3.weight".into(), &[z, f[1]]);
        put("encoder.fc3.bias".into(), &[z]);
        for (i, width) in [(1, f[0]), (2, f[1])] {
            for p in ["weight", "bias", "running_mean", "running_var"] {
                put(format!("encoder.fc_bn{i}.{p}"), &[width]);
            }
        }
        for n in 0..4 {
            put(format!("norm{n}.norm.0.weight"), &[self.norm_hidden, z]);
            put(format!("norm{n}.norm.0.bias"), &[self.norm_hidden]);
            put(format!("norm{n}.norm.2.weight"), &[3, self.norm_hidden]);
            put(format!("norm{n}.norm.2.bias"), &[3]);
        }
        t
    }

    /// Read the sizes back from tensor shapes (the authors' checkpoints carry no config).
    /// Only the tensors that determine a size are consulted here; the full key and shape
    /// check is [`crate::network::checkpoint`]'s job. `lookup` returns a tensor's shape by key.
    pub fn infer(lookup: impl Fn(&str) -> Option<Vec<usize>>) -> std::result::Result<Self, (String, String)> {
        let dim = |key: &str, axis: usize| -> std::result::Result<usize, (String, String)> {
            let shape = lookup(key).ok_or_else(|| (key.to_string(), "is missing".to_string()))?;
            shape.get(axis).copied().ok_or_else(|| {
                (key.to_string(), format!("has shape {shape:?}, expected at least {} dimensions", axis + 1))
            })
        };
        Ok(NmfConfig {
            hidden: dim("db1.l1.odefunc.l1.weight", 0)?,
            latent: dim("db1.l1.odefunc.cond.weight", 1)?,
            encoder_conv: [
                dim("encoder.conv1.weight", 0)?,
                dim("encoder.conv2.weight", 0)?,
                dim("encoder.conv3.weight", 0)?,
                dim("encoder.conv4.weight", 0)?,
            ],
            encoder_fc: [dim("encoder.fc1.weight", 0)?, dim("encoder.fc2.weight", 0)?],
            norm_hidden: dim("norm0.norm.0.weight", 0)?,
            time: PAPER_TIME,
        })
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("NmfConfig serialises")
    }

    pub fn from_json(text: &str) -> Result<Self> {
        let config: NmfConfig =
            serde_json::from_str(text).map_err(|e| NmfError::Config(format!("config JSON: {e}")))?;
        config.validate()?;
        Ok(config)
    }

    /// Parameters the network reads (for reports; the paper's AE has ≈8.01 M).
    pub fn parameter_count(&self) -> usize {
        self.expected_tensors().values().map(|s| s.iter().product::<usize>()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_config_matches_the_official_parameter_counts() {
        let c = NmfConfig::paper();
        let t = c.expected_tensors();
        let odefunc: usize = t
            .iter()
            .filter(|(k, _)| k.starts_with("db1.l1."))
            .map(|(_, s)| s.iter().product::<usize>())
            .sum();
        assert_eq!(odefunc, 1_041_411);
        let norm: usize =
            t.iter().filter(|(k, _)| k.starts_with("norm0.")).map(|(_, s)| s.iter().product::<usize>()).sum();
        assert_eq!(norm, 257_027);
        // 120 official keys minus the 6 num_batches_tracked buffers we do not read.
        assert_eq!(t.len(), 114);
        let total = c.parameter_count();
        assert!((8_000_000..8_020_000).contains(&total), "{total}");
    }

    #[test]
    fn infer_reads_sizes_back_and_json_round_trips() {
        for c in [NmfConfig::paper(), NmfConfig::small()] {
            let t = c.expected_tensors();
            let back = NmfConfig::infer(|k| t.get(k).cloned()).unwrap();
            assert_eq!(back, c);
            assert_eq!(NmfConfig::from_json(&c.to_json()).unwrap(), c);
        }
        let err = NmfConfig::infer(|_| None).unwrap_err();
        assert_eq!(err.0, "db1.l1.odefunc.l1.weight");
        let mut bad = NmfConfig::small();
        bad.hidden = 0;
        assert!(NmfConfig::from_json(&bad.to_json()).unwrap_err().to_string().contains("hidden"));
    }
}
