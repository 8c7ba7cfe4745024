//! Any bytes given to the STL reader give a triangle soup or an error, never a panic or a hang.
#![no_main]
use libfuzzer_sys::fuzz_target;
use meshflow_mesh::io::{read_mesh_bytes, MeshFormat};

fuzz_target!(|data: &[u8]| {
    if let Ok(mesh) = read_mesh_bytes(data, MeshFormat::Stl) {
        assert_eq!(mesh.vertex_count(), 3 * mesh.face_count());
        // Welding the soup must not panic either.
        let (welded, report) = meshflow_mesh::weld::weld_exact(&mesh);
        assert_eq!(welded.face_count(), mesh.face_count());
        assert_eq!(report.vertices_after, welded.vertex_count());
    }
});
