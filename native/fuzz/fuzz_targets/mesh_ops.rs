//! The mesh operations the Python module exposes run on whatever a user passes: any
//! mesh a reader accepts (NaN, huge coordinates, degenerate and repeated faces) must
//! weld, sample and smooth without a panic, keeping the counts each one promises.
#![no_main]
use libfuzzer_sys::fuzz_target;
use meshflow_mesh::io::{read_mesh_bytes, MeshFormat};
use meshflow_mesh::{sample, smooth, weld};

fuzz_target!(|data: &[u8]| {
    // First byte: the weld tolerance (as a power of two); the rest: a PLY file.
    let Some((&knob, ply)) = data.split_first() else { return };
    let Ok(mesh) = read_mesh_bytes(ply, MeshFormat::Ply) else { return };
    let tolerance = (2f32).powi(knob as i32 - 128);
    let (welded, report) = weld::weld(&mesh, tolerance);
    assert_eq!(welded.face_count(), mesh.face_count());
    assert_eq!(report.vertices_after, welded.vertex_count());
    assert!(report.vertices_after <= mesh.vertex_count());
    let n = welded.vertex_count();
    assert!(welded.triangles.iter().flatten().all(|&v| (v as usize) < n));
    let cloud = sample::sample_surface(&welded, 64, knob as u64);
    assert!(cloud.is_empty() || cloud.len() == 64);
    let smoothed = smooth::laplacian(&welded, 2, 0.5);
    assert_eq!(smoothed.triangles, welded.triangles);
});
