//! Fit-step benchmark (bench/fit/run.sh): interleaved rounds of the autograd step and the
//! engine step on one cloud, same seeds, printing one JSON line per step.
//! Usage: fit_step CHECKPOINT CLOUD [ROUNDS] [STEPS_PER_ROUND] [BACKENDS] [SETTINGS]
//! BACKENDS is a comma list of `autograd` / `engine` (default both). SETTINGS (default
//! `rk4:2:3`) is SCHEME:RK_STEPS:LEVEL, the integration scheme ([`Scheme`]), its steps per
//! solve and the template level, for timing the cheaper steps of bench/fit/RESULTS.md.
//! `fit_step --fixture DIR CHECKPOINT CLOUD STEPS` instead writes what those steps consume
//! (code, template, targets; raw little-endian f32/u32 files and meta.json) for
//! tools/parity/torch_fit_step.py, the PyTorch peer.
use meshflow_nmf::fit::profile::{step_inputs, step_times};
use meshflow_nmf::fit::{FitBackend, FitOptions, Scheme};

fn write_f32(path: std::path::PathBuf, values: &[f32]) {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(&path, bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
}

fn fixture(args: &[String]) {
    let dir = std::path::PathBuf::from(&args[2]);
    let checkpoint = meshflow_nmf::network::checkpoint::load(std::path::Path::new(&args[3])).expect("checkpoint");
    let cloud = meshflow_mesh::io::read_points(std::path::Path::new(&args[4])).expect("cloud");
    let steps: usize = args.get(5).map_or(8, |s| s.parse().expect("steps"));
    // The benchmark's step (RK4, 2 steps per solve: the training setting bench_pytorch.py
    // implements), whatever the fit's defaults are.
    let options = FitOptions { scheme: Scheme::Rk4, rk4_steps: 2, ..FitOptions::default() };
    let inputs = step_inputs(&checkpoint.config, &checkpoint.tensors, &cloud, &options, steps).expect("step inputs");
    std::fs::create_dir_all(&dir).expect("fixture dir");
    write_f32(dir.join("code.f32"), &inputs.code);
    write_f32(dir.join("template.f32"), &inputs.template);
    write_f32(dir.join("stage0.f32"), &inputs.first_stage0);
    write_f32(dir.join("targets.f32"), &inputs.targets.concat());
    let faces: Vec<u8> = inputs.faces.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(dir.join("faces.u32"), faces).expect("faces");
    let meta = format!(
        "{{\"vertices\":{},\"faces\":{},\"latent\":{},\"steps\":{steps},\"target_points\":{},\"surface_samples\":{},\"rk4_steps\":{},\"time\":{},\"learning_rate\":{},\"loss_weights\":{:?}}}",
        inputs.template.len() / 3,
        inputs.faces.len(),
        inputs.code.len(),
        options.target_points,
        options.surface_samples,
        options.rk4_steps,
        inputs.time,
        options.learning_rate,
        options.loss_weights
    );
    std::fs::write(dir.join("meta.json"), meta).expect("meta");
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--fixture") {
        if args.len() < 5 {
            eprintln!("usage: fit_step --fixture DIR CHECKPOINT CLOUD [STEPS]");
            std::process::exit(2);
        }
        fixture(&args);
        return;
    }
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
    let settings = args.get(6).map_or("rk4:2:3", String::as_str);
    let parts: Vec<&str> = settings.split(':').collect();
    let [scheme, rk_steps, level] = parts[..] else { panic!("SETTINGS is SCHEME:RK_STEPS:LEVEL, got {settings}") };
    let scheme = Scheme::parse(scheme).unwrap_or_else(|| panic!("unknown scheme {scheme}"));
    let rk4_steps: usize = rk_steps.parse().expect("RK steps");
    let template_level: u32 = level.parse().expect("level");
    for round in 0..rounds {
        for &backend in &backends {
            let options = FitOptions {
                backend,
                scheme,
                rk4_steps,
                template_level,
                final_template_level: template_level,
                ..FitOptions::default()
            };
            let times = step_times(&checkpoint.config, &checkpoint.tensors, &cloud, &options, steps).expect("fit steps");
            for (i, t) in times.iter().enumerate() {
                println!(
                    "{{\"round\":{round},\"backend\":\"{}\",\"settings\":\"{settings}\",\"step\":{i},\"threads\":{},\"forward\":{:.5},\"sampling\":{:.5},\"chamfer\":{:.5},\"backward\":{:.5},\"adam\":{:.5},\"total\":{:.5},\"cpu\":{:.3},\"loss\":{:.6}}}",
                    match backend { FitBackend::Engine => "engine", FitBackend::Autograd => "autograd" },
                    rayon::current_num_threads(),
                    t.forward, t.sampling, t.chamfer, t.backward, t.adam, t.total, t.cpu, t.loss
                );
            }
        }
    }
}
