//! The `check_mesh` fuzz target's body (native/fuzz/bodies/check_mesh.rs) as a normal test,
//! so that `cargo test` runs it without nightly or cargo-fuzz: over the committed corpus in
//! native/fuzz/regressions/check_mesh/ and over 3,000 inputs drawn from a fixed seed.
#[path = "../../fuzz/bodies/check_mesh.rs"]
mod check_mesh;

use meshflow_mesh::rng::SplitMix64;

#[test]
fn check_mesh_corpus_and_seeds() {
    let corpus = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions/check_mesh");
    let mut replayed = 0;
    for entry in std::fs::read_dir(&corpus).expect("the committed corpus") {
        let path = entry.unwrap().path();
        check_mesh::run(&std::fs::read(&path).unwrap());
        replayed += 1;
    }
    assert!(replayed >= 3, "only {replayed} corpus files in {}", corpus.display());
    let mut rng = SplitMix64::new(0x5eed_cafe);
    for _ in 0..3000 {
        let len = 1 + rng.below(600);
        let data: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
        check_mesh::run(&data);
    }
}
