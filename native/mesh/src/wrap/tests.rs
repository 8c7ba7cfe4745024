//! Templates of sampled shapes with known topology, and every kind of bad input.
use super::grid::Grid;
use super::*;
use crate::rng::SplitMix64;
use crate::sample::sample_surface;

/// `n` points sampled uniformly by area from the zero set of `sdf` (negative inside)
/// within `[-extent, extent]³`, meshed on a fine grid by this module's own marching
/// tetrahedra.
fn implicit_cloud(sdf: impl Fn(Vec3) -> f32, extent: f32, n: usize, seed: u64) -> Vec<Vec3> {
    let h = extent / 60.0;
    let dims = [121usize; 3];
    let grid = Grid { origin: Vec3::splat(-extent), h, dims };
    let values: Vec<f32> = (0..grid.len())
        .map(|i| {
            let [a, b, c] = grid.coords(i);
            -sdf(grid.position(a, b, c))
        })
        .collect();
    let mesh = tetra::extract(&grid, &values);
    sample_surface(&mesh, n, seed).positions
}

fn sphere_sdf(centre: Vec3, radius: f32) -> impl Fn(Vec3) -> f32 {
    move |p| (p - centre).length() - radius
}

fn torus_sdf(major: f32, minor: f32) -> impl Fn(Vec3) -> f32 {
    move |p| {
        let q = (p.x * p.x + p.z * p.z).sqrt() - major;
        (q * q + p.y * p.y).sqrt() - minor
    }
}

/// A 3 x 1.2 x 0.4 plate with three round holes through it: genus 3.
fn plate_sdf(p: Vec3) -> f32 {
    let d = p.abs() - Vec3::new(1.5, 0.6, 0.2);
    let outside = d.max(Vec3::ZERO).length();
    let inside = d.x.max(d.y).max(d.z).min(0.0);
    let mut sdf = outside + inside;
    for x in [-1.0f32, 0.0, 1.0] {
        let hole = 0.3 - ((p.x - x).powi(2) + p.y * p.y).sqrt();
        sdf = sdf.max(hole);
    }
    sdf
}

fn build(points: &[Vec3]) -> CloudTemplate {
    build_with(points, &TemplateOptions::default())
}

fn build_with(points: &[Vec3], options: &TemplateOptions) -> CloudTemplate {
    let t = cloud_template(points, options, &Progress::new()).unwrap_or_else(|e| panic!("{e}"));
    if let Err(failure) = Certificate::TEMPLATE.judge(&t.mesh, &Progress::new()).unwrap() {
        panic!("returned an uncertified template: {}", failure.reasons.join(", "));
    }
    assert_eq!(t.report.faces, t.mesh.triangles.len());
    t
}

fn scaled(points: &[Vec3], scale: f32, shift: Vec3) -> Vec<Vec3> {
    points.iter().map(|&p| p * scale + shift).collect()
}

fn bounds(points: &[Vec3]) -> (Vec3, Vec3) {
    points.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &p| (lo.min(p), hi.max(p)))
}

/// The template's bounds match the cloud's to within `tolerance` of the cloud's size.
fn assert_hugs(t: &CloudTemplate, points: &[Vec3], tolerance: f32) {
    let (a, b) = (bounds(&t.mesh.positions), bounds(points));
    let size = (b.1 - b.0).max_element();
    let worst = (a.0 - b.0).abs().max((a.1 - b.1).abs()).max_element();
    assert!(worst <= tolerance * size, "template bounds {a:?} vs cloud {b:?}: off by {worst} of {size}");
}

#[test]
fn spheres_of_any_scale_give_one_genus_0_shell() {
    let unit = implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 10_000, 1);
    for (scale, shift) in [(1.0f32, Vec3::ZERO), (0.01, Vec3::new(3.0, -2.0, 1.0)), (250.0, Vec3::splat(1000.0))] {
        let points = scaled(&unit, scale, shift);
        let t = build(&points);
        assert_eq!((t.report.shells, t.report.genus), (1, 0), "scale {scale}: {:?}", t.report);
        assert_eq!(t.report.outliers_dropped, 0, "scale {scale}");
        assert_hugs(&t, &points, 0.05);
        // Remeshed to the budget, with even triangles.
        assert!(t.report.stage.starts_with("remeshed"), "{}", t.report.stage);
        let faces = t.report.faces as f64 / TARGET_FACES as f64;
        assert!((0.7..1.3).contains(&faces), "{} faces for {TARGET_FACES}", t.report.faces);
        assert!(t.report.quality.share_under_10deg < 0.01, "{:?}", t.report.quality);
        assert!(t.report.quality.min_angle_deg > 15.0, "{:?}", t.report.quality);
    }
}

#[test]
fn tori_keep_their_hole() {
    for (major, minor, n) in [(1.0f32, 0.35f32, 10_000usize), (1.0, 0.2, 10_000), (1.0, 0.5, 2_500)] {
        let points = implicit_cloud(torus_sdf(major, minor), 1.6, n, 2);
        for scale in [1.0f32, 40.0] {
            let points = scaled(&points, scale, Vec3::ZERO);
            let t = build(&points);
            assert_eq!((t.report.shells, t.report.genus), (1, 1), "torus {major}/{minor} x{scale}: {:?}", t.report);
            assert_hugs(&t, &points, 0.05);
        }
    }
}

#[test]
fn a_plate_with_three_holes_has_genus_3() {
    let points = implicit_cloud(plate_sdf, 1.7, 10_000, 3);
    let t = build(&points);
    assert_eq!((t.report.shells, t.report.genus), (1, 3), "{:?}", t.report);
    assert_hugs(&t, &points, 0.05);
}

#[test]
fn separate_spheres_give_separate_shells_and_close_ones_join() {
    let one = implicit_cloud(sphere_sdf(Vec3::ZERO, 0.5), 0.7, 5_000, 4);
    let mut apart = one.clone();
    apart.extend(scaled(&one, 1.0, Vec3::new(1.5, 0.0, 0.0)));
    let t = build(&apart);
    assert_eq!((t.report.shells, t.report.genus), (2, 0), "{:?}", t.report);

    // Closer than the closing diameter: the closing bridges the gap (documented).
    let r = t.report.closing_radius;
    let mut close = one.clone();
    close.extend(scaled(&one, 1.0, Vec3::new(1.0 + r, 0.0, 0.0)));
    let t = build(&close);
    assert_eq!((t.report.shells, t.report.genus), (1, 0), "{:?}", t.report);
}

#[test]
fn noisy_samples_keep_topology() {
    let mut rng = SplitMix64::new(5);
    for (sdf_points, genus) in [
        (implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 2_500, 6), 0i64),
        (implicit_cloud(torus_sdf(1.0, 0.4), 1.6, 2_500, 7), 1),
    ] {
        // Noise of 0.5% of the size along every axis.
        let noisy: Vec<Vec3> = sdf_points
            .iter()
            .map(|&p| p + Vec3::new(rng.symmetric(0.02), rng.symmetric(0.02), rng.symmetric(0.02)))
            .collect();
        let t = build(&noisy);
        assert_eq!((t.report.shells, t.report.genus), (1, genus), "{:?}", t.report);
        assert!(t.report.noise > 0.0);
    }
}

#[test]
fn a_far_outlier_does_not_change_the_result() {
    let mut points = implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 5_000, 8);
    let clean = build(&points);
    points.push(Vec3::new(40.0, 0.0, 0.0));
    points.push(Vec3::new(0.0, -15.0, 3.0));
    let t = build(&points);
    assert_eq!(t.report.outliers_dropped, 2);
    assert_eq!(t.report.shells, 1);
    assert_eq!(bounds(&t.mesh.positions), bounds(&clean.mesh.positions));
}

#[test]
fn bad_input_gets_a_clear_error_and_no_mesh() {
    let no_surface = |points: &[Vec3], words: &str| {
        match cloud_template(points, &TemplateOptions::default(), &Progress::new()) {
            Err(MeshError::NoClosedSurface(why)) => assert!(why.contains(words), "{why}"),
            other => panic!("expected NoClosedSurface ({words}), got {:?}", other.map(|t| t.report)),
        }
    };
    no_surface(&[], "0 distinct points");
    no_surface(&vec![Vec3::new(1.0, 2.0, 3.0); 500], "same point");
    no_surface(&[Vec3::ZERO, Vec3::X], "2 distinct points");
    let line: Vec<Vec3> = (0..1000).map(|i| Vec3::new(1.0, 2.0, 3.0) * (i as f32 * 0.01)).collect();
    no_surface(&line, "line");
    let mut rng = SplitMix64::new(9);
    let plane: Vec<Vec3> = (0..20_000).map(|_| Vec3::new(rng.symmetric(1.0), 0.5, rng.symmetric(1.0))).collect();
    no_surface(&plane, "plane");
    // A flat patch with a little thickness (noise): not exactly planar, still no inside.
    let slab: Vec<Vec3> =
        (0..20_000).map(|_| Vec3::new(rng.symmetric(1.0), rng.symmetric(0.002), rng.symmetric(1.0))).collect();
    no_surface(&slab, "no volume");
    // An open hemisphere: a surface with a hole wider than any default closing.
    let hemisphere: Vec<Vec3> = implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 10_000, 10)
        .into_iter()
        .filter(|p| p.y > 0.0)
        .collect();
    no_surface(&hemisphere, "no volume");
    // Too few points for any surface: a tetrahedron's corners, a dozen points of a sphere.
    let tetrahedron = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
    no_surface(&tetrahedron, "too sparse");
    no_surface(&implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 12, 17), "too sparse");

    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut points = implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 100, 11);
        points[17].y = bad;
        match cloud_template(&points, &TemplateOptions::default(), &Progress::new()) {
            Err(MeshError::Invalid(why)) => assert!(why.contains("point 17"), "{why}"),
            other => panic!("expected Invalid for {bad}, got {:?}", other.map(|t| t.report)),
        }
    }
    let sphere = implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 1000, 12);
    for gap in [0.0f32, -1.0, f32::NAN] {
        let options = TemplateOptions { close_gaps: Some(gap), ..Default::default() };
        assert!(matches!(cloud_template(&sphere, &options, &Progress::new()), Err(MeshError::Invalid(_))));
    }
}

#[test]
fn close_gaps_decides_whether_a_hole_stays() {
    // The torus's hole is 1.3 wide in its plane, but a ball dips into it from above and
    // below: a ball of radius r stays out of the hole's centre only for r > 1.25
    // (sqrt(1 + r²) − 0.35 < r), so gaps up to 2.5 must be closed to fill it.
    let points = implicit_cloud(torus_sdf(1.0, 0.35), 1.6, 10_000, 13);
    let t = build_with(&points, &TemplateOptions { close_gaps: Some(3.0), ..Default::default() });
    assert_eq!((t.report.shells, t.report.genus), (1, 0), "{:?}", t.report);
    let t = build_with(&points, &TemplateOptions { close_gaps: Some(0.5), ..Default::default() });
    assert_eq!((t.report.shells, t.report.genus), (1, 1), "{:?}", t.report);
}

#[test]
fn a_huge_cloud_extent_is_capped_and_reported() {
    let unit = implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 4_000, 14);
    let options = TemplateOptions { max_grid_nodes: 20_000, ..Default::default() };
    let t = build_with(&unit, &options);
    assert!(t.report.grid.iter().product::<usize>() <= 20_000);
    assert!(t.report.notes.iter().any(|n| n.contains("widened")), "{:?}", t.report.notes);
    assert_eq!((t.report.shells, t.report.genus), (1, 0));
}

#[test]
fn cancel_stops_the_job() {
    let points = implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 1000, 15);
    let progress = Progress::new();
    progress.cancel();
    assert!(matches!(cloud_template(&points, &TemplateOptions::default(), &progress), Err(MeshError::Cancelled)));
}

#[test]
fn a_thin_sheet_attached_to_a_body_is_kept() {
    // A ball with a sheet 0.01 thick through its equator (a wing, a laptop's lid):
    // far thinner than a voxel, still part of the template.
    let ball_and_sheet = |p: Vec3| {
        let d = p.abs() - Vec3::new(1.2, 0.005, 1.2);
        let sheet = d.max(Vec3::ZERO).length() + d.x.max(d.y).max(d.z).min(0.0);
        sphere_sdf(Vec3::ZERO, 0.5)(p).min(sheet)
    };
    let points = implicit_cloud(ball_and_sheet, 1.4, 10_000, 16);
    let t = build(&points);
    assert_eq!((t.report.shells, t.report.genus), (1, 0), "{:?}", t.report);
    assert_hugs(&t, &points, 0.05);
}

#[test]
fn the_grid_genus_count_matches_the_extracted_surface() {
    // euler::topology must give the components and summed genus of the surface that
    // marching tetrahedra extracts from the same field, without extracting it.
    for (points, expect) in [
        (implicit_cloud(sphere_sdf(Vec3::ZERO, 1.0), 1.3, 4_000, 21), (1usize, 0i64)),
        (implicit_cloud(torus_sdf(1.0, 0.35), 1.6, 6_000, 22), (1, 1)),
        (implicit_cloud(plate_sdf, 1.7, 10_000, 23), (1, 3)),
    ] {
        let stats = cloud::analyse(&points, &Progress::new()).unwrap();
        for spacings in [3.0f32, 4.0, 6.0, 12.0] {
            let radius = spacings * stats.spacing;
            let (grid, radius) = Grid::fit(stats.bounds, radius, MAX_GRID_NODES).unwrap();
            let distance = distance::band_distance(&grid, &stats.points, radius);
            let field = closing::close(&grid, &distance, radius);
            let thick = thicken::thicken(&grid, &field.values, grid.h);
            let counted = euler::topology(&grid, &thick.values);
            let (_, shells) = shells::measure(&tetra::extract(&grid, &thick.values));
            let extracted = (shells.len(), shells.iter().map(|s| s.genus).sum::<i64>());
            assert_eq!((counted.components, counted.genus), extracted, "radius {spacings} d");
            if spacings == 4.0 {
                assert_eq!(extracted, expect);
            }
        }
    }
}

/// A thin blade sampled on both faces: a piece of a cylinder of radius 1 (half a turn,
/// 0.6 high), `thickness` thick, `n` points uniform on its two faces, with noise uniform
/// in ±`noise`·√3 per axis (standard deviation `noise`).
fn thin_blade(thickness: f32, n: usize, noise: f32, seed: u64) -> Vec<Vec3> {
    let mut rng = SplitMix64::new(seed);
    let spread = noise * 3f32.sqrt();
    (0..n)
        .map(|i| {
            let r = 1.0 + if i % 2 == 0 { thickness / 2.0 } else { -thickness / 2.0 };
            let a = rng.next_f32() * std::f32::consts::PI;
            let p = Vec3::new(r * a.cos(), rng.symmetric(0.3), r * a.sin());
            p + Vec3::new(rng.symmetric(spread), rng.symmetric(spread), rng.symmetric(spread))
        })
        .collect()
}

#[test]
fn a_noisy_thin_solid_gets_a_thin_closed_shell() {
    // Thinner than the noise and than a voxel: no closing encloses a voxel-deep volume.
    let points = thin_blade(0.004, 2_500, 0.005, 21);
    let t = build(&points);
    assert_eq!((t.report.shells, t.report.genus), (1, 0), "{:?}", t.report);
    assert!(t.report.notes.iter().any(|n| n.contains("thin solid")), "{:?}", t.report.notes);
    assert!(t.report.closing_radius_rule.contains("thin solid"), "{}", t.report.closing_radius_rule);
    // Its points are near the shell: the template sits about a voxel around them.
    let far = points.iter().map(|p| t.mesh.positions.iter().map(|v| (*v - *p).length()).fold(f32::MAX, f32::min));
    assert!(far.fold(0.0, f32::max) < 3.0 * t.report.voxel, "{:?}", t.report.voxel);
}

#[test]
fn a_noisy_flat_patch_keeps_its_error() {
    // The same noise on a flat square: within its noise of one plane, so no thin solid.
    let mut rng = SplitMix64::new(22);
    let spread = 0.007 * 3f32.sqrt();
    let square: Vec<Vec3> = (0..2_500)
        .map(|_| Vec3::new(rng.symmetric(1.0), rng.symmetric(spread), rng.symmetric(1.0)))
        .collect();
    match cloud_template(&square, &TemplateOptions::default(), &Progress::new()) {
        Err(MeshError::NoClosedSurface(why)) => assert!(why.contains("no volume") && why.contains("flat patch"), "{why}"),
        other => panic!("expected NoClosedSurface, got {:?}", other.map(|t| t.report)),
    }
}
