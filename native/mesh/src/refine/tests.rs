use glam::Vec3;

use super::*;
use crate::certificate::Certificate;
use crate::icosphere::icosphere;
use crate::rng::SplitMix64;

/// A closed torus grid (major radius `big`, minor `small`), faces wound outward: genus 1.
pub(crate) fn torus(big: f32, small: f32, around: u32, tube: u32) -> Mesh {
    let mut positions = Vec::new();
    for i in 0..around {
        let u = i as f32 / around as f32 * std::f32::consts::TAU;
        for j in 0..tube {
            let v = j as f32 / tube as f32 * std::f32::consts::TAU;
            let r = big + small * v.cos();
            positions.push(Vec3::new(r * u.cos(), small * v.sin(), r * u.sin()));
        }
    }
    let id = |i: u32, j: u32| (i % around) * tube + (j % tube);
    let mut triangles = Vec::new();
    for i in 0..around {
        for j in 0..tube {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            triangles.push([a, c, b]);
            triangles.push([a, d, c]);
        }
    }
    let mesh = Mesh::new(positions, triangles);
    if crate::check::geometry::signed_volume(&mesh) < 0.0 {
        Mesh::new(mesh.positions, mesh.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect())
    } else {
        mesh
    }
}

/// `n` points on the torus surface (uniform in the angles, which is close enough here).
fn torus_points(big: f32, small: f32, n: usize, seed: u64) -> Vec<Vec3> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| {
            let u = rng.next_f32() * std::f32::consts::TAU;
            let v = rng.next_f32() * std::f32::consts::TAU;
            let r = big + small * v.cos();
            Vec3::new(r * u.cos(), small * v.sin(), r * u.sin())
        })
        .collect()
}

fn ellipsoid_points(axes: Vec3, n: usize, seed: u64) -> Vec<Vec3> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| loop {
            let p = Vec3::new(rng.symmetric(1.0), rng.symmetric(1.0), rng.symmetric(1.0));
            if p.length() > 0.1 && p.length() <= 1.0 {
                break p.normalize() * axes;
            }
        })
        .collect()
}

fn scaled(mut mesh: Mesh, s: f32) -> Mesh {
    mesh.positions.iter_mut().for_each(|p| *p *= s);
    mesh
}

/// Largest distance from a mesh vertex to the ellipsoid `axes` (by the radial gap).
fn worst_radial_gap(mesh: &Mesh, axes: Vec3) -> f32 {
    mesh.positions.iter().map(|p| ((*p / axes).length() - 1.0).abs()).fold(0.0, f32::max)
}

#[test]
fn a_sphere_flows_onto_an_ellipsoid_cloud_certified() {
    let axes = Vec3::new(1.0, 0.7, 0.5);
    let points = ellipsoid_points(axes, 8000, 1);
    let template = scaled(icosphere(3).unwrap(), 1.3);
    let refined = refine(template.clone(), &points, &RefineOptions::default(), &Progress::new()).unwrap();
    assert_eq!(refined.mesh.triangles, template.triangles, "the template's faces and vertex order are kept");
    assert!(Certificate::keeping(Topology { genus: 0, shells: 1 }).failures(&refined.check).is_empty());
    let r = &refined.report;
    assert!(r.steps_accepted > 5, "{r:?}");
    assert!(r.energy_end < 0.02 * r.energy_start, "{r:?}");
    let gap = worst_radial_gap(&refined.mesh, axes);
    assert!(gap < 0.08, "worst relative gap to the ellipsoid {gap}");
}

#[test]
fn a_torus_template_keeps_genus_one_and_fits_a_thinner_torus() {
    let template = torus(1.0, 0.45, 48, 16);
    let points = torus_points(1.1, 0.3, 8000, 2);
    let refined = refine(template, &points, &RefineOptions::default(), &Progress::new()).unwrap();
    assert_eq!(refined.check.genus, Some(1));
    assert_eq!(refined.check.shells, 1);
    assert_eq!(refined.check.self_intersecting_faces, 0);
    let r = &refined.report;
    assert!(r.energy_end < 0.1 * r.energy_start, "{r:?}");
    // Every vertex ends near the thinner tube.
    let worst = refined
        .mesh
        .positions
        .iter()
        .map(|p| {
            let ring = (Vec3::new(p.x, 0.0, p.z).length() - 1.1).hypot(p.y);
            (ring - 0.3).abs()
        })
        .fold(0.0f32, f32::max);
    assert!(worst < 0.06, "worst distance to the tube {worst}");
}

#[test]
fn a_folding_step_is_rejected_and_the_certified_iterate_kept() {
    let mut flow = CertifiedFlow::new(icosphere(2).unwrap(), &Progress::new()).unwrap();
    let before = flow.mesh().positions.clone();
    // Push one vertex through the sphere to the far side: its fan pierces the surface.
    let mut d = vec![Vec3::ZERO; before.len()];
    d[0] = -2.5 * before[0];
    match flow.try_step(&d, 1.0, &Progress::new()).unwrap() {
        StepOutcome::Rejected { reasons, faces } => {
            assert!(reasons.iter().any(|w| w.contains("self-intersecting")), "{reasons:?}");
            let m = flow.mesh();
            assert!(faces.iter().any(|&f| m.triangles[f as usize].contains(&0)), "vertex 0's fan is blamed: {faces:?}");
        }
        StepOutcome::Accepted => panic!("a folding step was accepted"),
    }
    assert_eq!(flow.mesh().positions, before);
    // A mild step is accepted.
    d[0] = 0.1 * before[0];
    assert_eq!(flow.try_step(&d, 1.0, &Progress::new()).unwrap(), StepOutcome::Accepted);
    assert!((flow.mesh().positions[0] - before[0] * 1.1).length() < 1e-6);
    // Wrong length and non-finite steps are errors, not panics.
    assert!(flow.try_step(&d[1..], 1.0, &Progress::new()).is_err());
    d[3] = Vec3::splat(f32::NAN);
    assert!(flow.try_step(&d, 1.0, &Progress::new()).is_err());
}

#[test]
fn an_uncertified_template_is_refused_with_reasons() {
    let mut open = icosphere(1).unwrap();
    open.triangles.pop();
    let err = CertifiedFlow::new(open, &Progress::new()).unwrap_err().to_string();
    assert!(err.contains("boundary edges"), "{err}");
    let inward = Mesh::new(icosphere(1).unwrap().positions, icosphere(1).unwrap().triangles.iter().map(|t| [t[0], t[2], t[1]]).collect());
    let err = CertifiedFlow::new(inward, &Progress::new()).unwrap_err().to_string();
    assert!(err.contains("inward"), "{err}");
}

#[test]
fn cancel_stops_the_refinement() {
    let points = ellipsoid_points(Vec3::ONE, 1000, 3);
    let progress = Progress::new();
    progress.cancel();
    let err = refine(icosphere(2).unwrap(), &points, &RefineOptions::default(), &progress).unwrap_err();
    assert!(matches!(err, MeshError::Cancelled), "{err}");
    assert!(refine(icosphere(2).unwrap(), &[], &RefineOptions::default(), &Progress::new()).is_err());
}
