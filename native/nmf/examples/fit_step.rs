//! Fit-step benchmark (bench/fit/run.sh): interleaved rounds of the autograd step and the
//! engine step on one cloud, same seeds, printing one JSON line per step.
//! Usage: fit_step CHECKPOINT CLOUD [ROUNDS] [STEPS_PER_ROUND] [BACKENDS]
//! BACKENDS is a comma list of `autograd` / `engine` (default both).
use meshflow_nmf::fit::profile::step_times;
use meshflow_nmf::fit::{FitBackend, FitOptions};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: fit_step CHECKPOINT CLOUD [ROUNDS] [STEPS_PER_ROUND] [BACKENDS]");
        std::process::exit(2);
    }
    let checkpoint = meshflow_nmf::network::checkpoint::load(std::path::Path::new(&args[1])).expect("checkpoint");
    let cloud = meshflow_mesh::io::read_points(std::path::Path::new(&args[2])).expect("cloud");
    let rounds: usize = args.get(3).map_or(3, |s| s.parse().expect("rounds"));
    let steps: usize = args.get(4).map_or(3, |s| s.parse().expect("steps"));
    let backends: Vec<FitBackend> = args
        .get(5)
        .map_or("autograd,engine", String::as_str)
        .split(',')
        .map(|b| match b {
            "autograd" => FitBackend::Autograd,
            "engine" => FitBackend::Engine,
            other => panic!("unknown backend {other}"),
        })
        .collect();
    for round in 0..rounds {
        for &backend in &backends {
            let options = FitOptions { backend, ..FitOptions::default() };
            let times = step_times(&checkpoint.config, &checkpoint.tensors, &cloud, &options, steps).expect("fit steps");
            for (i, t) in times.iter().enumerate() {
                println!(
                    "{{\"round\":{round},\"backend\":\"{}\",\"step\":{i},\"threads\":{},\"forward\":{:.5},\"sampling\":{:.5},\"chamfer\":{:.5},\"backward\":{:.5},\"adam\":{:.5},\"total\":{:.5},\"loss\":{:.6}}}",
                    match backend { FitBackend::Engine => "engine", FitBackend::Autograd => "autograd" },
                    rayon::current_num_threads(),
                    t.forward, t.sampling, t.chamfer, t.backward, t.adam, t.total, t.loss
                );
            }
        }
    }
}
