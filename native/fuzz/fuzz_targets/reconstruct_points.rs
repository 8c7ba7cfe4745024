//! See bodies/reconstruct_points.rs for what it feeds and asserts.
#![no_main]
use libfuzzer_sys::fuzz_target;

#[path = "../bodies/reconstruct_points.rs"]
mod body;

fuzz_target!(|data: &[u8]| body::run(data));
