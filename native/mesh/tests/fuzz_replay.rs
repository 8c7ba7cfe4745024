//! The `check_mesh` and `reconstruct_points` fuzz targets' bodies (native/fuzz/bodies/) as
//! normal tests, so that `cargo test` runs them without nightly or cargo-fuzz: over the
//! committed corpus in native/fuzz/regressions/<target>/ and over inputs drawn from a fixed
//! seed (3,000 small meshes; 30 point clouds, each a reconstruction of up to 0.05 s of flow).
#[path = "../../fuzz/bodies/check_mesh.rs"]
mod check_mesh;
#[path = "../../fuzz/bodies/reconstruct_points.rs"]
mod reconstruct_points;

use meshflow_mesh::rng::SplitMix64;

/// Runs `body` on every file of the target's committed corpus; returns how many there were.
fn replay_corpus(target: &str, body: fn(&[u8])) -> usize {
    let corpus = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions").join(target);
    let mut replayed = 0;
    for entry in std::fs::read_dir(&corpus).expect("the committed corpus") {
        body(&std::fs::read(entry.unwrap().path()).unwrap());
        replayed += 1;
    }
    replayed
}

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

#[test]
fn reconstruct_points_corpus_and_seeds() {
    let replayed = replay_corpus("reconstruct_points", reconstruct_points::run);
    assert!(replayed >= 4, "only {replayed} corpus files for reconstruct_points");
    let mut rng = SplitMix64::new(0x00c1_0d5e_ed);
    // Numbers a point file may hold, the hostile ones included.
    let numbers = ["0", "1", "-1", "0.5", "-0.25", "2", "1e-3", "7", "nan", "inf", "-inf", "1e30", "-0", "1e-30", "3.4e38", "x"];
    for round in 0..30u64 {
        // Half grid clouds of 4 to 120 points, half XYZ text of 4 to 60 lines of those numbers.
        let data: Vec<u8> = if round % 2 == 0 {
            let points = 4 + rng.below(117);
            std::iter::once(2 | (round / 2 % 2) as u8).chain((0..3 * points).map(|_| rng.next_u64() as u8)).collect()
        } else {
            let mut text = String::new();
            for _ in 0..4 + rng.below(57) {
                // Mostly the first eight (ordinary) numbers; now and then a hostile one.
                let mut pick = || numbers[if rng.below(8) == 0 { rng.below(numbers.len()) } else { rng.below(8) }];
                text += &format!("{} {} {}\n", pick(), pick(), pick());
            }
            std::iter::once((round / 2 % 2) as u8).chain(text.bytes()).collect()
        };
        reconstruct_points::run(&data);
    }
}
