//! The user-facing reconstruction: normalisation and mapping back, resampling, template
//! topology, certification with re-solves, cancellation and bad input.
use std::path::{Path, PathBuf};

use meshflow_mesh::progress::Progress;
use meshflow_mesh::{PointCloud, Vec3};
use meshflow_nmf::network::checkpoint;
use meshflow_nmf::network::model::ProgressSpan;
use meshflow_nmf::reconstruct::{resample, unit_sphere_normalisation};
use meshflow_nmf::{reconstruct, Dynamics, NeuralMeshFlow, NmfError, ReconstructOptions, Solver, Template};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

fn fixture_points() -> PointCloud {
    let bytes = std::fs::read(fixture("points.npy")).unwrap();
    // 128-byte npy v1 header, then 300×3 little-endian f32.
    let data = &bytes[128..];
    let positions = data
        .chunks_exact(12)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes(c[i * 4..i * 4 + 4].try_into().unwrap());
            Vec3::new(f(0), f(1), f(2))
        })
        .collect::<Vec<_>>();
    assert_eq!(positions.len(), 300);
    PointCloud::new(positions)
}

/// The fixture network with its dynamics made much stronger (weights × `gain`), so that
/// the flows fold the template enough for coarse solves to produce defects.
fn strong_model(gain: f64) -> NeuralMeshFlow {
    let loaded = checkpoint::load(&fixture("nmf_small.pt")).unwrap();
    let mut tensors = loaded.tensors;
    for (key, t) in tensors.iter_mut() {
        if key.contains(".odefunc.") && !key.contains(".cond.") {
            *t = (t.clone() * gain).unwrap();
        }
    }
    NeuralMeshFlow::from_tensors(&loaded.config, tensors).unwrap()
}

fn options(level: u32, solver: Solver, rounds: usize) -> ReconstructOptions {
    ReconstructOptions {
        encoder_points: 500,
        seed: 7,
        template: Template::icosphere(level).unwrap(),
        solver,
        dynamics: Dynamics::Fused,
        max_certification_rounds: rounds,
        ..ReconstructOptions::default()
    }
}

#[test]
fn output_keeps_template_topology_and_is_mapped_back() {
    let model = NeuralMeshFlow::load(&fixture("nmf_small.pt")).unwrap();
    let cloud = fixture_points();
    let opts = options(3, Solver::default(), 2);
    let progress = Progress::new();
    let r = reconstruct(&model, &cloud, &opts, &progress).unwrap();
    assert_eq!(r.mesh.triangles, opts.template.mesh().triangles);
    assert_eq!(r.mesh.vertex_count(), 642);
    assert_eq!(r.uvs.len(), 642);
    assert_eq!(progress.fraction(), 1.0);
    assert_eq!(r.attempts.len(), r.certification_rounds + 1);
    assert_eq!(r.certified, r.defects().is_empty());
    assert_eq!(r.report.faces, 1280);

    // Mapping back: the mesh is the raw network output on the normalised, resampled points,
    // scaled by the input's radius and moved to its centre.
    let (centre, scale) = unit_sphere_normalisation(&cloud.positions).unwrap();
    assert_eq!((centre, scale), (r.centre, r.scale));
    let unit: Vec<Vec3> = cloud.positions.iter().map(|&p| (p - centre) / scale).collect();
    let fed: Vec<f32> = resample(&unit, 500, 7).iter().flat_map(|p| p.to_array()).collect();
    let raw = model
        .forward(&fed, &opts.template.flat_vertices(), &r.attempts.last().unwrap().solver, Dynamics::Fused, ProgressSpan::whole(&Progress::new()))
        .unwrap();
    for (v, p) in raw.vertices().chunks_exact(3).zip(&r.mesh.positions) {
        let expected = Vec3::new(v[0], v[1], v[2]) * scale + centre;
        assert!((expected - *p).length() <= 1e-6 * scale.max(1.0), "{expected} vs {p}");
    }

    // Moving and scaling the input moves and scales the output the same way.
    let moved = PointCloud::new(cloud.positions.iter().map(|&p| p * 3.0 + Vec3::new(10.0, -4.0, 2.5)).collect());
    let r2 = reconstruct(&model, &moved, &opts, &Progress::new()).unwrap();
    for (a, b) in r.mesh.positions.iter().zip(&r2.mesh.positions) {
        let expected = *a * 3.0 + Vec3::new(10.0, -4.0, 2.5);
        assert!((expected - *b).length() < 1e-3, "{expected} vs {b}");
    }
    // Deterministic for a seed.
    let again = reconstruct(&model, &cloud, &opts, &Progress::new()).unwrap();
    assert_eq!(again.mesh.positions, r.mesh.positions);
}

#[test]
fn resampling_is_deterministic_and_exact_in_count() {
    let pts: Vec<Vec3> = (0..50).map(|i| Vec3::new(i as f32, 0.0, 0.0)).collect();
    let down = resample(&pts, 20, 1);
    assert_eq!(down.len(), 20);
    let mut xs: Vec<i32> = down.iter().map(|p| p.x as i32).collect();
    xs.sort();
    xs.dedup();
    assert_eq!(xs.len(), 20, "subsampling draws distinct points");
    assert_eq!(down, resample(&pts, 20, 1));
    assert_ne!(down, resample(&pts, 20, 2));
    let up = resample(&pts, 120, 1);
    assert_eq!(up.len(), 120);
    assert_eq!(&up[..50], &pts[..], "upsampling keeps every point once");
}

#[test]
fn certification_re_solves_and_reports_failure_loudly() {
    let model = strong_model(6.0);
    let cloud = fixture_points();
    let opts = options(3, Solver::Rk4 { steps: 1 }, 2);
    let r = reconstruct(&model, &cloud, &opts, &Progress::new()).unwrap();
    let first = &r.attempts[0];
    assert!(!first.defects.is_empty(), "a one-step solve of a strongly folding flow should leave defects");
    // Each re-solve is stricter than the one before.
    let steps: Vec<usize> = r
        .attempts
        .iter()
        .map(|a| match a.solver {
            Solver::Rk4 { steps } => steps,
            _ => unreachable!(),
        })
        .collect();
    assert_eq!(steps, [1, 2, 4][..steps.len()].to_vec());
    assert_eq!(r.attempts.len(), r.certification_rounds + 1);
    if r.certified {
        assert!(r.defects().is_empty());
        assert_eq!(r.report.self_intersecting_faces + r.report.inconsistent_edges, 0);
        assert_eq!(r.report.shells, 1);
    } else {
        assert_eq!(r.certification_rounds, 2, "gave up only at the limit");
        assert!(!r.defects().is_empty(), "an uncertified result says why");
        let reported = r.report.self_intersecting_faces + r.report.inconsistent_edges;
        assert!(reported > 0 || r.defects().iter().any(|d| d.contains("inside out")));
    }
    // With no rounds allowed the first, defective attempt is returned, flagged.
    let r0 = reconstruct(&model, &cloud, &options(3, Solver::Rk4 { steps: 1 }, 0), &Progress::new()).unwrap();
    assert!(!r0.certified && r0.certification_rounds == 0 && !r0.defects().is_empty());
}

#[test]
fn re_solving_removes_self_intersections_of_a_coarse_solve() {
    // Moderately strong flows: one RK4 step per solve leaves self-intersections that a finer
    // solve of the same (continuous, non-intersecting) flow does not have.
    let model = strong_model(3.0);
    let r = reconstruct(&model, &fixture_points(), &options(3, Solver::Rk4 { steps: 1 }, 3), &Progress::new()).unwrap();
    assert!(r.attempts[0].defects.iter().any(|d| d.contains("self-intersecting")), "{:?}", r.attempts[0].defects);
    assert!(r.certification_rounds >= 1);
    assert_eq!(r.report.self_intersecting_faces, 0, "{:?}", r.defects());
    assert!(!r.defects().iter().any(|d| d.contains("self-intersecting")));
}

#[test]
fn bad_input_and_cancellation_are_errors() {
    let model = NeuralMeshFlow::load(&fixture("nmf_small.pt")).unwrap();
    let opts = options(2, Solver::default(), 1);
    let run = |cloud: &PointCloud| reconstruct(&model, cloud, &opts, &Progress::new()).unwrap_err();
    assert!(run(&PointCloud::new(vec![])).to_string().contains("empty"));
    let mut nan = fixture_points();
    nan.positions[3].y = f32::NAN;
    assert!(run(&nan).to_string().contains("point 3"));
    assert!(run(&PointCloud::new(vec![Vec3::ONE; 10])).to_string().contains("coincide"));
    let mut bad = opts.clone();
    bad.solver = Solver::Rk4 { steps: 0 };
    let err = reconstruct(&model, &fixture_points(), &bad, &Progress::new()).unwrap_err();
    assert!(err.to_string().contains("steps"), "{err}");

    let progress = Progress::new();
    progress.cancel();
    let err = reconstruct(&model, &fixture_points(), &opts, &progress).unwrap_err();
    assert!(matches!(err, NmfError::Cancelled), "{err}");
}
