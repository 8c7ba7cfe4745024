//! Any bytes given to the OBJ reader give a mesh or an error, never a panic or a hang;
//! a mesh it returns has every index in range, and the OBJ point reader agrees on the vertices.
#![no_main]
use libfuzzer_sys::fuzz_target;
use meshflow_mesh::io::{read_mesh_bytes, read_points_bytes, MeshFormat, PointFormat};

fuzz_target!(|data: &[u8]| {
    if let Ok(mesh) = read_mesh_bytes(data, MeshFormat::Obj) {
        let n = mesh.vertex_count();
        assert!(mesh.triangles.iter().flatten().all(|&v| (v as usize) < n));
        let points = read_points_bytes(data, PointFormat::Obj).expect("a readable OBJ mesh has readable v lines");
        assert_eq!(points.len(), n);
    }
});
