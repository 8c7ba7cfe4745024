//! Empty: present so that the crate's build-dependencies (feature pins for the proc-macro
//! side of the dependency tree) take part in feature resolution.
fn main() {}
