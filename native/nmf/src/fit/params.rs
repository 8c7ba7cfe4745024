//! The fitted parameters (the six dynamics networks and the four InstanceNorms) as one flat
//! `f32` vector with named ranges, so that the gradient is one vector of the same layout and
//! Adam is one loop over it.
use std::collections::HashMap;
use std::ops::Range;

use candle_core::{DType, Device, Tensor};

use crate::network::config::{NmfConfig, NODE_BLOCKS};
use crate::error::{NmfError, Result};

/// The keys of one dynamics network, in the order [`FlowParams`] stores them, with their
/// shapes for hidden width `h` and latent size `l`.
fn dynamics_entries(prefix: &str, h: usize, l: usize) -> Vec<(String, Vec<usize>)> {
    let p = |s: &str| format!("{prefix}.odefunc.{s}");
    vec![
        (p("l1.weight"), vec![h, 3]),
        (p("l1.bias"), vec![h]),
        (p("cond.weight"), vec![h, l]),
        (p("cond.bias"), vec![h]),
        (p("l2.weight"), vec![h, h]),
        (p("l2.bias"), vec![h]),
        (p("l3.weight"), vec![h, h]),
        (p("l3.bias"), vec![h]),
        (p("l4.weight"), vec![3, h]),
        (p("l4.bias"), vec![3]),
    ]
}

fn norm_entries(k: usize, nh: usize, l: usize) -> Vec<(String, Vec<usize>)> {
    vec![
        (format!("norm{k}.norm.0.weight"), vec![nh, l]),
        (format!("norm{k}.norm.0.bias"), vec![nh]),
        (format!("norm{k}.norm.2.weight"), vec![3, nh]),
        (format!("norm{k}.norm.2.bias"), vec![3]),
    ]
}

/// Ranges of one dynamics network inside the flat vector.
#[derive(Clone, Debug)]
pub struct DynamicsRanges {
    pub l1_w: Range<usize>,
    pub l1_b: Range<usize>,
    pub cond_w: Range<usize>,
    pub cond_b: Range<usize>,
    pub l2_w: Range<usize>,
    pub l2_b: Range<usize>,
    pub l3_w: Range<usize>,
    pub l3_b: Range<usize>,
    pub l4_w: Range<usize>,
    pub l4_b: Range<usize>,
}

/// Ranges of one InstanceNorm's scale MLP.
#[derive(Clone, Debug)]
pub struct NormRanges {
    pub w0: Range<usize>,
    pub b0: Range<usize>,
    pub w2: Range<usize>,
    pub b2: Range<usize>,
}

/// The layout: every fitted key with its shape and range.
#[derive(Clone, Debug)]
pub struct FlowLayout {
    pub hidden: usize,
    pub latent: usize,
    pub norm_hidden: usize,
    pub entries: Vec<(String, Vec<usize>, Range<usize>)>,
    pub dynamics: Vec<DynamicsRanges>,
    pub norms: Vec<NormRanges>,
    pub len: usize,
}

impl FlowLayout {
    pub fn new(config: &NmfConfig) -> Self {
        let (h, l, nh) = (config.hidden, config.latent, config.norm_hidden);
        let mut entries = Vec::new();
        let mut offset = 0;
        let mut push = |list: Vec<(String, Vec<usize>)>, entries: &mut Vec<(String, Vec<usize>, Range<usize>)>| {
            let mut ranges = Vec::new();
            for (key, shape) in list {
                let n: usize = shape.iter().product();
                ranges.push(offset..offset + n);
                entries.push((key, shape, offset..offset + n));
                offset += n;
            }
            ranges
        };
        let mut dynamics = Vec::new();
        for prefix in NODE_BLOCKS {
            let r = push(dynamics_entries(prefix, h, l), &mut entries);
            dynamics.push(DynamicsRanges {
                l1_w: r[0].clone(),
                l1_b: r[1].clone(),
                cond_w: r[2].clone(),
                cond_b: r[3].clone(),
                l2_w: r[4].clone(),
                l2_b: r[5].clone(),
                l3_w: r[6].clone(),
                l3_b: r[7].clone(),
                l4_w: r[8].clone(),
                l4_b: r[9].clone(),
            });
        }
        let mut norms = Vec::new();
        for k in 0..4 {
            let r = push(norm_entries(k, nh, l), &mut entries);
            norms.push(NormRanges { w0: r[0].clone(), b0: r[1].clone(), w2: r[2].clone(), b2: r[3].clone() });
        }
        FlowLayout { hidden: h, latent: l, norm_hidden: nh, entries, dynamics, norms, len: offset }
    }

    /// The flat vector of `tensors` (keyed like the checkpoint). Errors name a missing key
    /// or a shape that does not match the config.
    pub fn gather(&self, tensors: &HashMap<String, Tensor>) -> Result<Vec<f32>> {
        let mut flat = vec![0.0f32; self.len];
        for (key, shape, range) in &self.entries {
            let t = tensors.get(key).ok_or_else(|| NmfError::Config(format!("the checkpoint has no tensor {key}")))?;
            if t.dims() != shape.as_slice() {
                return Err(NmfError::Config(format!("{key} has shape {:?}, the config needs {shape:?}", t.dims())));
            }
            let values = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
            flat[range.clone()].copy_from_slice(&values);
        }
        Ok(flat)
    }

    /// `tensors` with every fitted key replaced by its values in `flat`.
    pub fn scatter(&self, flat: &[f32], tensors: &HashMap<String, Tensor>) -> Result<HashMap<String, Tensor>> {
        let mut out = tensors.clone();
        for (key, shape, range) in &self.entries {
            out.insert(key.clone(), Tensor::from_slice(&flat[range.clone()], shape.as_slice(), &Device::Cpu)?);
        }
        Ok(out)
    }
}
