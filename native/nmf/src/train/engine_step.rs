//! The training step's gradient through the fit engine ([`crate::fit::engine`]) instead of
//! candle autograd over the batched graph: the encoder runs in candle (its share of the work
//! is small), each shape of the batch runs the engine's forward and hand-written backward
//! with its own code, and the code gradients go back into the encoder by one candle backward
//! of Σ code ⊙ ∂L/∂code. The loss is the same, (1·L_v + 2·L_p1 + 7·L_p2)/10 averaged over the
//! batch; only the order of the surface draws differs (shape by shape here, stage by stage
//! in the batched graph).
use std::collections::HashMap;
use std::time::Instant;

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use meshflow_mesh::rng::SplitMix64;
use meshflow_mesh::Vec3;

use crate::error::{NmfError, Result};
use crate::fit::engine::{FitEngine, LossSettings, KEEP_ACTIVATIONS_BYTES};
use crate::fit::params::FlowLayout;
use crate::fit::scheme::Scheme;
use crate::network::config::NmfConfig;
use crate::network::model::NeuralMeshFlow;
use crate::train::chamfer::batch_tensor;
use crate::train::trainer::StepLosses;

/// Seconds of the phases of the last [`EngineStep::gradients`] (bench/train's breakdown).
#[derive(Clone, Copy, Debug, Default)]
pub struct EngineStepTimes {
    /// The encoder's candle forward over the batch.
    pub encode: f64,
    /// Gathering the flow's parameters from the candle variables.
    pub gather: f64,
    /// The engine's flow forward, summed over the shapes.
    pub flow_forward: f64,
    /// Surface sampling, KD-trees, Chamfer and its gradient, summed over the shapes.
    pub loss: f64,
    /// The engine's hand-written backward, summed over the shapes.
    pub flow_backward: f64,
    /// The encoder's candle backward of Σ code ⊙ ∂L/∂code and the gradient store.
    pub encoder_backward: f64,
}

/// The engine and its layout, built on the first step and reused (no allocation per step
/// beyond the encoder's candle tensors).
pub struct EngineStep {
    config: NmfConfig,
    layout: FlowLayout,
    template: Vec<f32>,
    faces: Vec<[u32; 3]>,
    scheme: Scheme,
    rk4_steps: usize,
    loss: LossSettings,
    engine: Option<FitEngine>,
    flow_grad: Vec<f32>,
    /// Phase times of the last step.
    pub times: EngineStepTimes,
}

impl EngineStep {
    /// Every NODE block integrated by RK4 (3/8 rule) in `rk4_steps` steps, as the autograd
    /// backend and the shipped model's training.
    pub fn new(config: &NmfConfig, template: Vec<f32>, faces: Vec<[u32; 3]>, rk4_steps: usize, loss: LossSettings) -> Self {
        Self::with_scheme(config, template, faces, Scheme::Rk4, rk4_steps, loss)
    }

    /// Every NODE block integrated in `steps` steps of `scheme` ([`Scheme`]); the loss and its
    /// gradient are those of that discretised flow.
    pub fn with_scheme(
        config: &NmfConfig,
        template: Vec<f32>,
        faces: Vec<[u32; 3]>,
        scheme: Scheme,
        steps: usize,
        loss: LossSettings,
    ) -> Self {
        let layout = FlowLayout::new(config);
        let flow_grad = vec![0.0; layout.len];
        EngineStep {
            config: config.clone(),
            layout,
            template,
            faces,
            scheme,
            rk4_steps: steps,
            loss,
            engine: None,
            flow_grad,
            times: EngineStepTimes::default(),
        }
    }

    /// The batch losses and the gradient of every trained parameter (in a candle
    /// [`GradStore`], as `Adam::step` takes it) for `clouds` (flat N×3 each, the encoder's
    /// input and the Chamfer target), surface samples drawn from `rng`. `None` when a shape's
    /// loss or gradient is not finite (the step is skipped, as the autograd step does).
    pub fn gradients(
        &mut self,
        model: &NeuralMeshFlow,
        varmap: &VarMap,
        clouds: &[Vec<f32>],
        rng: &mut SplitMix64,
    ) -> Result<Option<(StepLosses, GradStore)>> {
        let batch = clouds.len();
        if batch == 0 {
            return Err(NmfError::Input("a training step needs at least one shape".into()));
        }
        let mut times = EngineStepTimes::default();
        let clock = Instant::now();
        let points = batch_tensor(clouds, &Device::Cpu)?;
        // One cloud at a time, as the batched graph encodes (the encoder takes [N, 3]).
        let codes = (0..batch).map(|i| model.encode_tensor(&points.get(i)?)).collect::<candle_core::Result<Vec<_>>>()?;
        let code = Tensor::cat(&codes, 0)?;
        let codes = code.flatten_all()?.to_vec1::<f32>()?;
        times.encode = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        let latent = self.config.latent;
        let flow = {
            let data = varmap.data().lock().expect("varmap lock");
            let tensors: HashMap<String, Tensor> =
                self.layout.entries.iter().map(|(k, _, _)| (k.clone(), data[k.as_str()].as_tensor().clone())).collect();
            self.layout.gather(&tensors)?
        };
        let engine = match self.engine.as_mut() {
            Some(engine) => {
                engine.set_params(&flow);
                engine
            }
            None => self.engine.insert(FitEngine::with_scheme(
                &self.config,
                flow,
                &codes[..latent],
                &self.template,
                &self.faces,
                self.scheme,
                self.rk4_steps,
                self.loss,
                KEEP_ACTIVATIONS_BYTES,
            )?),
        };
        times.gather = clock.elapsed().as_secs_f64();
        self.flow_grad.fill(0.0);
        let mut code_grad = vec![0.0f32; batch * latent];
        let mut losses = StepLosses { total: 0.0, vertices: 0.0, surface1: 0.0, surface2: 0.0 };
        let share = 1.0 / batch as f32;
        for (s, cloud) in clouds.iter().enumerate() {
            engine.set_code(&codes[s * latent..(s + 1) * latent])?;
            let target: Vec<Vec3> = cloud.chunks_exact(3).map(Vec3::from_slice).collect();
            let loss = engine.loss_and_gradient(&target, rng)?;
            times.flow_forward += engine.times.forward;
            times.loss += engine.times.loss;
            times.flow_backward += engine.times.backward;
            if !loss.is_finite() || engine.gradient().iter().chain(engine.code_gradient()).any(|g| !g.is_finite()) {
                return Ok(None);
            }
            let [l_v, l_p1, l_p2] = engine.terms();
            losses.total += loss / batch as f64;
            losses.vertices += l_v / batch as f64;
            losses.surface1 += l_p1 / batch as f64;
            losses.surface2 += l_p2 / batch as f64;
            for (a, &g) in self.flow_grad.iter_mut().zip(engine.gradient()) {
                *a += g * share;
            }
            for (a, &g) in code_grad[s * latent..(s + 1) * latent].iter_mut().zip(engine.code_gradient()) {
                *a = g * share;
            }
        }
        // The encoder: ∂/∂θ Σ code ⊙ ∂L/∂code is the encoder's share of ∂L/∂θ.
        let clock = Instant::now();
        let seed = Tensor::from_vec(code_grad, (batch, latent), &Device::Cpu)?;
        let mut grads = (code * seed)?.sum_all()?.backward()?;
        let data = varmap.data().lock().expect("varmap lock");
        for (key, shape, range) in &self.layout.entries {
            let var = &data[key.as_str()];
            grads.insert(var.as_tensor(), Tensor::from_slice(&self.flow_grad[range.clone()], shape.as_slice(), &Device::Cpu)?);
        }
        times.encoder_backward = clock.elapsed().as_secs_f64();
        self.times = times;
        Ok(Some((losses, grads)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::template::Template;
    use crate::train::chamfer::chamfer_loss;
    use crate::train::flow::{forward_scheme, Arch};
    use crate::train::surface_sampling::sample_surface;
    use crate::train::trainer::initial_varmap;
    use candle_core::DType;
    use candle_nn::VarBuilder;

    /// One shape (so both paths draw the surface samples in the same order): every trained
    /// weight's gradient, the encoder's included, equals candle autograd's over the batched
    /// training graph, for RK4 × 2 (the trainer's) and the explicit midpoint rule × 1.
    #[test]
    fn the_engine_step_gradient_matches_autograd_for_every_weight() {
        for (scheme, steps) in [(Scheme::Rk4, 2), (Scheme::Midpoint, 1)] {
            engine_step_matches_autograd(scheme, steps);
        }
    }

    fn engine_step_matches_autograd(scheme: Scheme, steps: usize) {
        let config = NmfConfig::tiny(8);
        let mut rng = SplitMix64::new(4);
        let varmap = initial_varmap(&config, &mut rng).unwrap();
        let model = NeuralMeshFlow::new(&config, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
        let cloud: Vec<f32> = (0..300)
            .flat_map(|i| {
                let t = i as f32 * 0.37;
                [0.8 * t.cos() * (0.3 * t).sin(), 0.5 * t.sin() * (0.3 * t).sin(), 0.3 * (0.3 * t).cos()]
            })
            .collect();
        let template = Template::icosphere(1).unwrap();
        let faces = template.mesh().triangles.clone();
        let weights = [1.0, 2.0, 7.0];

        let points = batch_tensor(std::slice::from_ref(&cloud), &Device::Cpu).unwrap();
        let template_t = Tensor::from_vec(template.flat_vertices(), (template.vertex_count(), 3), &Device::Cpu).unwrap();
        let mut draws = SplitMix64::new(11);
        let out = forward_scheme(&model, &points, &template_t, scheme, steps, Arch::Nmf).unwrap();
        let l_v = chamfer_loss(&out.stages[0], &points).unwrap();
        let p1 = sample_surface(&out.stages[1], &faces, 200, &mut draws).unwrap();
        let p2 = sample_surface(&out.stages[2], &faces, 200, &mut draws).unwrap();
        let l_p1 = chamfer_loss(&p1, &points).unwrap();
        let l_p2 = chamfer_loss(&p2, &points).unwrap();
        let total = (((l_v + (l_p1 * 2.0).unwrap()).unwrap() + (l_p2 * 7.0).unwrap()).unwrap() / 10.0).unwrap();
        let expected_loss = total.to_scalar::<f32>().unwrap() as f64;
        let expected = total.backward().unwrap();

        let mut step =
            EngineStep::with_scheme(&config, template.flat_vertices(), faces, scheme, steps, LossSettings::chamfer(200, weights));
        let mut draws = SplitMix64::new(11);
        let (losses, grads) = step.gradients(&model, &varmap, &[cloud], &mut draws).unwrap().unwrap();
        assert!((losses.total - expected_loss).abs() <= 1e-4 * expected_loss, "{scheme:?}: {} vs {expected_loss}", losses.total);
        let data = varmap.data().lock().unwrap();
        let mut checked = 0;
        for (key, var) in data.iter() {
            if key.contains("running_") {
                continue;
            }
            let a = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{scheme:?} {key}: no engine gradient"));
            let b = expected.get(var.as_tensor()).unwrap();
            let (a, b) = (a.flatten_all().unwrap().to_vec1::<f32>().unwrap(), b.flatten_all().unwrap().to_vec1::<f32>().unwrap());
            let diff: f64 = a.iter().zip(&b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>().sqrt();
            let norm: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum::<f64>().sqrt();
            assert!(diff <= 1e-3 * norm.max(1e-12), "{scheme:?} {key}: relative error {}", diff / norm);
            checked += 1;
        }
        assert!(checked > 80, "{checked} parameters checked");
    }
}
