//! Adam (Kingma & Ba; torch.optim.Adam with weight decay 0, as the authors train, docs/nmf-training.md §3) over
//! named candle `Var`s. Written here rather than using `candle_nn::AdamW` because its moments
//! are private, and a resumed run must continue with the same moments.
use std::collections::HashMap;
use std::path::Path;

use candle_core::{backprop::GradStore, Device, Tensor, Var};

use crate::error::{NmfError, Result};

pub struct Adam {
    /// Parameters by checkpoint key, sorted.
    params: Vec<(String, Var)>,
    first: Vec<Tensor>,
    second: Vec<Tensor>,
    /// Updates taken so far (bias correction uses it).
    pub steps: u64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Adam {
    pub fn new(mut params: Vec<(String, Var)>) -> Result<Self> {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let first = params
            .iter()
            .map(|(_, v)| v.as_tensor().zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        let second = first.clone();
        Ok(Adam {
            params,
            first,
            second,
            steps: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        })
    }

    pub fn params(&self) -> &[(String, Var)] {
        &self.params
    }

    /// One update with learning rate `lr`. Parameters without a gradient are left alone.
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<()> {
        self.steps += 1;
        let t = self.steps as i32;
        let correction1 = 1.0 - self.beta1.powi(t);
        let correction2 = 1.0 - self.beta2.powi(t);
        for (i, (_, var)) in self.params.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            // candle leaves a variable's gradient attached to the forward graph (only inner
            // nodes' gradients are detached); the moments are built from it, so without this
            // every step's whole graph would stay alive through the moment chain.
            let g = &g.detach();
            let m = ((&self.first[i] * self.beta1)? + (g * (1.0 - self.beta1))?)?;
            let v = ((&self.second[i] * self.beta2)? + (g.sqr()? * (1.0 - self.beta2))?)?;
            let denom = ((&v / correction2)?.sqrt()? + self.eps)?;
            let update = ((&m / correction1)? / denom)?;
            var.set(&(var.as_tensor() - (update * lr)?)?)?;
            self.first[i] = m;
            self.second[i] = v;
        }
        Ok(())
    }

    /// The moments as safetensors (`m.<key>`, `v.<key>`); the step count goes in the run state.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut map = HashMap::new();
        for (i, (key, _)) in self.params.iter().enumerate() {
            map.insert(format!("m.{key}"), self.first[i].clone());
            map.insert(format!("v.{key}"), self.second[i].clone());
        }
        candle_core::safetensors::save(&map, path).map_err(|e| NmfError::Checkpoint {
            path: path.to_path_buf(),
            message: format!("cannot write: {e}"),
        })
    }

    pub fn load(&mut self, path: &Path, steps: u64) -> Result<()> {
        let map = candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| {
            NmfError::Checkpoint {
                path: path.to_path_buf(),
                message: format!("cannot read: {e}"),
            }
        })?;
        for (i, (key, var)) in self.params.iter().enumerate() {
            for (prefix, slot) in [("m", &mut self.first[i]), ("v", &mut self.second[i])] {
                let name = format!("{prefix}.{key}");
                let t = map.get(&name).ok_or_else(|| NmfError::Tensor {
                    path: path.to_path_buf(),
                    key: name.clone(),
                    message: "is missing".into(),
                })?;
                if t.dims() != var.as_tensor().dims() {
                    return Err(NmfError::Tensor {
                        path: path.to_path_buf(),
                        key: name,
                        message: format!(
                            "has shape {:?}, the parameter {:?}",
                            t.dims(),
                            var.as_tensor().dims()
                        ),
                    });
                }
                *slot = t.clone();
            }
        }
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimises_a_quadratic_and_resumes_with_its_moments() {
        let run = |interrupt: bool| -> f32 {
            let x = Var::new(&[3.0f32, -2.0], &Device::Cpu).unwrap();
            let mut adam = Adam::new(vec![("x".into(), x.clone())]).unwrap();
            let dir = std::env::temp_dir()
                .join(format!("meshflow-adam-{}-{interrupt}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            for i in 0..300 {
                if interrupt && i == 150 {
                    adam.save(&dir.join("adam.safetensors")).unwrap();
                    let steps = adam.steps;
                    adam = Adam::new(vec![("x".into(), x.clone())]).unwrap();
                    adam.load(&dir.join("adam.safetensors"), steps).unwrap();
                }
                let loss = x.as_tensor().sqr().unwrap().sum_all().unwrap();
                adam.step(&loss.backward().unwrap(), 0.05).unwrap();
            }
            std::fs::remove_dir_all(&dir).ok();
            x.as_tensor()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        let straight = run(false);
        assert!(straight < 1e-3, "{straight}");
        assert_eq!(straight, run(true));
    }
}
