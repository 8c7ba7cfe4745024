//! The fit engine's loss and gradient against torch autograd (tools/parity/make_fit_step_fixture.py):
//! one step of the fit loss with both regularisers on seeded random weights, reference in
//! float64; every parameter's gradient and the code's (training's path into the encoder). The engine's dynamics products run on whichever `gemm` kernel this CPU selects
//! (AVX-512, AVX2+FMA or scalar), so running this test on a machine is the parity check of
//! that machine's kernel.
use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use meshflow_mesh::rng::SplitMix64;
use meshflow_mesh::Vec3;
use meshflow_nmf::fit::engine::{FitEngine, LossSettings};
use meshflow_nmf::fit::params::FlowLayout;
use meshflow_nmf::NmfConfig;

fn relative_error(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let diff: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let norm: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    diff.sqrt() / norm.sqrt().max(1e-30)
}

#[test]
fn the_engine_gradient_matches_torch_autograd() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fit_step_torch.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + header_len]).unwrap();
    let meta = &header["__metadata__"];
    let text = |key: &str| meta[key].as_str().unwrap().to_string();
    let config = NmfConfig::from_json(&text("config")).unwrap();
    let weights: Vec<f64> = serde_json::from_str(&text("weights")).unwrap();
    let f32s = |key: &str| tensors[key].flatten_all().unwrap().to_vec1::<f32>().unwrap();

    let faces: Vec<[u32; 3]> = tensors["template_faces"]
        .flatten_all()
        .unwrap()
        .to_vec1::<i64>()
        .unwrap()
        .chunks_exact(3)
        .map(|f| [f[0] as u32, f[1] as u32, f[2] as u32])
        .collect();
    let target: Vec<Vec3> = f32s("target").chunks_exact(3).map(Vec3::from_slice).collect();
    let layout = FlowLayout::new(&config);
    let params: HashMap<String, Tensor> =
        layout.entries.iter().map(|(key, _, _)| (key.clone(), tensors[key.as_str()].clone())).collect();
    let mut engine = FitEngine::new(
        &config,
        layout.gather(&params).unwrap(),
        &f32s("code"),
        &f32s("template_vertices"),
        &faces,
        text("rk4_steps").parse().unwrap(),
        LossSettings {
            surface_samples: text("surface_samples").parse().unwrap(),
            weights: [weights[0], weights[1], weights[2]],
            laplacian: text("laplacian").parse().unwrap(),
            edge_length: text("edge_length").parse().unwrap(),
            normal: 0.0,
        },
    )
    .unwrap();
    let mut rng = SplitMix64::new(text("seed").parse().unwrap());
    let loss = engine.loss_and_gradient(&target, &mut rng).unwrap();
    let expected: f64 = text("loss").parse().unwrap();
    eprintln!("loss: engine {loss}, torch float64 {expected}");
    assert!((loss - expected).abs() <= 1e-5 * expected, "loss {loss} vs torch {expected}");
    for k in 0..3 {
        let e = relative_error(&engine.stages()[k], &f32s(&format!("stage{k}")));
        assert!(e < 1e-6, "stage {k}: relative error {e}");
    }
    let mut errors: Vec<(String, f64)> = layout
        .entries
        .iter()
        .map(|(key, _, range)| (key.clone(), relative_error(&engine.gradient()[range.clone()], &f32s(&format!("grad.{key}")))))
        .collect();
    errors.push(("code".into(), relative_error(engine.code_gradient(), &f32s("grad.code"))));
    errors.sort_by(|a, b| b.1.total_cmp(&a.1));
    eprintln!("worst relative gradient errors against torch float64: {:?}", &errors[..5]);
    // The tolerance: float32 accumulation over 48 dynamics evaluations against a float64
    // reference; measured 2026-12-22 on the AVX2 EPYC: 3.5e-6 at worst (docs/fit.md).
    let bad: Vec<_> = errors.iter().filter(|(_, e)| *e > 1e-4).collect();
    assert!(bad.is_empty(), "gradients off: {bad:?}");
}
