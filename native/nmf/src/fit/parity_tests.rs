//! The engine's hand-written backward against candle autograd on the same graph: one
//! dynamics evaluation on seeded random weights, and the whole fit loss on the shipped
//! model with the same draws.
use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

use super::dynamics_grad::{self, Activations, DynamicsGrad, DynamicsView, PackedWeights, VjpScratch};
use super::engine::{FitEngine, LossSettings};
use super::params::FlowLayout;
use super::*;
use crate::network::ode_func::OdeFunc;
use meshflow_mesh::rng::SplitMix64;

/// ‖a − b‖ / ‖b‖ (Euclidean): a scale-free error of a whole gradient. (A max-norm error is
/// dominated by the few rows whose ReLU sits at 0 within rounding, where the two paths may
/// take different sides.)
fn relative_error(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let diff: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let norm: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (diff.sqrt() / norm.sqrt().max(1e-30)) as f32
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn the_dynamics_vjp_matches_candle_autograd() {
    // Widths that are not multiples of any SIMD width (the portable path only), partial
    // register tiles, and the shipped width; every path this CPU runs.
    for (hidden, latent, rows) in [(37usize, 11usize, 200usize), (64, 16, 131), (128, 256, 97)] {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let func = OdeFunc::new(hidden, latent, vb).unwrap();
        let mut rng = SplitMix64::new(hidden as u64);
        // Non-zero biases (candle initialises them randomly too, but make sure).
        for (_, var) in varmap.data().lock().unwrap().iter() {
            let n = var.as_tensor().elem_count();
            let v: Vec<f32> = (0..n).map(|_| rng.symmetric(0.3)).collect();
            var.set(&Tensor::from_vec(v, var.as_tensor().dims(), &Device::Cpu).unwrap()).unwrap();
        }
        let z: Vec<f32> = (0..latent).map(|_| rng.symmetric(1.0)).collect();
        let x: Vec<f32> = (0..rows * 3).map(|_| rng.symmetric(1.0)).collect();
        let gout: Vec<f32> = (0..rows * 3).map(|_| rng.symmetric(1.0)).collect();

        // candle: L = Σ gout ⊙ f(x), so ∂L/∂θ is the VJP.
        let code = Tensor::from_vec(z.clone(), (1, latent), &Device::Cpu).unwrap();
        let xv = Var::from_vec(x.clone(), (rows, 3), &Device::Cpu).unwrap();
        let s = func.shape_condition(&code).unwrap();
        let v = func.velocity(xv.as_tensor(), &s).unwrap();
        let loss = (v.clone() * Tensor::from_vec(gout.clone(), (rows, 3), &Device::Cpu).unwrap()).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let grad_of = |key: &str| {
            let data = varmap.data().lock().unwrap();
            values(grads.get(data[key].as_tensor()).unwrap())
        };

        let w = func.weights().unwrap();
        let s_values = values(&s);
        let view = DynamicsView {
            hidden,
            l1_w: &w.l1_w,
            l1_b: &w.l1_b,
            l2_w: &w.l2_w,
            l2_b: &w.l2_b,
            l3_w: &w.l3_w,
            l3_b: &w.l3_b,
            l4_w: &w.l4_w,
            l4_b: &w.l4_b,
            s: &s_values,
        };
        for mut packed in [PackedWeights::new(hidden), PackedWeights::portable(hidden)] {
            packed.update(&view);
            let path = packed.path_name();
            let mut act = Activations::new(rows, hidden);
            let mut out = vec![0.0f32; rows * 3];
            dynamics_grad::forward(&view, &packed, &x, &mut act, &mut out);
            assert!(relative_error(&out, &values(&v)) < 1e-5, "{path}: forward");
            let mut grad = DynamicsGrad::zeros(hidden);
            let mut gx = vec![0.0f32; rows * 3];
            // Twice into the same workspace: the second must not see the first's scratch.
            let mut scratch = VjpScratch::new(rows, hidden);
            dynamics_grad::backward(&view, &packed, &x, &gout, &act, &mut scratch, &mut grad, &mut gx);
            grad.clear();
            dynamics_grad::backward(&view, &packed, &x, &gout, &act, &mut scratch, &mut grad, &mut gx);
            let tol = 1e-4;
            assert!(relative_error(&gx, &values(&grads.get(xv.as_tensor()).unwrap())) < tol, "{path}: ∂x");
            // ∂s maps to cond through s = tanh(cond z + b).
            let gpre: Vec<f32> = grad.s.iter().zip(&s_values).map(|(g, s)| g * (1.0 - s * s)).collect();
            let gcond_w: Vec<f32> = gpre.iter().flat_map(|g| z.iter().map(move |z| g * z)).collect();
            assert!(relative_error(&gpre, &grad_of("cond.bias")) < tol, "∂cond.bias");
            assert!(relative_error(&gcond_w, &grad_of("cond.weight")) < tol, "∂cond.weight");
            for (mine, key) in [
                (&grad.l1_w, "l1.weight"),
                (&grad.l1_b, "l1.bias"),
                (&grad.l2_w, "l2.weight"),
                (&grad.l2_b, "l2.bias"),
                (&grad.l3_w, "l3.weight"),
                (&grad.l3_b, "l3.bias"),
                (&grad.l4_w, "l4.weight"),
                (&grad.l4_b, "l4.bias"),
            ] {
                let e = relative_error(mine, &grad_of(key));
                assert!(e < tol, "{path} hidden {hidden}: {key} relative error {e}");
            }
        }
    }
}

/// The whole fit loss and its gradient for every fitted tensor, engine vs candle autograd,
/// on the shipped model and the bundled vase, same target and same surface draws.
#[test]
fn the_fit_gradient_matches_candle_autograd() {
    fit_gradient_matches_candle_autograd(Scheme::Rk4);
}

/// The same for the cheaper schemes (their backward is its own code in the engine).
#[test]
fn the_midpoint_and_euler_fit_gradients_match_candle_autograd() {
    fit_gradient_matches_candle_autograd(Scheme::Midpoint);
    fit_gradient_matches_candle_autograd(Scheme::Euler);
}

fn fit_gradient_matches_candle_autograd(scheme: Scheme) {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/nmf-small.safetensors");
    let checkpoint = crate::network::checkpoint::load(&path).unwrap();
    let cloud_path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../blend-scenes/samples/vase.ply");
    let cloud = meshflow_mesh::io::read_points(&cloud_path).unwrap();
    let options = FitOptions { rk4_steps: 2, ..FitOptions::default() };
    let input = prepare_input(&cloud, &options.reconstruct).unwrap();
    let config = &checkpoint.config;
    let pretrained = NeuralMeshFlow::from_tensors(config, checkpoint.tensors.clone()).unwrap();
    let code = pretrained.encode(&input.encoder_input).unwrap();
    let template = Template::icosphere(3).unwrap();
    let faces = template.mesh().triangles.clone();
    let target = resample(&input.unit_points, 2048, 5);

    // candle autograd.
    let varmap = copy_to_varmap(&checkpoint.tensors).unwrap();
    let model = NeuralMeshFlow::new(config, VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
    let code_t = Tensor::from_vec(code.clone(), (1, config.latent), &Device::Cpu).unwrap();
    let template_t = Tensor::from_vec(template.flat_vertices(), (template.vertex_count(), 3), &Device::Cpu).unwrap();
    let target_flat: Vec<f32> = target.iter().flat_map(|p| p.to_array()).collect();
    let target_t = Tensor::from_vec(target_flat, (1, 2048, 3), &Device::Cpu).unwrap();
    let mut rng = SplitMix64::new(99);
    let [s0, s1, s2] = flow_stages(&model, &code_t, &template_t, scheme, 2).unwrap();
    let l_v = chamfer_loss(&s0.unsqueeze(0).unwrap(), &target_t).unwrap();
    let p1 = sample_surface(&s1.unsqueeze(0).unwrap(), &faces, 2048, &mut rng).unwrap();
    let l_p1 = chamfer_loss(&p1, &target_t).unwrap();
    let p2 = sample_surface(&s2.unsqueeze(0).unwrap(), &faces, 2048, &mut rng).unwrap();
    let l_p2 = chamfer_loss(&p2, &target_t).unwrap();
    let total = (((l_v + (l_p1 * 2.0).unwrap()).unwrap() + (l_p2 * 7.0).unwrap()).unwrap() / 10.0).unwrap();
    let loss_candle = total.to_scalar::<f32>().unwrap() as f64;
    let grads = total.backward().unwrap();

    // The engine.
    let layout = FlowLayout::new(config);
    let mut engine = FitEngine::with_scheme(
        config,
        layout.gather(&checkpoint.tensors).unwrap(),
        &code,
        &template.flat_vertices(),
        &faces,
        scheme,
        2,
        LossSettings::chamfer(2048, [1.0, 2.0, 7.0]),
        crate::fit::engine::KEEP_ACTIVATIONS_BYTES,
    )
    .unwrap();
    let mut rng = SplitMix64::new(99);
    let loss = engine.loss_and_gradient(&target, &mut rng).unwrap();
    assert!(engine.keeps_activations(), "the shipped model's level-3 fit keeps its activations");
    // The checkpointed path (activations recomputed in the backward) gives the same floats.
    let mut recompute = FitEngine::with_scheme(
        config,
        layout.gather(&checkpoint.tensors).unwrap(),
        &code,
        &template.flat_vertices(),
        &faces,
        scheme,
        2,
        LossSettings::chamfer(2048, [1.0, 2.0, 7.0]),
        0,
    )
    .unwrap();
    assert!(!recompute.keeps_activations());
    assert_eq!(recompute.loss_and_gradient(&target, &mut SplitMix64::new(99)).unwrap(), loss);
    assert_eq!(recompute.gradient(), engine.gradient(), "kept and recomputed activations");
    assert!((loss - loss_candle).abs() < 1e-4 * loss_candle, "{scheme:?}: loss {loss} vs candle {loss_candle}");
    for (k, stage) in [&s0, &s1, &s2].into_iter().enumerate() {
        assert!(relative_error(&engine.stages()[k], &values(stage)) < 1e-5, "{scheme:?}: stage {k}");
    }
    let data = varmap.data().lock().unwrap();
    let mut worst: HashMap<String, f32> = HashMap::new();
    for (key, _, range) in &layout.entries {
        let reference = values(grads.get(data[key].as_tensor()).unwrap());
        let e = relative_error(&engine.gradient()[range.clone()], &reference);
        worst.insert(key.clone(), e);
    }
    // Measured (2026-12-22, AVX2 EPYC): ≤ 1e-3 for 74 of the 76 tensors, 2.4e-3 at worst
    // (db3.l2's first layer, whose gradient is a sum with heavy cancellation).
    let mut sorted: Vec<_> = worst.iter().collect();
    sorted.sort_by(|a, b| b.1.total_cmp(a.1));
    eprintln!("{scheme:?}: worst relative gradient errors: {:?}", &sorted[..6]);
    let bad: Vec<_> = worst.iter().filter(|(_, &e)| e > 5e-3).collect();
    assert!(bad.is_empty(), "{scheme:?}: gradients off: {bad:?}");
}

/// The normal term is added to the loss only when the step is given the target's normals
/// and its weight is positive, by exactly `weight · L_n`, and it changes the gradient.
#[test]
fn the_normal_term_enters_only_with_normals() {
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let checkpoint = crate::network::checkpoint::load(&root.join("models/nmf-small.safetensors")).unwrap();
    let cloud = meshflow_mesh::io::read_points(&root.join("blend-scenes/samples/vase.ply")).unwrap();
    let input = prepare_input(&cloud, &FitOptions::default().reconstruct).unwrap();
    let normals_all = input.unit_normals.as_ref().expect("the sample vase has normals");
    let config = &checkpoint.config;
    let code = NeuralMeshFlow::from_tensors(config, checkpoint.tensors.clone()).unwrap().encode(&input.encoder_input).unwrap();
    let template = Template::icosphere(3).unwrap();
    let picked = resample_indices(input.unit_points.len(), 1024, 3);
    let target: Vec<_> = picked.iter().map(|&i| input.unit_points[i]).collect();
    let normals: Vec<_> = picked.iter().map(|&i| normals_all[i]).collect();
    let layout = FlowLayout::new(config);
    let settings = LossSettings { normal: 0.1, ..LossSettings::chamfer(1024, [1.0, 2.0, 7.0]) };
    let mut engine = FitEngine::new(
        config,
        layout.gather(&checkpoint.tensors).unwrap(),
        &code,
        &template.flat_vertices(),
        &template.mesh().triangles,
        2,
        settings,
    )
    .unwrap();
    let without = engine.loss_and_gradient_with_normals(&target, None, &mut SplitMix64::new(7)).unwrap();
    assert!(engine.normal_loss().is_nan());
    let grad_without = engine.gradient().to_vec();
    let with = engine.loss_and_gradient_with_normals(&target, Some(&normals), &mut SplitMix64::new(7)).unwrap();
    let l_n = engine.normal_loss();
    assert!(l_n > 0.0 && l_n < 1.0, "L_n = {l_n}");
    assert!((with - without - 0.1 * l_n).abs() < 1e-9, "{with} − {without} vs 0.1 · {l_n}");
    assert!(relative_error(engine.gradient(), &grad_without) > 1e-4, "the normal term moved no gradient");
    let err = engine.loss_and_gradient_with_normals(&target, Some(&normals[1..]), &mut SplitMix64::new(7)).unwrap_err();
    assert!(err.to_string().contains("normals"), "{err}");
}
