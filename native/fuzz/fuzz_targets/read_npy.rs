//! Any bytes given to the .npy reader give an array or an error, never a panic, a hang
//! or an allocation larger than the input; a returned array holds what its shape says.
#![no_main]
use libfuzzer_sys::fuzz_target;
use meshflow_mesh::io::{npy, read_points_bytes, PointFormat};

fuzz_target!(|data: &[u8]| {
    if let Ok((shape, values)) = npy::parse_f32(data) {
        assert_eq!(shape.iter().product::<usize>(), values.len());
    }
    let _ = read_points_bytes(data, PointFormat::Npy);
});
