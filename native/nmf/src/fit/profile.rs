//! Per-phase timings of fit steps, for the benchmark in `bench/fit` (`meshflow-nmf`'s
//! `fit_step` example). Both backends run the plain step of [`super::fit_tensors`]
//! ([`FitOptions::plain_step`]): the same draws per iteration, the same Adam, from the same
//! pretrained weights and code.
use std::collections::HashMap;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use meshflow_mesh::PointCloud;

use super::engine::{FitEngine, LossSettings};
use super::params::FlowLayout;
use super::*;

/// Seconds of one step, by phase. For the engine `sampling` is 0 (it is part of `chamfer`,
/// the whole loss with its gradient).
#[derive(Clone, Copy, Debug, Default)]
pub struct PhaseTimes {
    pub forward: f64,
    pub sampling: f64,
    pub chamfer: f64,
    pub backward: f64,
    pub adam: f64,
    pub total: f64,
    /// CPU seconds of the whole process during the step (all threads; Linux only, else NaN;
    /// 10 ms ticks). On a machine shared with other jobs it is steadier than wall time.
    pub cpu: f64,
    pub loss: f64,
}

/// User + system CPU seconds of this process so far, from /proc (NaN where unavailable).
fn process_cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the ")" of the command name: utime is field 14, stime 15 (clock ticks,
    // 100 per second on Linux).
    let fields: Vec<&str> = stat.rsplit_once(')').map_or("", |(_, rest)| rest).split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (ticks(11) + ticks(12)) / 100.0
}

/// Runs `steps` fit steps with `options.backend` and returns each one's phases.
pub fn step_times(
    config: &NmfConfig,
    tensors: &HashMap<String, Tensor>,
    points: &PointCloud,
    options: &FitOptions,
    steps: usize,
) -> Result<Vec<PhaseTimes>> {
    // The step itself, at one level and a constant rate, so both backends run the same work.
    let options = &options.plain_step();
    options.validate()?;
    let input = prepare_input(points, &options.reconstruct)?;
    let pretrained = NeuralMeshFlow::from_tensors(config, tensors.clone())?;
    let code = pretrained.encode(&input.encoder_input)?;
    let template = Template::icosphere(options.template_level)?;
    let faces = template.mesh().triangles.clone();
    let [w0, w1, w2] = options.loss_weights;
    let weight_sum = w0 + w1 + w2;
    let mut out = Vec::with_capacity(steps);
    let draw = |i: usize| step_draw(&input, options.seed, i, options.target_points);
    match options.backend {
        FitBackend::Engine => {
            let layout = FlowLayout::new(config);
            let mut engine = FitEngine::with_scheme(
                config,
                layout.gather(tensors)?,
                &code,
                &template.flat_vertices(),
                &faces,
                options.scheme,
                options.rk4_steps,
                LossSettings::chamfer(options.surface_samples, options.loss_weights),
                crate::fit::engine::KEEP_ACTIVATIONS_BYTES,
            )?;
            for i in 0..steps {
                let (mut rng, target) = draw(i);
                let (start, cpu_start) = (Instant::now(), process_cpu_seconds());
                let loss = engine.step(&target, &mut rng, options.learning_rate)?;
                let total = start.elapsed().as_secs_f64();
                let cpu = process_cpu_seconds() - cpu_start;
                let t = engine.times;
                out.push(PhaseTimes {
                    forward: t.forward,
                    sampling: 0.0,
                    chamfer: t.loss,
                    backward: t.backward,
                    adam: t.adam,
                    total,
                    cpu,
                    loss,
                });
            }
        }
        FitBackend::Autograd => {
            let varmap = copy_to_varmap(tensors)?;
            let model = NeuralMeshFlow::new(config, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu))?;
            let params = fitted_parameters(&varmap);
            let mut adam = Adam::new(params)?;
            let code = Tensor::from_vec(code, (1, config.latent), &Device::Cpu)?;
            let template = Tensor::from_vec(template.flat_vertices(), (template.vertex_count(), 3), &Device::Cpu)?;
            for i in 0..steps {
                let (mut rng, target) = draw(i);
                let (start, cpu_start) = (Instant::now(), process_cpu_seconds());
                let target: Vec<f32> = target.iter().flat_map(|p| p.to_array()).collect();
                let target = Tensor::from_vec(target, (1, options.target_points, 3), &Device::Cpu)?;
                let [s0, s1, s2] = flow_stages(&model, &code, &template, options.scheme, options.rk4_steps)?;
                let t_forward = Instant::now();
                let p1 = sample_surface(&s1.unsqueeze(0)?, &faces, options.surface_samples, &mut rng)?;
                let p2 = sample_surface(&s2.unsqueeze(0)?, &faces, options.surface_samples, &mut rng)?;
                let t_sampling = Instant::now();
                let l_v = chamfer_loss(&s0.unsqueeze(0)?, &target)?;
                let l_p1 = chamfer_loss(&p1, &target)?;
                let l_p2 = chamfer_loss(&p2, &target)?;
                let total = ((((&l_v * w0)? + (&l_p1 * w1)?)? + (&l_p2 * w2)?)? / weight_sum)?;
                let loss = total.to_scalar::<f32>()? as f64;
                let t_chamfer = Instant::now();
                let grads = total.backward()?;
                let t_backward = Instant::now();
                adam.step(&grads, options.learning_rate)?;
                let t_adam = Instant::now();
                out.push(PhaseTimes {
                    forward: (t_forward - start).as_secs_f64(),
                    sampling: (t_sampling - t_forward).as_secs_f64(),
                    chamfer: (t_chamfer - t_sampling).as_secs_f64(),
                    backward: (t_backward - t_chamfer).as_secs_f64(),
                    adam: (t_adam - t_backward).as_secs_f64(),
                    total: (t_adam - start).as_secs_f64(),
                    cpu: process_cpu_seconds() - cpu_start,
                    loss,
                });
            }
        }
    }
    Ok(out)
}

/// What a fit step of [`step_times`] consumes, for re-running the same steps elsewhere (the
/// PyTorch fit step in bench/fit): the code, the template, each step's target, and the
/// engine's first forward (M_p0 of the pretrained weights) as a check of the other side.
pub struct StepInputs {
    pub code: Vec<f32>,
    /// Template vertices, flat V×3, and its faces.
    pub template: Vec<f32>,
    pub faces: Vec<[u32; 3]>,
    /// The target of each step, flat `target_points × 3`.
    pub targets: Vec<Vec<f32>>,
    /// M_p0 of the first forward, flat V×3.
    pub first_stage0: Vec<f32>,
    /// The integration time of each NODE block.
    pub time: f64,
}

/// The inputs of `steps` fit steps of [`step_times`] with the same options.
pub fn step_inputs(
    config: &NmfConfig,
    tensors: &HashMap<String, Tensor>,
    points: &PointCloud,
    options: &FitOptions,
    steps: usize,
) -> Result<StepInputs> {
    options.validate()?;
    let input = prepare_input(points, &options.reconstruct)?;
    let pretrained = NeuralMeshFlow::from_tensors(config, tensors.clone())?;
    let code = pretrained.encode(&input.encoder_input)?;
    let template = Template::icosphere(options.template_level)?;
    let faces = template.mesh().triangles.clone();
    let targets = (0..steps)
        .map(|i| {
            let (_, target) = step_draw(&input, options.seed, i, options.target_points);
            target.iter().flat_map(|p| p.to_array()).collect()
        })
        .collect();
    let layout = FlowLayout::new(config);
    let mut engine = FitEngine::new(
        config,
        layout.gather(tensors)?,
        &code,
        &template.flat_vertices(),
        &faces,
        options.rk4_steps,
        LossSettings::chamfer(options.surface_samples, options.loss_weights),
    )?;
    let mut rng = SplitMix64::new(options.seed);
    let target = resample(&input.unit_points, options.target_points, rng.next_u64());
    engine.loss_and_gradient(&target, &mut rng)?;
    Ok(StepInputs {
        code,
        template: template.flat_vertices(),
        faces,
        targets,
        first_stage0: engine.stages()[0].clone(),
        time: config.time,
    })
}
