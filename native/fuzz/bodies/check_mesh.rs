//! The body of the `check_mesh` fuzz target, shared with the replay test that runs it in
//! `cargo test` (native/mesh/tests/fuzz_replay.rs): any mesh must check without a panic, with
//! the self-intersection count equal to the all-pairs reference, the pair list capped, and a
//! cancelled check returning `Cancelled`.
use meshflow_mesh::check::{check_with, self_intersection, CheckOptions};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::{Mesh, MeshError, Vec3};

/// The cap the body lists pairs up to, small so that the fuzzer reaches it.
const LISTED: usize = 8;

/// Bytes to a small mesh: byte 0 picks the vertex count (1 to 64), then 3 bytes per vertex
/// (each the coordinate `byte as i8 >> 4`, on a coarse grid so that duplicate, coplanar,
/// collinear and touching faces are common), then 3 bytes per face (indices modulo the
/// vertex count), at most 128 faces. None when there are no faces.
pub fn mesh_of(data: &[u8]) -> Option<Mesh> {
    let (&count, rest) = data.split_first()?;
    let vertices = usize::from(count % 64) + 1;
    if rest.len() < 3 * vertices {
        return None;
    }
    let (coordinates, faces) = rest.split_at(3 * vertices);
    let grid = |b: u8| f32::from((b as i8) >> 4);
    let positions = coordinates.chunks_exact(3).map(|c| Vec3::new(grid(c[0]), grid(c[1]), grid(c[2]))).collect();
    let triangles: Vec<[u32; 3]> = faces
        .chunks_exact(3)
        .take(128)
        .map(|f| f.iter().map(|&i| (usize::from(i) % vertices) as u32).collect::<Vec<_>>().try_into().unwrap())
        .collect();
    (!triangles.is_empty()).then(|| Mesh::new(positions, triangles))
}

pub fn run(data: &[u8]) {
    let Some(mesh) = mesh_of(data) else { return };
    let options = CheckOptions { max_listed_pairs: LISTED, ..CheckOptions::default() };
    let report = check_with(&mesh, &options, &Progress::new()).expect("a mesh with valid indices checks");
    let all = self_intersection::find_brute_force(&mesh);
    assert_eq!(report.self_intersecting_pairs, all.len(), "pair count differs from the all-pairs reference");
    assert_eq!(report.self_intersecting_pairs_listed, all.len().min(LISTED));
    assert_eq!(report.defects.self_intersecting_pairs.len(), all.len().min(LISTED));
    assert!(report.defects.self_intersecting_pairs.iter().all(|p| all.binary_search(p).is_ok()), "a listed pair is not an intersection");
    let mut faces: Vec<u32> = all.iter().flatten().copied().collect();
    faces.sort_unstable();
    faces.dedup();
    assert_eq!(report.defects.self_intersecting_faces, faces);
    let cancelled = Progress::new();
    cancelled.cancel();
    assert!(matches!(check_with(&mesh, &options, &cancelled), Err(MeshError::Cancelled)));
}
