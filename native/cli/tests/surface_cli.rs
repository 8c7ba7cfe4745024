//! `meshflow reconstruct` in its default mode (the fitted surface), run as its own process on
//! the bundled test-split vase: auto and sphere topology, the face budget, the JSON report,
//! a user template, and bad options as one-line errors with nothing written.
use std::path::PathBuf;
use std::process::{Command, Output};

fn repo(relative: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(relative).to_string_lossy().into_owned()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("meshflow-surface-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::remove_file(&path).ok();
    path
}

fn reconstruct(output: &PathBuf, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_meshflow"))
        .args(["reconstruct", &repo("blend-scenes/samples/vase.ply"), "-o"])
        .arg(output)
        .args(extra)
        .output()
        .expect("run meshflow")
}

fn json(run: &Output) -> serde_json::Value {
    assert!(run.status.success(), "stderr: {}", String::from_utf8_lossy(&run.stderr));
    serde_json::from_slice(&run.stdout).expect("one JSON object")
}

#[test]
fn the_default_is_a_certified_fitted_surface() {
    let out = scratch("vase.ply");
    let j = json(&reconstruct(&out, &["--faces", "3000", "--json"]));
    assert_eq!(j["mode"], "surface");
    assert_eq!(j["certified"], true);
    assert_eq!(j["surface"]["topology"], "auto");
    assert_eq!(j["report"]["self_intersecting_faces"], 0);
    assert_eq!(j["report"]["boundary_edges"], 0);
    assert!(j["surface"]["genus_reason"].as_str().unwrap().contains("cloud"), "{}", j["surface"]);
    assert!(out.is_file());

    // Sphere topology: the level-4 icosphere's faces and its UVs in the .obj.
    let obj = scratch("vase.obj");
    let j = json(&reconstruct(&obj, &["--topology", "sphere", "--faces", "5000", "--json"]));
    assert_eq!((j["faces"].as_u64(), j["surface"]["genus"].as_i64()), (Some(5120), Some(0)));
    let text = std::fs::read_to_string(&obj).unwrap();
    assert_eq!(text.lines().filter(|l| l.starts_with("vt ")).count(), 2562);

    // A user template sets the topology.
    let template = scratch("template.obj");
    assert!(Command::new(env!("CARGO_BIN_EXE_meshflow"))
        .args(["reconstruct", &repo("blend-scenes/samples/vase.ply"), "-o"])
        .arg(&template)
        .args(["--topology", "sphere", "--faces", "320"])
        .status()
        .unwrap()
        .success());
    let j = json(&reconstruct(&out, &["--template", template.to_str().unwrap(), "--faces", "1280", "--json"]));
    assert_eq!((j["surface"]["topology"].as_str(), j["faces"].as_u64()), (Some("template"), Some(1280)));
}

#[test]
fn bad_options_are_one_line_errors_and_write_nothing() {
    let out = scratch("bad.obj");
    for (args, words) in [(vec!["--faces", "5"], "face budget"), (vec!["--time-budget", "0"], "time budget")] {
        let run = reconstruct(&out, &args);
        assert_eq!(run.status.code(), Some(2));
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(stderr.contains(words) && stderr.lines().count() <= 2, "{stderr}");
        assert!(!out.exists());
    }
}

#[test]
fn a_cloud_too_sparse_for_a_surface_is_an_error_and_writes_nothing() {
    // Four points (a tetrahedron's corners) bound a volume only as a blob of the closing's
    // own balls: the default path refuses them instead of returning that blob.
    let cloud = scratch("four.xyz");
    std::fs::write(&cloud, "0 0 0\n1 0 0\n0 1 0\n0 0 1\n").unwrap();
    let out = scratch("four.obj");
    let run = Command::new(env!("CARGO_BIN_EXE_meshflow"))
        .args(["reconstruct", cloud.to_str().unwrap(), "-o"])
        .arg(&out)
        .output()
        .expect("run meshflow");
    assert_eq!(run.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&run.stderr);
    // Progress lines come first; the error is one line naming the problem.
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("meshflow: error: ")).collect();
    assert!(errors.len() == 1 && errors[0].contains("too sparse"), "{stderr}");
    assert!(!out.exists());
}
