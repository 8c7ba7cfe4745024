//! Any bytes given to the XYZ point reader give points or an error, never a panic or a hang.
#![no_main]
use libfuzzer_sys::fuzz_target;
use meshflow_mesh::io::{read_points_bytes, PointFormat};

fuzz_target!(|data: &[u8]| {
    if let Ok(points) = read_points_bytes(data, PointFormat::Xyz) {
        if let Some(normals) = &points.normals {
            assert_eq!(normals.len(), points.len());
        }
    }
});
