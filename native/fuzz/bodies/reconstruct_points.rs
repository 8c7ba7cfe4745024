//! The body of the `reconstruct_points` fuzz target, shared with the replay test that runs it
//! in `cargo test` (native/mesh/tests/fuzz_replay.rs): the point-cloud path a user's file
//! takes (the XYZ reader, then `reconstruct_surface`: the cloud template or the icosphere,
//! the certified flow, subdivision) must give a certified closed mesh or a clean error on any
//! input, never a panic, and a cancelled run must return `Cancelled`.
use meshflow_mesh::io::{read_points_bytes, PointFormat};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::surface::{reconstruct_surface, SurfaceOptions, TopologyChoice, MIN_FACES};
use meshflow_mesh::{MeshError, Vec3};

/// At most this many points: a run stays well under a second.
const MAX_POINTS: usize = 400;

/// Bytes to points. Byte 0: bit 0 picks the topology (Auto or Sphere), bit 1 how the rest
/// is read: as XYZ text (any numbers a file may hold, NaN and 1e30 included), or as 3 bytes
/// per point on a coarse grid (`byte as i8 >> 3`), where coplanar, collinear and repeated
/// points are common. None when nothing is left to reconstruct.
pub fn points_of(data: &[u8]) -> Option<(Vec<Vec3>, TopologyChoice)> {
    let (&mode, rest) = data.split_first()?;
    let topology = if mode & 1 == 0 { TopologyChoice::Auto } else { TopologyChoice::Sphere };
    let points: Vec<Vec3> = if mode & 2 == 0 {
        read_points_bytes(rest, PointFormat::Xyz).ok()?.positions
    } else {
        let grid = |b: u8| f32::from((b as i8) >> 3);
        rest.chunks_exact(3).map(|c| Vec3::new(grid(c[0]), grid(c[1]), grid(c[2]))).collect()
    };
    (!points.is_empty() && points.len() <= MAX_POINTS).then_some((points, topology))
}

pub fn run(data: &[u8]) {
    let Some((points, topology)) = points_of(data) else { return };
    let options = SurfaceOptions { topology, faces: MIN_FACES, time_budget: 0.05, ..SurfaceOptions::default() };
    let progress = Progress::new();
    match reconstruct_surface(&points, &options, &progress) {
        Ok(surface) => {
            assert!(surface.report.certified, "an uncertified surface was returned");
            assert!(surface.mesh.face_count() > 0 && surface.check.boundary_edges == 0, "not a closed mesh");
            assert!(surface.mesh.positions.iter().all(|p| p.is_finite()), "a non-finite vertex");
            surface.mesh.validate().expect("indices in range");
        }
        Err(MeshError::Cancelled) => panic!("cancelled without a cancel"),
        Err(error) => assert!(!error.to_string().is_empty()),
    }
    let cancelled = Progress::new();
    cancelled.cancel();
    assert!(
        matches!(reconstruct_surface(&points, &options, &cancelled), Err(MeshError::Cancelled | MeshError::Invalid(_))),
        "a cancelled run did not stop"
    );
}
