//! `check` on arbitrary small meshes (see bodies/check_mesh.rs for what it asserts).
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "../bodies/check_mesh.rs"]
mod body;

fuzz_target!(|data: &[u8]| body::run(data));
