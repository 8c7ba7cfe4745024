use glam::Vec3;

use super::*;
use crate::rng::SplitMix64;

fn ellipsoid_points(axes: Vec3, n: usize, seed: u64) -> Vec<Vec3> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| loop {
            let p = Vec3::new(rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(1.0));
            if p.length() > 0.1 && p.length() <= 1.0 {
                break p.normalize() * axes + Vec3::new(3.0, -1.0, 0.5);
            }
        })
        .collect()
}

#[test]
fn sphere_topology_keeps_the_icosphere_order_and_uvs() {
    let points = ellipsoid_points(Vec3::new(2.0, 1.0, 0.6), 10_000, 1);
    let options = SurfaceOptions { topology: TopologyChoice::Sphere, faces: 5000, ..SurfaceOptions::default() };
    let s = reconstruct_surface(&points, &options, &Progress::new()).unwrap();
    let sphere = icosphere(4).unwrap();
    assert_eq!(s.mesh.triangles, sphere.triangles);
    assert_eq!(s.uvs.as_ref().unwrap().len(), sphere.vertex_count());
    assert_eq!((s.report.genus, s.report.shells, s.report.certified), (0, 1, true));
    assert_eq!(s.report.stages.len(), 3, "levels 2, 3, 4");
    assert!(s.report.quality.share_under_10deg < 0.02, "{:?}", s.report.quality);
    // Every vertex ends close to the ellipsoid.
    let worst = s
        .mesh
        .positions
        .iter()
        .map(|p| (((*p - Vec3::new(3.0, -1.0, 0.5)) / Vec3::new(2.0, 1.0, 0.6)).length() - 1.0).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 0.05, "worst relative gap {worst}");
}

#[test]
fn a_user_template_of_genus_one_keeps_its_genus() {
    let template = crate::refine::tests::torus(1.0, 0.4, 24, 12);
    let mut rng = SplitMix64::new(4);
    let points: Vec<Vec3> = (0..6000)
        .map(|_| {
            let (u, v) = (rng.next_f32() * std::f32::consts::TAU, rng.next_f32() * std::f32::consts::TAU);
            let r = 2.0 + 0.5 * v.cos();
            Vec3::new(r * u.cos(), 0.5 * v.sin(), r * u.sin())
        })
        .collect();
    let options = SurfaceOptions { topology: TopologyChoice::Template(template), faces: 2400, ..SurfaceOptions::default() };
    let s = reconstruct_surface(&points, &options, &Progress::new()).unwrap();
    assert_eq!((s.report.genus, s.report.shells), (1, 1));
    assert_eq!(s.mesh.face_count(), 576 * 4, "one subdivision is nearest the budget");
    assert!(s.report.genus_reason.contains("genus 1"), "{}", s.report.genus_reason);
    assert_eq!(s.check.self_intersecting_faces, 0);
}

#[test]
fn bad_requests_are_named_errors() {
    let points = ellipsoid_points(Vec3::ONE, 500, 2);
    let sphere = |faces| SurfaceOptions { topology: TopologyChoice::Sphere, faces, ..SurfaceOptions::default() };
    let err = reconstruct_surface(&points, &sphere(10), &Progress::new()).unwrap_err().to_string();
    assert!(err.contains("face budget"), "{err}");
    let err = reconstruct_surface(&[Vec3::ONE; 20], &sphere(1000), &Progress::new()).unwrap_err().to_string();
    assert!(err.contains("coincide"), "{err}");
    let err = reconstruct_surface(&[], &sphere(1000), &Progress::new()).unwrap_err().to_string();
    assert!(err.contains("empty"), "{err}");
    let mut open = icosphere(2).unwrap();
    open.triangles.truncate(10);
    let options = SurfaceOptions { topology: TopologyChoice::Template(open), ..SurfaceOptions::default() };
    let err = reconstruct_surface(&points, &options, &Progress::new()).unwrap_err().to_string();
    assert!(err.contains("template mesh is not closed") && err.contains("boundary edges"), "{err}");
    let progress = Progress::new();
    progress.cancel();
    assert!(matches!(reconstruct_surface(&points, &sphere(1000), &progress), Err(MeshError::Cancelled)));
}

#[test]
fn sphere_levels_follow_the_budget() {
    assert_eq!(sphere_level(5000), 4);
    assert_eq!(sphere_level(10_000), 4);
    assert_eq!(sphere_level(20_000), 5);
    assert_eq!(sphere_level(1), 1);
    assert_eq!(sphere_level(10_000_000), MAX_LEVEL);
}

#[test]
fn auto_topology_finds_a_torus_and_two_separate_balls() {
    let mut rng = SplitMix64::new(9);
    let torus: Vec<Vec3> = (0..10_000)
        .map(|_| {
            let (u, v) = (rng.next_f32() * std::f32::consts::TAU, rng.next_f32() * std::f32::consts::TAU);
            let r = 1.0 + 0.35 * v.cos();
            Vec3::new(r * u.cos(), 0.35 * v.sin(), r * u.sin())
        })
        .collect();
    let s = reconstruct_surface(&torus, &SurfaceOptions { faces: 4000, ..SurfaceOptions::default() }, &Progress::new()).unwrap();
    assert_eq!((s.report.genus, s.report.shells, s.report.topology), (1, 1, "auto"), "{}", s.report.genus_reason);
    assert!(s.report.genus_reason.contains("genus 1"), "{}", s.report.genus_reason);
    assert!(s.report.template.is_some());
    assert_eq!(s.check.self_intersecting_faces, 0);
    // Every vertex ends near the tube.
    let worst = s
        .mesh
        .positions
        .iter()
        .map(|p| ((Vec3::new(p.x, 0.0, p.z).length() - 1.0).hypot(p.y) - 0.35).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 0.05, "worst distance to the tube {worst}");

    let mut balls = ellipsoid_points(Vec3::ONE, 5000, 3);
    balls.extend(ellipsoid_points(Vec3::ONE, 5000, 4).into_iter().map(|p| p + Vec3::new(3.0, 0.0, 0.0)));
    let s = reconstruct_surface(&balls, &SurfaceOptions { faces: 4000, ..SurfaceOptions::default() }, &Progress::new()).unwrap();
    assert_eq!((s.report.genus, s.report.shells), (0, 2), "{}", s.report.genus_reason);
}

#[test]
fn auto_topology_progress_is_one_monotone_bar() {
    // The template (its closing, then its remesh) and the flow's stages share one bar: a
    // watcher polling it while the job runs never sees it go back. The template used to run
    // the whole bar up to 1 and the flow then started again at 0.15.
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let points = ellipsoid_points(Vec3::new(2.0, 1.0, 0.6), 10_000, 3);
    let progress = Arc::new(Progress::new());
    let done = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (progress, done) = (progress.clone(), done.clone());
        std::thread::spawn(move || {
            let mut seen = Vec::new();
            while !done.load(Ordering::Relaxed) {
                seen.push(progress.fraction());
                std::thread::sleep(std::time::Duration::from_micros(200));
            }
            seen
        })
    };
    let options = SurfaceOptions { faces: 6000, ..SurfaceOptions::default() };
    let s = reconstruct_surface(&points, &options, &progress).unwrap();
    done.store(true, Ordering::Relaxed);
    let seen = watcher.join().unwrap();
    assert!(s.report.stages.len() >= 2, "the template is subdivided once at this budget");
    assert!(seen.len() > 10, "the watcher saw the job run");
    for pair in seen.windows(2) {
        assert!(pair[1] >= pair[0], "progress went back from {} to {}", pair[0], pair[1]);
    }
    assert_eq!(progress.fraction(), 1.0);
}

/// A slab 6e-7 thick (a few f32 steps at these coordinates), tilted: certified as it is,
/// while its 1-to-4 split rounds midpoints onto existing vertices and flattens side faces.
fn slab_whose_split_fails() -> Mesh {
    let positions = vec![
        Vec3::new(2.2982147, -2.7465127, -2.3238795),
        Vec3::new(1.5129982, -2.6799736, -3.0772555),
        Vec3::new(1.8016112, -3.2670293, -3.4299157),
        Vec3::new(2.5868275, -3.3335683, -2.6765397),
        Vec3::new(2.2982144, -2.7465131, -2.3238792),
        Vec3::new(1.5129979, -2.679974, -3.0772552),
        Vec3::new(1.8016108, -3.2670298, -3.4299154),
        Vec3::new(2.5868273, -3.3335688, -2.6765394),
    ];
    let triangles = vec![
        [0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7],
        [0, 1, 5], [0, 5, 4], [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7],
    ];
    Mesh::new(positions, triangles)
}

#[test]
fn a_split_that_fails_the_checker_keeps_the_certified_coarser_mesh() {
    let progress = Progress::new();
    let slab = slab_whose_split_fails();
    let flow = CertifiedFlow::new(slab.clone(), &progress).expect("the slab itself is certified");
    let why = subdivide_certified(&flow, &progress).unwrap().expect_err("the slab's split is not certifiable");
    assert!(why.contains("kept the certified 12-face mesh") && why.contains("48 faces"), "{why}");
    assert_eq!(flow.mesh().positions, slab.positions, "the flow keeps its mesh");

    let sphere = CertifiedFlow::new(icosphere(2).unwrap(), &progress).unwrap();
    let finer = subdivide_certified(&sphere, &progress).unwrap().expect("an icosphere's split is certified");
    assert_eq!(finer.mesh().face_count(), 4 * sphere.mesh().face_count());
}
