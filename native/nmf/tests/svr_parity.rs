//! The authors' SVR layout (torchvision ResNet-18 + `decoder.{0,2,4}`) against torchvision
//! itself (tools/parity/make_svr_fixture.py). The 24 M weights are regenerated here from the
//! same seeded splitmix64 rule the script used, written as an authors'-style file (`module.`
//! keys, no config: sizes inferred) and loaded through `SvrModel::load`.
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use meshflow_mesh::rng::SplitMix64;
use meshflow_nmf::svr::{Preprocessing, SvrConfig, SvrModel};

const SEED: u64 = 0x5F20_2020_0137;
/// Largest allowed absolute difference (the random network's outputs are O(10–100); measured
/// 4e-5 on the logits, 1e-4 on the points).
const TOLERANCE: f32 = 1e-3;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn fnv1a64(text: &str) -> u64 {
    text.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01B3))
}

/// make_svr_fixture.py's `generated_tensor`, bit for bit.
fn generated_tensor(key: &str, shape: &[usize]) -> Tensor {
    let count: usize = shape.iter().product();
    let mut rng = SplitMix64::new(SEED ^ fnv1a64(key));
    let leaf = key.rsplit('.').next().unwrap();
    let is_bn = shape.len() == 1 && !key.starts_with("decoder.") && !key.starts_with("encoder.fc.");
    let (lo, hi) = if is_bn && (leaf == "weight" || leaf == "running_var") {
        (0.5f32, 1.5f32)
    } else if leaf == "bias" || leaf == "running_mean" {
        (-0.1, 0.1)
    } else {
        let fan_in: usize = shape[1..].iter().product();
        let bound = (6.0f32 / fan_in as f32).sqrt();
        (-bound, bound)
    };
    let values: Vec<f32> = (0..count).map(|_| rng.next_f32() * (hi - lo) + lo).collect();
    Tensor::from_vec(values, shape, &Device::Cpu).unwrap()
}

fn max_error(actual: &Tensor, expected: &Tensor) -> (f32, f32) {
    let a = actual.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let e = expected.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(a.len(), e.len());
    let err = a.iter().zip(&e).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    let scale = e.iter().map(|v| v.abs()).fold(1.0, f32::max);
    (err, err / scale)
}

#[test]
fn authors_resnet18_layout_matches_torchvision() {
    // The keys and shapes the network asks for, from a VarMap-backed build.
    let varmap = VarMap::new();
    SvrModel::new(&SvrConfig::authors(), VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu)).unwrap();
    let shapes: Vec<(String, Vec<usize>)> =
        varmap.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.as_tensor().dims().to_vec())).collect();
    assert_eq!(shapes.len(), 102 + 6, "ResNet-18 has 102 float tensors (+ num_batches_tracked), the decoder 6");
    // Written as the authors' DataParallel keys, without a config beside it.
    let tensors: HashMap<String, Tensor> =
        shapes.iter().map(|(k, s)| (format!("module.{k}"), generated_tensor(k, s))).collect();
    let dir = std::env::temp_dir().join(format!("meshflow-svr-parity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("points_svr_generated.safetensors");
    candle_core::safetensors::save(&tensors, &path).unwrap();
    let model = SvrModel::load(&path).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(model.preprocessing(), Preprocessing::AuthorsQuirks);
    assert_eq!(model.points(), 1024);
    assert_eq!(model.input_size(), (137, 137));

    let expected = candle_core::safetensors::load(fixture("svr_resnet18_expected.safetensors"), &Device::Cpu).unwrap();
    let image = (expected["image_u8"].to_dtype(DType::F32).unwrap() / 255.0).unwrap().unsqueeze(0).unwrap();
    let logits = model.encode(&image).unwrap().squeeze(0).unwrap();
    let (abs, rel) = max_error(&logits, &expected["logits"]);
    eprintln!("ResNet-18 logits: max |error| {abs:.2e} ({rel:.2e} of the largest)");
    assert!(abs <= TOLERANCE, "logits differ from torchvision by {abs} ({rel} relative)");
    let points = model.predict_points(&image).unwrap();
    let flat: Vec<f32> = points.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    let points = Tensor::from_vec(flat, (1024, 3), &Device::Cpu).unwrap();
    let (abs, rel) = max_error(&points, &expected["points"]);
    eprintln!("PointsSVR points: max |error| {abs:.2e} ({rel:.2e} of the largest)");
    assert!(abs <= TOLERANCE, "points differ from torch by {abs} ({rel} relative)");
}

/// The generated checkpoint in the authors' own torch.save format (95 MB, not committed):
/// `make_svr_fixture.py --checkpoint PATH`, then `SVR_AUTHORS_CHECKPOINT=PATH cargo test
/// --release -p meshflow-nmf --test svr_parity -- --ignored`.
#[test]
#[ignore]
fn authors_torch_checkpoint_loads_and_matches() {
    let path = std::env::var("SVR_AUTHORS_CHECKPOINT").expect("set SVR_AUTHORS_CHECKPOINT");
    let model = SvrModel::load(Path::new(&path)).unwrap();
    let expected = candle_core::safetensors::load(fixture("svr_resnet18_expected.safetensors"), &Device::Cpu).unwrap();
    let image = (expected["image_u8"].to_dtype(DType::F32).unwrap() / 255.0).unwrap().unsqueeze(0).unwrap();
    let logits = model.encode(&image).unwrap().squeeze(0).unwrap();
    let (abs, rel) = max_error(&logits, &expected["logits"]);
    eprintln!("torch checkpoint logits: max |error| {abs:.2e} ({rel:.2e})");
    assert!(abs <= TOLERANCE);
}
