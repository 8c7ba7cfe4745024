//! The cloud template on one point file: reads the cloud (.ply, .xyz, .npy, .obj), builds
//! the template, writes it as OBJ, prints the report, the time of each stage and the
//! process's peak memory.
//!
//! `cargo run --release -p meshflow-mesh --example wrap_bench -- CLOUD OUT.obj [--faces N]
//!  [--close-gaps W] [--repeat R] [--resample N] [--thin 1]`
//!
//! `--resample N` draws N points from a mesh input's surface instead of using its
//! vertices (seed 1), for clouds of any size from one shape. With `--repeat R` the
//! template is built R times and the median wall time is printed beside each run's.
//! `--thin 1` thins a large cloud first as the default reconstruction does
//! (`meshflow_mesh::thinning`, to `thinned_points(faces)` points).
use std::path::Path;
use std::time::Instant;

use meshflow_mesh::io::{read_mesh, read_points, write_mesh};
use meshflow_mesh::progress::Progress;
use meshflow_mesh::sample::sample_surface;
use meshflow_mesh::thinning;
use meshflow_mesh::certificate::Certificate;
use meshflow_mesh::wrap::{cloud_template, TemplateOptions};

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmHWM:")).map(|l| l.to_string()))
        .and_then(|l| l.split_whitespace().nth(1).and_then(|kb| kb.parse::<f64>().ok()))
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// CPU time of the whole process (all threads), from /proc, in milliseconds: robust to
/// other load on a shared machine, where wall time is not.
fn cpu_ms() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return f64::NAN };
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (ticks(11) + ticks(12)) * 10.0
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        eprintln!("usage: wrap_bench CLOUD OUT.obj [--faces N] [--close-gaps W] [--repeat R] [--resample N]");
        std::process::exit(2);
    }
    let mut options = TemplateOptions::default();
    let (mut repeat, mut resample, mut thin) = (1usize, 0usize, false);
    let mut i = 2;
    while i + 1 < args.len() {
        let value = &args[i + 1];
        match args[i].as_str() {
            "--faces" => options.target_faces = value.parse().expect("--faces N"),
            "--close-gaps" => options.close_gaps = Some(value.parse().expect("--close-gaps W")),
            "--repeat" => repeat = value.parse().expect("--repeat R"),
            "--resample" => resample = value.parse().expect("--resample N"),
            "--thin" => thin = value == "1",
            other => panic!("unknown option {other}"),
        }
        i += 2;
    }
    let t = Instant::now();
    let points = if resample > 0 {
        let mesh = read_mesh(Path::new(&args[0])).unwrap_or_else(|e| panic!("{e}"));
        sample_surface(&mesh, resample, 1).positions
    } else {
        read_points(Path::new(&args[0])).unwrap_or_else(|e| panic!("{e}")).positions
    };
    println!("read {} points in {:.1} ms", points.len(), t.elapsed().as_secs_f64() * 1e3);
    let points = match thin.then(|| thinning::thin(&points, thinning::thinned_points(options.target_faces))).flatten() {
        Some(thinned) => {
            println!("thinned to {} points in {:.1} ms", thinned.points.len(), thinned.report.seconds * 1e3);
            thinned.points
        }
        None => points,
    };

    let mut walls = Vec::new();
    let mut last = None;
    for run in 0..repeat {
        let t = Instant::now();
        let cpu = cpu_ms();
        match cloud_template(&points, &options, &Progress::new()) {
            Ok(template) => {
                let wall = t.elapsed().as_secs_f64() * 1e3;
                walls.push(wall);
                let stages: Vec<String> =
                    template.report.timings_ms.iter().map(|(k, v)| format!("{k} {v:.0}")).collect();
                println!("run {run}: {wall:.0} ms wall, {:.0} ms CPU ({})", cpu_ms() - cpu, stages.join(", "));
                last = Some(template);
            }
            Err(e) => {
                println!("no template: {e}");
                std::process::exit(1);
            }
        }
    }
    let template = last.expect("at least one run");
    walls.sort_by(f64::total_cmp);
    println!("median wall {:.0} ms over {repeat} runs; peak memory {:.0} MiB", walls[walls.len() / 2], peak_rss_mib());
    let certified = Certificate::TEMPLATE.judge(&template.mesh, &Progress::new()).map(|v| v.map(|_| ()).map_err(|f| f.reasons));
    println!("certified: {certified:?}");
    println!("{}", serde_json::to_string_pretty(&template.report).unwrap());
    write_mesh(Path::new(&args[1]), &template.mesh).unwrap_or_else(|e| panic!("{e}"));
}
