//! Any bytes given to the PLY mesh and point readers give a result or an error, never a
//! panic, a hang or a giant allocation; indices of a returned mesh are in range.
#![no_main]
use libfuzzer_sys::fuzz_target;
use meshflow_mesh::io::{read_mesh_bytes, read_points_bytes, MeshFormat, PointFormat};

fuzz_target!(|data: &[u8]| {
    if let Ok(mesh) = read_mesh_bytes(data, MeshFormat::Ply) {
        let n = mesh.vertex_count();
        assert!(mesh.triangles.iter().flatten().all(|&v| (v as usize) < n));
        if let Some(normals) = &mesh.normals {
            assert_eq!(normals.len(), n);
        }
    }
    let _ = read_points_bytes(data, PointFormat::Ply);
});
