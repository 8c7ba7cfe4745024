//! Convergence study of the per-shape fit (bench/fit/converge.sh): for each cloud, each named
//! variant of the fit's convergence settings within one time budget, interleaved so that the
//! machine's load falls on every variant alike. Prints one JSON line per (cloud, variant).
//! Usage: fit_converge CHECKPOINT BUDGET VARIANTS CLOUD...
//! BUDGET is seconds of fitting (`10`) or a number of steps (`24it`, free of the machine's load).
//! VARIANTS is a comma list of the names in `variant` below, each optionally with its own
//! budget after an `@` (`mid2@43it`): equal-cost comparisons of steps of different cost.
use meshflow_mesh::progress::Progress;
use meshflow_nmf::fit::{fit_with_observer, FitOptions, RateSchedule, Scheme};

/// The settings of a variant (time budget aside).
fn variant(name: &str) -> FitOptions {
    // Training's integration (RK4, 2 steps per solve): what every variant but `default`
    // started from when it was measured.
    let rk4x2 = FitOptions { scheme: Scheme::Rk4, rk4_steps: 2, ..FitOptions::default() };
    let plain = rk4x2.plain_step();
    let cosine = RateSchedule::Cosine { floor: 0.05 };
    match name {
        "plain" => plain,
        "lr1e-3" => FitOptions { learning_rate: 1e-3, ..plain },
        "cos1e-3" => FitOptions { learning_rate: 1e-3, schedule: cosine, ..plain },
        "cos3e-3" => FitOptions { learning_rate: 3e-3, schedule: cosine, ..plain },
        "cos1e-3-best" => FitOptions { learning_rate: 1e-3, schedule: cosine, keep_best: true, ..plain },
        "plateau1e-3" => FitOptions {
            learning_rate: 1e-3,
            schedule: RateSchedule::Plateau { patience: 3, factor: 0.5 },
            keep_best: true,
            ..plain
        },
        "cos1e-3-lap" => FitOptions { learning_rate: 1e-3, schedule: cosine, laplacian_weight: 1.0, ..plain },
        "cos1e-3-lap01" => FitOptions { learning_rate: 1e-3, schedule: cosine, laplacian_weight: 0.1, ..plain },
        "cos1e-3-edge" => FitOptions { learning_rate: 1e-3, schedule: cosine, edge_weight: 0.1, ..plain },
        "cos1e-3-c2f4" => FitOptions { learning_rate: 1e-3, schedule: cosine, final_template_level: 4, points_growth: 2, ..plain },
        "cos1e-3-l4" => FitOptions { learning_rate: 1e-3, schedule: cosine, template_level: 4, final_template_level: 4, ..plain },
        "lr2e-3" => FitOptions { learning_rate: 2e-3, ..plain },
        "lr1e-3-best" => FitOptions { learning_rate: 1e-3, keep_best: true, ..plain },
        "lr1e-3-lap01" => FitOptions { learning_rate: 1e-3, laplacian_weight: 0.1, ..plain },
        "lr1e-3-edge" => FitOptions { learning_rate: 1e-3, edge_weight: 0.1, ..plain },
        "plateau2e-3" => FitOptions {
            learning_rate: 2e-3,
            schedule: RateSchedule::Plateau { patience: 3, factor: 0.5 },
            keep_best: true,
            ..plain
        },
        "lr1e-3-lap10" => FitOptions { learning_rate: 1e-3, laplacian_weight: 10.0, ..plain },
        "lr1e-3-lap100" => FitOptions { learning_rate: 1e-3, laplacian_weight: 100.0, ..plain },
        "lr1e-3-edge1" => FitOptions { learning_rate: 1e-3, edge_weight: 1.0, ..plain },
        "default" => FitOptions::default(),
        // The defaults with training's RK4 × 2 steps: the defaults before the midpoint rule
        // (called `default` in the results of 2026-12-22 06:03–06:45 UTC).
        "rk4-2" => rk4x2,
        // Fewer FLOPs per step, from rk4-2 (bench/fit/RESULTS.md, "Fewer FLOPs per step").
        "mid2" => FitOptions { scheme: Scheme::Midpoint, ..rk4x2.clone() },
        "mid1" => FitOptions { scheme: Scheme::Midpoint, rk4_steps: 1, ..rk4x2.clone() },
        "euler2" => FitOptions { scheme: Scheme::Euler, ..rk4x2.clone() },
        "euler1" => FitOptions { scheme: Scheme::Euler, rk4_steps: 1, ..rk4x2.clone() },
        "rk4-1" => FitOptions { rk4_steps: 1, ..rk4x2.clone() },
        // The normal term where the input has normals (every validation cloud has them).
        "normal0.001" => FitOptions { normal_weight: 0.001, ..rk4x2.clone() },
        "normal0.01" => FitOptions { normal_weight: 0.01, ..rk4x2.clone() },
        "normal0.1" => FitOptions { normal_weight: 0.1, ..rk4x2.clone() },
        "normal1" => FitOptions { normal_weight: 1.0, ..rk4x2.clone() },
        "mid1-normal0.1" => FitOptions { scheme: Scheme::Midpoint, rk4_steps: 1, normal_weight: 0.1, ..rk4x2.clone() },
        "mid1-normal1" => FitOptions { scheme: Scheme::Midpoint, rk4_steps: 1, normal_weight: 1.0, ..rk4x2.clone() },
        "rk4-1-normal0.1" => FitOptions { rk4_steps: 1, normal_weight: 0.1, ..rk4x2.clone() },
        "c2f34" => FitOptions { final_template_level: 4, points_growth: 2, ..rk4x2.clone() },
        "c2f345" => FitOptions { final_template_level: 5, points_growth: 2, ..rk4x2.clone() },
        "mid1-c2f34" => FitOptions {
            scheme: Scheme::Midpoint,
            rk4_steps: 1,
            final_template_level: 4,
            points_growth: 2,
            ..rk4x2.clone()
        },
        other => panic!("unknown variant {other}"),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 5 {
        eprintln!("usage: fit_converge CHECKPOINT BUDGET VARIANTS CLOUD...");
        std::process::exit(2);
    }
    let checkpoint = meshflow_nmf::network::checkpoint::load(std::path::Path::new(&args[1])).expect("checkpoint");
    let budget = |text: &str| -> (f64, usize) {
        match text.strip_suffix("it") {
            Some(steps) => (1e6, steps.parse().expect("steps")),
            None => (text.parse().expect("seconds"), usize::MAX),
        }
    };
    let variants: Vec<&str> = args[3].split(',').collect();
    for cloud_path in &args[4..] {
        let cloud = meshflow_mesh::io::read_points(std::path::Path::new(cloud_path)).expect("cloud");
        for name in &variants {
            let (base, (time_budget, max_iterations)) = match name.split_once('@') {
                Some((base, own)) => (base, budget(own)),
                None => (*name, budget(&args[2])),
            };
            let options = FitOptions { time_budget, max_iterations, ..variant(base) };
            let mut losses = Vec::new();
            let fit = fit_with_observer(&checkpoint, &cloud, &options, &Progress::new(), &mut |it| losses.push(it.loss))
                .expect("fit");
            let s = &fit.stats;
            let climbs = losses.windows(2).filter(|w| w[1] > w[0]).count();
            let q = &fit.reconstruction.report.triangle_quality;
            println!(
                "{{\"cloud\":\"{cloud_path}\",\"variant\":\"{name}\",\"threads\":{},\"iterations\":{},\"seconds\":{:.3},\"chamfer_before\":{:.6e},\"chamfer_after\":{:.6e},\"loss_first\":{:.6e},\"loss_last\":{:.6e},\"loss_min\":{:.6e},\"climbs\":{climbs},\"certified\":{},\"faces_under_10\":{:.5},\"total_seconds\":{:.3}}}",
                rayon::current_num_threads(),
                s.iterations,
                s.seconds,
                s.chamfer_before,
                s.chamfer_after,
                s.loss_first,
                s.loss_last,
                losses.iter().cloned().fold(f64::INFINITY, f64::min),
                fit.reconstruction.certified,
                q.under_10_deg_percent,
                s.total_seconds,
            );
        }
    }
}
