//! Planted-defect meshes, each defect counted exactly, and the BVH-versus-brute-force
//! property test.
use glam::Vec3;
use proptest::prelude::*;

use super::*;
use crate::icosphere::icosphere;

fn run(mesh: &Mesh) -> Report {
    check(mesh, &CheckOptions::default()).expect("valid mesh")
}

fn v(x: f32, y: f32, z: f32) -> Vec3 {
    Vec3::new(x, y, z)
}

/// Everything that should be zero on a clean closed surface, as (name, count).
fn defect_counts(r: &Report) -> Vec<(&'static str, usize)> {
    vec![
        ("boundary", r.boundary_edges),
        ("nm_edges", r.non_manifold_edges),
        ("nm_edges_open3d", r.non_manifold_edges_open3d),
        ("nm_vertices", r.non_manifold_vertices),
        ("inconsistent", r.inconsistent_edges),
        ("nm_faces", r.nm_faces),
        ("self_faces", r.self_intersecting_faces),
        ("self_pairs", r.self_intersecting_pairs),
        ("duplicates", r.duplicate_faces),
        ("degenerate", r.degenerate_faces),
        ("unwelded", r.unwelded_vertices),
    ]
}

fn assert_only(r: &Report, expected: &[(&str, usize)]) {
    for (name, count) in defect_counts(r) {
        let want = expected.iter().find(|(n, _)| *n == name).map_or(0, |e| e.1);
        assert_eq!(count, want, "{name}: got {count}, expected {want}\n{}", r.summary());
    }
}

/// Regular tetrahedron-like closed shell wound outward, offset by `at`.
fn tetrahedron(at: Vec3, scale: f32) -> Mesh {
    let p = [v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(0.0, 1.0, 0.0), v(0.0, 0.0, 1.0)];
    Mesh::new(p.iter().map(|&q| at + q * scale).collect(), vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
}

fn append(a: &mut Mesh, b: &Mesh) {
    let base = a.positions.len() as u32;
    a.positions.extend_from_slice(&b.positions);
    a.triangles.extend(b.triangles.iter().map(|t| t.map(|i| i + base)));
}

/// Torus as a wrapped n × m grid.
/// An icosphere of `level` and a second one of `other_level`, scaled by `scale` and
/// centred at `centre`, in one mesh: two shells that pierce each other.
fn pierced_sphere(level: u32, other_level: u32, scale: f32, centre: Vec3) -> Mesh {
    let mut mesh = icosphere(level).unwrap();
    let mut other = icosphere(other_level).unwrap();
    other.positions.iter_mut().for_each(|p| *p = *p * scale + centre);
    append(&mut mesh, &other);
    mesh
}

fn torus(n: usize, m: usize) -> Mesh {
    let mut positions = Vec::new();
    for i in 0..n {
        for j in 0..m {
            let (a, b) = (i as f32 / n as f32 * std::f32::consts::TAU, j as f32 / m as f32 * std::f32::consts::TAU);
            let r = 1.0 + 0.3 * b.cos();
            positions.push(v(r * a.cos(), r * a.sin(), 0.3 * b.sin()));
        }
    }
    let id = |i: usize, j: usize| ((i % n) * m + (j % m)) as u32;
    let mut triangles = Vec::new();
    for i in 0..n {
        for j in 0..m {
            triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    Mesh::new(positions, triangles)
}

#[test]
fn clean_icosphere_is_ready() {
    for level in [0, 2, 4] {
        let mesh = icosphere(level).unwrap();
        let r = run(&mesh);
        assert_only(&r, &[]);
        assert!(r.soft_body_ready, "{}", r.summary());
        assert!(r.reasons.is_empty());
        assert_eq!(r.shells, 1);
        assert_eq!(r.euler_characteristic, 2);
        assert_eq!(r.genus, Some(0));
        assert!(r.watertight);
        assert_eq!(r.edges, r.faces * 3 / 2);
        assert!(r.volume > 0.0 && r.volume < 4.0 / 3.0 * std::f64::consts::PI);
        assert!(r.area > 0.0 && r.area < 4.0 * std::f64::consts::PI);
        assert!(r.edge_length.min > 0.0 && r.edge_length.min <= r.edge_length.mean && r.edge_length.mean <= r.edge_length.max);
        assert!((r.simulation_ms_per_frame - 0.18 * r.vertices as f64).abs() < 1e-9);
        for key in ["incidence", "edge_table", "boundary_edges", "non_manifold_vertices", "self_intersection", "unwelded_vertices"] {
            assert!(r.timings_ms.contains_key(key), "{key}");
        }
    }
}

#[test]
fn torus_has_genus_one() {
    let r = run(&torus(12, 8));
    assert_only(&r, &[]);
    assert_eq!(r.euler_characteristic, 0);
    assert_eq!(r.genus, Some(1));
    assert!(r.soft_body_ready, "{}", r.summary());
}

#[test]
fn hole_gives_three_boundary_edges() {
    let mut mesh = icosphere(2).unwrap();
    let removed = mesh.triangles.remove(17);
    let r = run(&mesh);
    assert_only(&r, &[("boundary", 3), ("nm_edges_open3d", 3)]);
    let mut expected: Vec<[u32; 2]> = (0..3).map(|k| {
        let (a, b) = (removed[k], removed[(k + 1) % 3]);
        [a.min(b), a.max(b)]
    }).collect();
    expected.sort();
    assert_eq!(r.defects.boundary_edges, expected);
    assert_eq!(r.euler_characteristic, 1);
    assert_eq!(r.genus, None);
    assert!(!r.watertight && !r.soft_body_ready);
    assert!(r.reasons.iter().any(|s| s.contains("3 boundary edges")), "{:?}", r.reasons);
}

#[test]
fn fin_makes_one_non_manifold_edge() {
    let mut mesh = icosphere(2).unwrap();
    let [a, b, _] = mesh.triangles[0];
    let tip = (mesh.positions[a as usize] + mesh.positions[b as usize]) * 0.75;
    mesh.positions.push(tip);
    let p = mesh.positions.len() as u32 - 1;
    mesh.triangles.push([a, b, p]);
    let r = run(&mesh);
    assert_only(&r, &[("nm_edges", 1), ("boundary", 2), ("nm_edges_open3d", 3)]);
    assert_eq!(r.defects.non_manifold_edges, vec![[a.min(b), a.max(b)]]);
    assert!(r.reasons.iter().any(|s| s.contains("1 non-manifold edges")));
}

#[test]
fn bowtie_vertex_between_two_tetrahedra() {
    let mut mesh = tetrahedron(Vec3::ZERO, 1.0);
    // Second tetrahedron touching the first only at its corner 0, mirrored through it.
    let mut other = tetrahedron(Vec3::ZERO, -1.0);
    other.triangles.iter_mut().for_each(|t| t.swap(1, 2));
    append(&mut mesh, &other);
    // Weld the shared corner: vertex 4 (the mirrored origin) becomes vertex 0.
    mesh.triangles.iter_mut().flatten().for_each(|i| if *i == 4 { *i = 0 });
    mesh.positions[4] = v(-5.0, -5.0, -5.0); // now unreferenced, keep it out of the way
    let r = run(&mesh);
    // Each right-corner tetrahedron has three edges sharper than 90° (NM-Faces pairs).
    assert_only(&r, &[("nm_vertices", 1), ("nm_faces", 6)]);
    assert_eq!(r.defects.non_manifold_vertices, vec![0]);
    assert_eq!(r.shells, 2);
    assert_eq!(r.euler_characteristic, 7 - 12 + 8);
    assert_eq!(r.genus, None);
    assert!(r.volume > 0.0);
}

#[test]
fn flipped_patch_gives_inconsistent_edges_and_nm_faces() {
    let mut mesh = icosphere(2).unwrap();
    // Flip the fan around vertex 0 (valence 5).
    let mut flipped = 0;
    for t in mesh.triangles.iter_mut() {
        if t.contains(&0) {
            t.swap(1, 2);
            flipped += 1;
        }
    }
    assert_eq!(flipped, 5);
    let r = run(&mesh);
    assert_only(&r, &[("inconsistent", 5), ("nm_faces", 5)]);
    assert_eq!(r.defects.nm_faces.len(), 10);
    // Still an orientable sphere.
    assert_eq!(r.genus, Some(0));
    assert!((r.paper.nm_faces_percent - 5.0 / (3.0 * 320.0) * 100.0).abs() < 1e-12);
    assert!(r.reasons.iter().any(|s| s.contains("5 inconsistently oriented")));
}

#[test]
fn inside_out_mesh_has_negative_volume() {
    let mut mesh = icosphere(1).unwrap();
    mesh.triangles.iter_mut().for_each(|t| t.swap(1, 2));
    let r = run(&mesh);
    assert_only(&r, &[]);
    assert!(r.volume < 0.0);
    assert!(!r.soft_body_ready);
    assert_eq!(r.reasons.len(), 1);
    assert!(r.reasons[0].contains("inside out"));
}

#[test]
fn piercing_tetrahedra_pairs_are_exact() {
    // A's top face lies in z = 0; B's apex pokes down through it.
    let a = Mesh::new(
        vec![v(0.0, 0.0, 0.0), v(4.0, 0.0, 0.0), v(0.0, 4.0, 0.0), v(0.0, 0.0, -4.0)],
        vec![[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]],
    );
    let b = Mesh::new(
        vec![v(1.0, 1.0, -1.0), v(0.5, 0.5, 1.0), v(2.0, 0.5, 1.0), v(0.5, 2.0, 1.0)],
        vec![[0, 2, 1], [0, 3, 2], [0, 1, 3], [1, 2, 3]],
    );
    let mut mesh = a.clone();
    append(&mut mesh, &b);
    let r = run(&mesh);
    // NM-Faces: A has 3 edges sharper than 90°, B has 5.
    assert_only(&r, &[("self_faces", 4), ("self_pairs", 3), ("nm_faces", 8)]);
    assert_eq!(r.defects.self_intersecting_pairs, vec![[0, 4], [0, 5], [0, 6]]);
    assert_eq!(r.shells, 2);
    assert!(r.volume > 0.0);
}

#[test]
fn piercing_spheres_match_brute_force() {
    let mesh = pierced_sphere(2, 2, 1.0, v(0.7, 0.2, 0.1));
    let r = run(&mesh);
    let brute = self_intersection::find_brute_force(&mesh);
    assert!(!brute.is_empty());
    assert_eq!(r.defects.self_intersecting_pairs, brute);
    // Every pair has one face of each sphere.
    assert!(brute.iter().all(|&[f, g]| f < 320 && g >= 320));
    assert_eq!(r.self_intersecting_faces, nm_faces::faces_of(&brute).len());
    assert_eq!(r.shells, 2);
    assert_only(&r, &[("self_faces", r.self_intersecting_faces), ("self_pairs", brute.len())]);
}

#[test]
fn coplanar_overlap_without_shared_vertices() {
    let mesh = Mesh::new(
        vec![v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(0.5, 0.5, 0.0), v(3.0, 0.5, 0.0), v(0.5, 3.0, 0.0)],
        vec![[0, 1, 2], [3, 4, 5]],
    );
    let r = run(&mesh);
    assert_eq!(r.self_intersecting_pairs, 1);
    assert_eq!(r.self_intersecting_faces, 2);
}

#[test]
fn fin_folded_back_onto_its_neighbour() {
    // Flat 3 × 3 grid in z = 0; a fin on the bottom boundary edge folded into the plane.
    let mut positions = Vec::new();
    for j in 0..3 {
        for i in 0..3 {
            positions.push(v(i as f32, j as f32, 0.0));
        }
    }
    let id = |i: u32, j: u32| j * 3 + i;
    let mut triangles = Vec::new();
    for j in 0..2 {
        for i in 0..2 {
            triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    let clean = run(&Mesh::new(positions.clone(), triangles.clone()));
    assert_only(&clean, &[("boundary", 8), ("nm_edges_open3d", 8)]);
    positions.push(v(0.5, 0.25, 0.0));
    triangles.push([id(1, 0), id(0, 0), 9]);
    let r = run(&Mesh::new(positions, triangles));
    assert_eq!(r.defects.self_intersecting_pairs, vec![[0, 8]]);
    assert_eq!(r.nm_faces, 1);
    assert_eq!(r.inconsistent_edges, 0);
}

#[test]
fn duplicate_faces_any_winding() {
    let mut mesh = icosphere(2).unwrap();
    let [a, b, c] = mesh.triangles[3];
    mesh.triangles.push([b, c, a]);
    mesh.triangles.push([a, c, b]);
    let r = run(&mesh);
    assert_eq!(r.duplicate_faces, 2);
    assert_eq!(r.defects.duplicate_faces, vec![320, 321]);
    assert_eq!(r.non_manifold_edges, 3);
    // Three copies of one triangle: every two of them overlap completely.
    assert_eq!(r.defects.self_intersecting_pairs, vec![[3, 320], [3, 321], [320, 321]]);
    assert!(r.reasons.iter().any(|s| s.contains("non-manifold edges")));
}

#[test]
fn exactly_collinear_sliver_far_from_origin() {
    let o = v(1.0e4, 1.0e4, 1.0e4);
    let d = v(0.5, 0.25, 0.125);
    let mut off = o + d * 2.0;
    off.z = f32::from_bits(off.z.to_bits() + 1); // one ulp off the line
    let mesh = Mesh::new(
        vec![o, o + d, o + d * 2.0, off, o + v(1.0, 0.0, 0.0), o + v(0.0, 1.0, 0.0)],
        vec![[0, 1, 2], [0, 1, 3], [0, 4, 5]],
    );
    let r = run(&mesh);
    assert_eq!(r.degenerate_faces, 1);
    assert_eq!(r.defects.degenerate_faces, vec![0]);
    // The one-ulp sliver is tiny but not zero: a relative threshold catches it too.
    let options = CheckOptions { degenerate_relative_area: 1e-2, ..CheckOptions::default() };
    let r = check(&mesh, &options).unwrap();
    assert_eq!(r.defects.degenerate_faces, vec![0, 1]);
    // Repeated indices are degenerate as well.
    let r = run(&Mesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2], [0, 0, 1]]));
    assert_eq!(r.defects.degenerate_faces, vec![1]);
}

#[test]
fn triangle_soup_is_reported_as_unwelded() {
    let sphere = icosphere(2).unwrap();
    let mut soup = Mesh::default();
    for t in &sphere.triangles {
        let base = soup.positions.len() as u32;
        soup.positions.extend(t.iter().map(|&i| sphere.positions[i as usize]));
        soup.triangles.push([base, base + 1, base + 2]);
    }
    let r = run(&soup);
    assert_eq!(r.unwelded_vertices, 960);
    assert_eq!(r.unwelded_positions, 162);
    assert_eq!(r.boundary_edges, 960);
    assert_eq!(r.shells, 320);
    // Faces meeting along a seam share corner positions: no false intersections.
    assert_eq!(r.self_intersecting_pairs, 0);
    assert_eq!(r.nm_faces, 0);
    assert!(!r.soft_body_ready);
    assert!(r.reasons[0].contains("960 unwelded vertices"), "{:?}", r.reasons);
    // +0.0 and -0.0 are the same position.
    let r = run(&Mesh::new(vec![v(0.0, 1.0, 2.0), v(-0.0, 1.0, 2.0), Vec3::X], vec![[0, 2, 1]]));
    assert_eq!(r.defects.unwelded_vertices, vec![0, 1]);
}

#[test]
fn json_has_the_documented_keys() {
    let r = run(&icosphere(1).unwrap());
    let json = r.to_json();
    for key in [
        "vertices", "faces", "boundary_edges", "non_manifold_edges", "non_manifold_vertices", "inconsistent_edges", "nm_faces",
        "self_intersecting_faces", "self_intersecting_pairs", "duplicate_faces", "degenerate_faces", "unwelded_vertices", "shells",
        "euler_characteristic", "genus", "watertight", "volume", "soft_body_ready", "reasons", "paper", "timings_ms",
    ] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    for key in ["nm_vertices_1e5", "nm_edges_1e5", "nm_faces_percent", "self_intersection_percent"] {
        assert!(json["paper"].get(key).is_some(), "missing paper.{key}");
    }
    assert!(r.summary().contains("READY"));
}

#[test]
fn invalid_and_empty_meshes() {
    let bad = Mesh::new(vec![Vec3::ZERO], vec![[0, 1, 2]]);
    assert!(check(&bad, &CheckOptions::default()).unwrap_err().to_string().contains("face 0"));
    let r = run(&Mesh::default());
    assert!(!r.soft_body_ready);
    assert_eq!(r.reasons, vec!["the mesh has no faces".to_string()]);
    let skipped = check(&icosphere(1).unwrap(), &CheckOptions { self_intersections: false, ..CheckOptions::default() }).unwrap();
    assert!(!skipped.soft_body_ready);
    assert!(skipped.reasons[0].contains("not checked"));
}

/// Random small meshes on a coarse integer grid: many shared vertices, coincident
/// positions, coplanar and collinear configurations.
fn small_mesh() -> impl Strategy<Value = Mesh> {
    (3usize..12).prop_flat_map(|n| {
        (
            proptest::collection::vec((0i32..4, 0i32..4, 0i32..3), n),
            proptest::collection::vec((0..n as u32, 0..n as u32, 0..n as u32), 1..24),
        )
            .prop_map(|(points, faces)| {
                Mesh::new(
                    points.into_iter().map(|(x, y, z)| v(x as f32, y as f32, z as f32 * 0.5)).collect(),
                    faces.into_iter().map(|(a, b, c)| [a, b, c]).collect(),
                )
            })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn bvh_self_intersections_equal_brute_force(mesh in small_mesh()) {
        prop_assert_eq!(self_intersection::find(&mesh), self_intersection::find_brute_force(&mesh));
    }

    #[test]
    fn intersection_is_symmetric(mesh in small_mesh()) {
        use crate::triangle_intersection::triangles_intersect;
        for f in 0..mesh.triangles.len() {
            for g in 0..mesh.triangles.len() {
                prop_assert_eq!(triangles_intersect(mesh.corners(f), mesh.corners(g)), triangles_intersect(mesh.corners(g), mesh.corners(f)));
            }
        }
    }
}

/// Each face with its own three vertices: the same surface, unwelded everywhere.
fn soup_of(mesh: &Mesh) -> Mesh {
    let mut soup = Mesh::default();
    for f in 0..mesh.triangles.len() {
        let base = soup.positions.len() as u32;
        soup.positions.extend(mesh.corners(f));
        soup.triangles.push([base, base + 1, base + 2]);
    }
    soup
}

/// The neighbour fast paths of the narrow phase (shared corners matched by
/// canonical vertex id, one or two plane-side tests) against the brute-force search,
/// which matches corners by position, welded and as a soup, on the configurations
/// where a shortcut could go wrong.
#[test]
fn neighbour_fast_paths_equal_brute_force() {
    let o = v(1.0e4, 2.0e4, 3.0e4);
    let mut nearly = o + v(0.5, 0.5, 0.0);
    nearly.z = f32::from_bits(nearly.z.to_bits() + 1); // one ulp above the plane z = o.z
    let cases: Vec<(&str, Mesh, Vec<[u32; 2]>)> = vec![
        // Edge-adjacent, the second folded over onto the first (coplanar overlap).
        ("folded over", Mesh::new(vec![v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(1.0, 0.5, 0.0)], vec![[0, 1, 2], [1, 0, 3]]), vec![[0, 1]]),
        // Edge-adjacent, coplanar, on opposite sides of the edge.
        ("flat pair", Mesh::new(vec![v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(1.0, -1.0, 0.0)], vec![[0, 1, 2], [1, 0, 3]]), vec![]),
        // Edge-adjacent, bent: meet only on the edge.
        ("bent pair", Mesh::new(vec![v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(1.0, 0.5, 1.0)], vec![[0, 1, 2], [1, 0, 3]]), vec![]),
        // Sharing one vertex, the second piercing the first's interior.
        ("vertex piercing", Mesh::new(vec![v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(0.5, 0.5, 1.0), v(0.5, 0.5, -1.0)], vec![[0, 1, 2], [0, 3, 4]]), vec![[0, 1]]),
        // Sharing one vertex, both far corners on one side: only the vertex.
        ("vertex fan", Mesh::new(vec![v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(-1.0, -0.5, 1.0), v(-0.5, -1.0, 0.5)], vec![[0, 1, 2], [0, 3, 4]]), vec![]),
        // Sharing one vertex, far corners straddling the plane but passing beside the face.
        ("vertex straddle", Mesh::new(vec![v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(-1.0, -0.5, 1.0), v(-0.5, -1.0, -1.0)], vec![[0, 1, 2], [0, 3, 4]]), vec![]),
        // Sharing one vertex, coplanar wedge overlapping from the shared corner.
        ("vertex coplanar wedge", Mesh::new(vec![v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0), v(1.0, 1.0, 0.0), v(2.0, 1.0, 0.0)], vec![[0, 1, 2], [0, 3, 4]]), vec![[0, 1]]),
        // Far from the origin: an edge neighbour one ulp out of the plane does not
        // overlap; the same neighbour exactly in the plane, folded over, does.
        ("far, one ulp off", Mesh::new(vec![o, o + v(1.0, 0.0, 0.0), o + v(0.0, 1.0, 0.0), nearly], vec![[0, 1, 2], [1, 0, 3]]), vec![]),
        ("far, folded exactly", Mesh::new(vec![o, o + v(1.0, 0.0, 0.0), o + v(0.0, 1.0, 0.0), o + v(0.5, 0.25, 0.0)], vec![[0, 1, 2], [1, 0, 3]]), vec![[0, 1]]),
        // The same triangle twice (all three corners shared).
        ("duplicate", Mesh::new(vec![v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), v(0.0, 2.0, 0.0)], vec![[0, 1, 2], [2, 1, 0]]), vec![[0, 1]]),
    ];
    for (name, mesh, expected) in cases {
        for (variant, m) in [("welded", mesh.clone()), ("soup", soup_of(&mesh))] {
            let found = self_intersection::find(&m);
            assert_eq!(found, self_intersection::find_brute_force(&m), "{name} ({variant}): BVH path differs from brute force");
            assert_eq!(found, expected, "{name} ({variant})");
        }
    }
}

#[test]
fn unwelded_icosphere_matches_the_welded_one() {
    // Every corner unwelded: all neighbour pairs go through the canonical ids.
    let sphere = pierced_sphere(3, 3, 0.5, v(0.9, 0.0, 0.0));
    let welded = run(&sphere);
    let soup = run(&soup_of(&sphere));
    assert!(welded.self_intersecting_pairs > 0);
    assert_eq!(soup.defects.self_intersecting_pairs, welded.defects.self_intersecting_pairs);
}

#[test]
fn self_intersections_do_not_depend_on_vertex_or_face_order() {
    // The check works on a copy renumbered for locality; any input order must give
    // the same pairs (mapped through the permutation).
    let mesh = pierced_sphere(3, 2, 0.4, v(0.8, 0.1, 0.0));
    let expected = self_intersection::find(&mesh);
    assert!(!expected.is_empty());
    let (nv, nf) = (mesh.positions.len(), mesh.triangles.len());
    // Deterministic scrambles: i -> (i * step + 7) mod n, a bijection for a prime step
    // larger than n.
    let permutation = |n: usize, step: usize| -> Vec<u32> { (0..n).map(|i| ((i * step + 7) % n) as u32).collect() };
    let (vertex_perm, face_perm) = (permutation(nv, 7919), permutation(nf, 104_729));
    for perm in [&vertex_perm, &face_perm] {
        let mut sorted = perm.clone();
        sorted.sort_unstable();
        assert!(sorted.iter().enumerate().all(|(i, &p)| p as usize == i));
    }
    let mut positions = vec![Vec3::ZERO; nv];
    for (old, &new) in vertex_perm.iter().enumerate() {
        positions[new as usize] = mesh.positions[old];
    }
    let mut triangles = vec![[0u32; 3]; nf];
    for (old, &new) in face_perm.iter().enumerate() {
        triangles[new as usize] = mesh.triangles[old].map(|v| vertex_perm[v as usize]);
    }
    let shuffled = Mesh::new(positions, triangles);
    let mut mapped: Vec<[u32; 2]> = expected
        .iter()
        .map(|&[f, g]| {
            let (a, b) = (face_perm[f as usize], face_perm[g as usize]);
            [a.min(b), a.max(b)]
        })
        .collect();
    mapped.sort_unstable();
    assert_eq!(self_intersection::find(&shuffled), mapped);
}
