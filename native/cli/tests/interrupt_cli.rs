//! Ctrl-C (SIGINT) on the `meshflow` binary: while reading, checking, welding and
//! reconstructing, it must end with exit 130 and `meshflow: cancelled`, and must not leave
//! an output file behind. The time from the signal to the exit is printed (the latency
//! measurement itself lives in bench/cancel, where it is run at a known load); the only time
//! limit here is a hang detector far above it.
#![cfg(unix)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Far above the 0.5 s goal: only a process that ignores the signal gets here.
const HANG: Duration = Duration::from_secs(30);

fn dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("meshflow-interrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn spawn(args: &[&str], stderr: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_meshflow"))
        .args(args)
        .current_dir(repo())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(stderr).unwrap())
        .spawn()
        .expect("run meshflow")
}

/// Sends SIGINT once `stderr` contains `ready` (or after `delay` when `ready` is empty),
/// and returns the seconds from the signal to the exit.
fn interrupt(case: &str, args: &[&str], ready: &str, delay: Duration) -> f64 {
    let stderr = dir().join(format!("{case}.stderr"));
    let mut child = spawn(args, &stderr);
    let start = Instant::now();
    loop {
        let text = std::fs::read_to_string(&stderr).unwrap_or_default();
        let is_ready = if ready.is_empty() { start.elapsed() >= delay } else { text.contains(ready) };
        if is_ready {
            break;
        }
        assert!(child.try_wait().unwrap().is_none(), "{case}: ended before the signal: {text}");
        assert!(start.elapsed() < HANG, "{case}: never became ready: {text}");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(child.try_wait().unwrap().is_none(), "{case}: ended before the signal");
    // SAFETY: kill only sends a signal to the child we spawned and still own.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) }, 0);
    let signalled = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if signalled.elapsed() > HANG {
            let _ = child.kill();
            panic!("{case}: still running {HANG:?} after Ctrl-C");
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let latency = signalled.elapsed().as_secs_f64();
    let text = std::fs::read_to_string(&stderr).unwrap();
    assert_eq!(status.code(), Some(130), "{case}: {status:?}: {text}");
    assert!(text.contains("meshflow: cancelled"), "{case}: {text}");
    assert!(!text.contains("panicked"), "{case}: {text}");
    println!("{case}: exit 130 {:.0} ms after Ctrl-C", latency * 1000.0);
    latency
}

fn write(name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir().join(name);
    std::fs::File::create(&path).unwrap().write_all(bytes).unwrap();
    path
}

#[test]
fn ctrl_c_stops_every_phase_with_exit_130_and_no_output() {
    // 30,000 copies of one triangle: 450 million intersecting pairs, minutes of checking.
    let mut obj = String::from("v 0 0 0\nv 1 0 0\nv 0 1 0\n");
    obj += &"f 1 2 3\n".repeat(30_000);
    let copies = write("copies.obj", obj.as_bytes());
    let copies = copies.to_str().unwrap();
    interrupt("check", &["check", copies], "", Duration::from_millis(700));
    interrupt("check --weld", &["check", copies, "--weld"], "", Duration::from_millis(700));

    // A point cloud whose fit runs for its whole time budget (60 s here).
    let mut xyz = String::new();
    let mut rng = meshflow_mesh::rng::SplitMix64::new(3);
    for _ in 0..20_000 {
        let p = [rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.5];
        let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        xyz += &format!("{} {} {}\n", p[0] / n, p[1] / n, p[2] / n);
    }
    let cloud = write("sphere.xyz", xyz.as_bytes());
    let out = dir().join("out.obj");
    let reconstruct = ["reconstruct", cloud.to_str().unwrap(), "-o", out.to_str().unwrap(), "--time-budget", "60"];
    interrupt("reconstruct", &reconstruct, "", Duration::from_millis(1500));
    assert!(!out.exists(), "a cancelled reconstruction wrote {}", out.display());

    // While a large file is still being read (no checkpoints there): the process exits at once.
    let big = write("big.obj", "v 0.5 0.25 0.125\n".repeat(4_000_000).as_bytes());
    interrupt("reading", &["check", big.to_str().unwrap()], "", Duration::from_millis(100));
}
