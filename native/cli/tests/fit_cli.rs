//! `meshflow reconstruct --mode network-fit`, run as its own process on the bundled test-split vase
//! with the shipped model: budgets, the JSON `fit` object, bad options, and Ctrl-C.
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

fn repo(relative: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(relative).to_string_lossy().into_owned()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("meshflow-fit-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::remove_file(&path).ok();
    path
}

fn fit_command(output: &PathBuf, extra: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_meshflow"));
    command
        .args(["reconstruct", &repo("blend-scenes/samples/vase.ply"), "-o"])
        .arg(output)
        .args(["--model", &repo("models/nmf-small.safetensors"), "--template-level", "3", "--mode", "network-fit"])
        .args(extra);
    command
}

fn meshflow_fit(output: &PathBuf, extra: &[&str]) -> Output {
    fit_command(output, extra).output().expect("run meshflow")
}

#[test]
fn three_iterations_report_the_fit_and_write_a_certified_mesh() {
    let out = scratch("vase.obj");
    // A time budget that a loaded CI machine cannot exhaust, so the iteration budget governs.
    let run = meshflow_fit(&out, &["--iterations", "3", "--time-budget", "900", "--json"]);
    assert!(run.status.success(), "stderr: {}", String::from_utf8_lossy(&run.stderr));
    assert!(run.stderr.is_empty(), "--json is quiet on stderr: {}", String::from_utf8_lossy(&run.stderr));
    let json: serde_json::Value = serde_json::from_slice(&run.stdout).expect("one JSON object");
    assert_eq!(json["mode"], "network-fit");
    assert_eq!(json["certified"], true, "{}", json["defects"]);
    let fit = &json["fit"];
    assert_eq!(fit["iterations"], 3);
    assert_eq!(fit["stopped_by"], "iteration budget");
    let before = fit["chamfer_before"].as_f64().unwrap();
    let after = fit["chamfer_after"].as_f64().unwrap();
    let seconds = fit["seconds"].as_f64().unwrap();
    assert!(before > 0.0 && after > 0.0 && seconds > 0.0, "{fit}");
    let rate = fit["improvement_per_second"].as_f64().unwrap();
    assert!((rate - (before - after) / seconds).abs() <= 1e-9 * before.max(1.0), "{fit}");
    let mesh = std::fs::read_to_string(&out).unwrap();
    assert_eq!(mesh.lines().filter(|l| l.starts_with("f ")).count(), 1280);

    // The human report says what the fit did; progress goes to stderr.
    let human = meshflow_fit(&out, &["--iterations", "1"]);
    assert!(human.status.success());
    let stdout = String::from_utf8_lossy(&human.stdout);
    assert!(stdout.contains("fit: 1 iterations") && stdout.contains("Chamfer-L2"), "{stdout}");
    assert!(String::from_utf8_lossy(&human.stderr).contains("meshflow fit: iteration 1/1"));

    // Preview mode (the network alone; `infer` is its old name) has no fit object.
    let infer = Command::new(env!("CARGO_BIN_EXE_meshflow"))
        .args(["reconstruct", &repo("blend-scenes/samples/vase.ply"), "-o"])
        .arg(&out)
        .args(["--template-level", "3", "--json", "--mode", "infer", "--model", &repo("models/nmf-small.safetensors")])
        .output()
        .unwrap();
    let json: serde_json::Value = serde_json::from_slice(&infer.stdout).unwrap();
    assert_eq!(json["mode"], "preview");
    assert!(json["fit"].is_null());
}

#[test]
fn bad_budgets_are_one_line_errors() {
    let out = scratch("bad.obj");
    for (args, words) in [(["--time-budget", "0"], "time budget"), (["--iterations", "0"], "iteration budget")] {
        let run = meshflow_fit(&out, &args);
        assert_eq!(run.status.code(), Some(2));
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(stderr.contains(words) && stderr.lines().count() <= 2, "{stderr}");
        assert!(!out.exists());
    }
}

#[test]
fn ctrl_c_cancels_with_status_130_and_writes_nothing() {
    let out = scratch("cancelled.obj");
    let mut child = fit_command(&out, &["--time-budget", "300"]).stderr(Stdio::piped()).stdout(Stdio::null()).spawn().unwrap();
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        if stderr.read_line(&mut line).unwrap() == 0 {
            panic!("meshflow ended before fitting: {seen}");
        }
        seen += &line;
        if line.contains("meshflow fit: iteration") {
            break;
        }
    }
    let killed = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(killed.success());
    let status = child.wait().unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    assert_eq!(status.code(), Some(130), "{seen}{rest}");
    assert!(rest.contains("cancelled"), "{rest}");
    assert!(!out.exists(), "a cancelled run writes no output");
}
