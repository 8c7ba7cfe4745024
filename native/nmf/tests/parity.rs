//! Parity with an independent PyTorch implementation of the official architecture
//! (tools/parity/make_nmf_fixture.py): the authors' checkpoint format, torchdiffeq dopri5 on
//! the [x | z] state, eval-mode BatchNorm with non-trivial running statistics.
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use meshflow_mesh::progress::Progress;
use meshflow_nmf::network::checkpoint::{self, CheckpointFormat};
use meshflow_nmf::network::model::ProgressSpan;
use meshflow_nmf::{Dynamics, NeuralMeshFlow, NmfConfig, NmfError, Solver};

const TOLERANCE: f32 = 1e-3;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("meshflow-nmf-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

struct Expected {
    tensors: HashMap<String, Tensor>,
    tol: f64,
    rk4_steps: usize,
    config: NmfConfig,
}

impl Expected {
    fn load() -> Self {
        let path = fixture("nmf_small_expected.safetensors");
        let bytes = std::fs::read(&path).unwrap();
        let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).unwrap();
        // The metadata (config, tol, steps) sits in the JSON header.
        let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + header_len]).unwrap();
        let meta = &header["__metadata__"];
        let config = NmfConfig::from_json(meta["config"].as_str().unwrap()).unwrap();
        Expected {
            tensors,
            tol: meta["tol"].as_str().unwrap().parse().unwrap(),
            rk4_steps: meta["rk4_steps"].as_str().unwrap().parse().unwrap(),
            config,
        }
    }

    fn f32(&self, key: &str) -> Vec<f32> {
        self.tensors[key].flatten_all().unwrap().to_vec1::<f32>().unwrap()
    }

    fn i64(&self, key: &str) -> Vec<i64> {
        self.tensors[key].flatten_all().unwrap().to_vec1::<i64>().unwrap()
    }
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn run(model: &NeuralMeshFlow, e: &Expected, solver: &Solver, dynamics: Dynamics) -> meshflow_nmf::FlowOutput {
    let progress = Progress::new();
    model
        .forward(&e.f32("points"), &e.f32("template_vertices"), solver, dynamics, ProgressSpan::whole(&progress))
        .unwrap()
}

fn official_dopri5(e: &Expected) -> Solver {
    Solver::Dopri5 { rtol: e.tol, atol: e.tol, official_norm: true }
}

#[test]
fn torch_zip_checkpoint_matches_pytorch_for_all_three_stages() {
    let e = Expected::load();
    let loaded = checkpoint::load(&fixture("nmf_small.pt")).unwrap();
    assert_eq!(loaded.format, CheckpointFormat::TorchZip);
    assert_eq!(loaded.config, e.config, "config inferred from the shapes");
    assert!(loaded.ignored_keys.iter().all(|k| k.ends_with("num_batches_tracked")), "{:?}", loaded.ignored_keys);
    let model = NeuralMeshFlow::from_tensors(&loaded.config, loaded.tensors).unwrap();

    let code = model.encode(&e.f32("points")).unwrap();
    let code_err = max_abs_diff(&code, &e.f32("code"));
    assert!(code_err <= 1e-4, "encoder code differs by {code_err}");

    let expected_nfe: Vec<usize> = e.i64("dopri5_nfe").iter().map(|&n| n as usize).collect();
    for dynamics in [Dynamics::Fused, Dynamics::Candle] {
        let out = run(&model, &e, &official_dopri5(&e), dynamics);
        for stage in 0..3 {
            let err = max_abs_diff(&out.stages[stage], &e.f32(&format!("dopri5_stage{stage}")));
            eprintln!("{dynamics:?} dopri5 stage {stage}: max abs error {err:.3e}");
            assert!(err <= TOLERANCE, "{dynamics:?} stage {stage} differs by {err}");
        }
        eprintln!("{dynamics:?} nfe {:?} (torchdiffeq {expected_nfe:?})", out.nfe());
        assert_eq!(out.nfe(), expected_nfe, "{dynamics:?}: dopri5 evaluation counts");
    }
}

#[test]
fn rk4_matches_pytorch() {
    let e = Expected::load();
    let model = NeuralMeshFlow::load(&fixture("nmf_small.pt")).unwrap();
    let solver = Solver::Rk4 { steps: e.rk4_steps };
    for dynamics in [Dynamics::Fused, Dynamics::Candle] {
        let out = run(&model, &e, &solver, dynamics);
        for stage in 0..3 {
            let err = max_abs_diff(&out.stages[stage], &e.f32(&format!("rk4_stage{stage}")));
            assert!(err <= TOLERANCE, "{dynamics:?} rk4 stage {stage} differs by {err}");
        }
        assert_eq!(out.nfe(), vec![4 * e.rk4_steps; 6]);
    }
}

#[test]
fn legacy_torch_checkpoint_loads_the_same_weights() {
    let zip = checkpoint::read_tensors(&fixture("nmf_small.pt")).unwrap().0;
    let (legacy, format) = checkpoint::read_tensors(&fixture("nmf_small_legacy.pt")).unwrap();
    assert_eq!(format, CheckpointFormat::TorchLegacy);
    assert_eq!(zip.len(), legacy.len());
    for (key, t) in &zip {
        let l = &legacy[key];
        assert_eq!(t.dims(), l.dims(), "{key}");
        assert_eq!(t.dtype(), l.dtype(), "{key}");
        let diff = (t.to_dtype(DType::F64).unwrap() - l.to_dtype(DType::F64).unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert_eq!(diff, 0.0, "{key}");
    }
}

#[test]
fn template_in_the_fixture_is_the_mesh_core_icosphere() {
    let e = Expected::load();
    let sphere = meshflow_mesh::icosphere::icosphere(2).unwrap();
    let ours: Vec<f32> = sphere.positions.iter().flat_map(|p| p.to_array()).collect();
    assert!(max_abs_diff(&ours, &e.f32("template_vertices")) < 1e-6);
    let faces: Vec<i64> = sphere.triangles.iter().flatten().map(|&v| v as i64).collect();
    assert_eq!(faces, e.i64("template_faces"));
}

#[test]
fn safetensors_round_trip_gives_identical_outputs() {
    let e = Expected::load();
    let out_path = scratch("round_trip.safetensors");
    let converted = checkpoint::convert(&fixture("nmf_small.pt"), &out_path).unwrap();
    assert!(checkpoint::config_path(&out_path).is_file());
    let reloaded = checkpoint::load(&out_path).unwrap();
    assert_eq!(reloaded.format, CheckpointFormat::Safetensors);
    assert_eq!(reloaded.config, converted.config);
    assert!(reloaded.ignored_keys.is_empty());

    let original = NeuralMeshFlow::load(&fixture("nmf_small.pt")).unwrap();
    let round_tripped = NeuralMeshFlow::load(&out_path).unwrap();
    let a = run(&original, &e, &official_dopri5(&e), Dynamics::Fused);
    let b = run(&round_tripped, &e, &official_dopri5(&e), Dynamics::Fused);
    assert_eq!(a.stages, b.stages);
    assert_eq!(a.nfe(), b.nfe());
    // Without the JSON the config is inferred from the shapes.
    std::fs::remove_file(checkpoint::config_path(&out_path)).unwrap();
    assert_eq!(checkpoint::load(&out_path).unwrap().config, converted.config);
}

/// Writes the fixture's tensors, modified by `edit`, as safetensors and loads them.
fn load_edited(name: &str, edit: impl FnOnce(&mut HashMap<String, Tensor>)) -> NmfError {
    let mut tensors = checkpoint::read_tensors(&fixture("nmf_small.pt")).unwrap().0;
    edit(&mut tensors);
    let path = scratch(name);
    candle_core::safetensors::save(&tensors, &path).unwrap();
    NeuralMeshFlow::load(&path).unwrap_err()
}

#[test]
fn bad_checkpoints_name_the_key() {
    let key = "db2.l1.odefunc.l3.weight";
    let err = load_edited("missing.safetensors", |t| {
        t.remove(key);
    });
    assert!(matches!(&err, NmfError::Tensor { key: k, .. } if k == key), "{err}");
    assert!(err.to_string().contains("missing"), "{err}");

    let err = load_edited("shape.safetensors", |t| {
        let w = t[key].narrow(0, 0, 31).unwrap();
        t.insert(key.into(), w);
    });
    assert!(err.to_string().contains(key) && err.to_string().contains("shape"), "{err}");

    let err = load_edited("dtype.safetensors", |t| {
        let w = t[key].to_dtype(DType::I64).unwrap();
        t.insert(key.into(), w);
    });
    assert!(err.to_string().contains(key) && err.to_string().contains("dtype"), "{err}");

    let err = load_edited("nan.safetensors", |t| {
        let w = (t[key].clone() * f64::NAN).unwrap();
        t.insert(key.into(), w);
    });
    assert!(err.to_string().contains(key) && err.to_string().contains("non-finite"), "{err}");

    // A key the shape inference needs.
    let err = load_edited("no_cond.safetensors", |t| {
        t.remove("db1.l1.odefunc.cond.weight");
    });
    assert!(err.to_string().contains("db1.l1.odefunc.cond.weight"), "{err}");
}

#[test]
fn truncated_files_give_errors_not_panics() {
    // safetensors: cut inside the data section names the first tensor that no longer fits.
    let good = scratch("whole.safetensors");
    checkpoint::convert(&fixture("nmf_small.pt"), &good).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let cut = scratch("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() - 100]).unwrap();
    let err = NeuralMeshFlow::load(&cut).unwrap_err();
    assert!(matches!(err, NmfError::Tensor { .. }), "{err}");
    assert!(err.to_string().contains("truncated"), "{err}");
    // Every other cut point, including inside the header, is an error too.
    for len in (0..bytes.len()).step_by(997) {
        std::fs::write(&cut, &bytes[..len]).unwrap();
        assert!(NeuralMeshFlow::load(&cut).is_err(), "cut at {len}");
    }

    for source in ["nmf_small.pt", "nmf_small_legacy.pt"] {
        let bytes = std::fs::read(fixture(source)).unwrap();
        let cut = scratch(&format!("cut_{source}"));
        for len in (16..bytes.len()).step_by(1499).chain([bytes.len() - 1]) {
            std::fs::write(&cut, &bytes[..len]).unwrap();
            let err = NeuralMeshFlow::load(&cut).unwrap_err();
            assert!(
                matches!(err, NmfError::Tensor { .. } | NmfError::Checkpoint { .. }),
                "{source} cut at {len}: {err}"
            );
        }
    }
    // The legacy loader names the tensor whose storage is cut off.
    let bytes = std::fs::read(fixture("nmf_small_legacy.pt")).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() - 10]).unwrap();
    let err = NeuralMeshFlow::load(&cut).unwrap_err();
    assert!(matches!(err, NmfError::Tensor { .. }) && err.to_string().contains("truncated"), "{err}");

    let garbage = scratch("garbage.bin");
    std::fs::write(&garbage, b"definitely not a checkpoint").unwrap();
    assert!(NeuralMeshFlow::load(&garbage).unwrap_err().to_string().contains("neither"));
    assert!(matches!(NeuralMeshFlow::load(Path::new("/nonexistent/model.pt")).unwrap_err(), NmfError::Io { .. }));
}

#[test]
fn damaged_torch_pickles_never_panic() {
    // Byte flips all over the pickles of both torch formats: each load must return, Ok (a
    // flip inside tensor data) or an error, never panic.
    for source in ["nmf_small_legacy.pt", "nmf_small.pt"] {
        let bytes = std::fs::read(fixture(source)).unwrap();
        let path = scratch(&format!("flipped_{source}"));
        let (mut errors, mut loads) = (0, 0);
        for pos in (0..bytes.len().min(14_000)).step_by(97) {
            let mut damaged = bytes.clone();
            damaged[pos] ^= 0x5a;
            std::fs::write(&path, &damaged).unwrap();
            match checkpoint::load(&path) {
                Ok(_) => loads += 1,
                Err(_) => errors += 1,
            }
        }
        assert!(errors > 0, "{source}: {errors} errors, {loads} loads");
    }
}

#[test]
fn bad_inputs_are_errors() {
    let e = Expected::load();
    let model = NeuralMeshFlow::load(&fixture("nmf_small.pt")).unwrap();
    let progress = Progress::new();
    let template = e.f32("template_vertices");
    let solver = official_dopri5(&e);
    let forward = |points: &[f32], template: &[f32], solver: &Solver| {
        model.forward(points, template, solver, Dynamics::Fused, ProgressSpan::whole(&progress)).unwrap_err()
    };
    assert!(forward(&[], &template, &solver).to_string().contains("no points"));
    assert!(forward(&[0.0, 1.0], &template, &solver).to_string().contains("N×3"));
    let mut nan = e.f32("points");
    nan[7] = f32::NAN;
    assert!(forward(&nan, &template, &solver).to_string().contains("point 2"));
    assert!(forward(&e.f32("points"), &[], &solver).to_string().contains("template"));
    let bad_tol = Solver::Dopri5 { rtol: -1.0, atol: 1e-5, official_norm: true };
    assert!(forward(&e.f32("points"), &template, &bad_tol).to_string().contains("tolerances"));

    // Cancellation is honoured between solves.
    progress.cancel();
    let err = model
        .forward(&e.f32("points"), &template, &solver, Dynamics::Fused, ProgressSpan::whole(&progress))
        .unwrap_err();
    assert!(matches!(err, NmfError::Cancelled));
}
