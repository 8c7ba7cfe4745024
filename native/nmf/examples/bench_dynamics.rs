//! Times the fused NMF dynamics kernel: one evaluation (median of repeated runs) and a dopri5
//! solve over [0, 0.2] with the official diluted norm, at the paper's size by default.
//!
//! `cargo run --release -p meshflow-nmf --example bench_dynamics -- [--hidden 512] [--latent 1000]
//!  [--points 2520] [--evals 40] [--solves 7] [--tol 1e-5] [--check 400] [--json]`
//!
//! The kernel is the default one or the one `MESHFLOW_DYNAMICS_KERNEL` names. `--check M`
//! (default 400, 0 = off) also measures its precision on the first M points of one evaluation
//! against the f64 reference (`reference_eval`): max abs error and max abs error relative to
//! the largest output.

use std::time::Instant;

use meshflow_nmf::kernel::{reference_eval, FusedDynamics, OdeFuncWeights};
use meshflow_nmf::ode::{solve, ErrorNorm, Method, VectorField};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// User + system CPU time of this process in ms (from /proc; 10 ms resolution). On a busy
/// machine CPU time per evaluation is steadier than wall time.
fn process_cpu_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the ")" of the command name: state is field 3, utime 14, stime 15.
    let after = stat.rsplit_once(')').map(|(_, rest)| rest).unwrap_or("");
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (ticks(11) + ticks(12)) * 10.0
}

fn main() {
    let mut hidden = 512usize;
    let mut latent = 1000usize;
    let mut points = 2520usize;
    let mut evals = 40usize;
    let mut solves = 7usize;
    let mut tol = 1e-5f64;
    let mut json = false;
    let mut check = 400usize;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < args.len() {
        let value = || args.get(i + 1).unwrap_or_else(|| panic!("{} needs a value", args[i])).clone();
        match args[i].as_str() {
            "--hidden" => hidden = value().parse().expect("--hidden"),
            "--latent" => latent = value().parse().expect("--latent"),
            "--points" => points = value().parse().expect("--points"),
            "--evals" => evals = value().parse().expect("--evals"),
            "--solves" => solves = value().parse().expect("--solves"),
            "--tol" => tol = value().parse().expect("--tol"),
            "--check" => check = value().parse().expect("--check"),
            "--json" => {
                json = true;
                i += 1;
                continue;
            }
            other => panic!("unknown argument {other}"),
        }
        i += 2;
    }

    let weights = OdeFuncWeights::random(hidden, latent, 0);
    let z: Vec<f32> = (0..latent).map(|j| ((j * 7919 % 1000) as f32 / 500.0 - 1.0) * 0.5).collect();
    let mut field = FusedDynamics::try_new(&weights, &z, points).unwrap_or_else(|e| {
        eprintln!("bench_dynamics: {e}");
        std::process::exit(2)
    });
    // Points on a unit sphere (golden spiral), as a template would be.
    let x: Vec<f32> = (0..points)
        .flat_map(|k| {
            let y = 1.0 - 2.0 * (k as f64 + 0.5) / points as f64;
            let r = (1.0 - y * y).sqrt();
            let phi = k as f64 * std::f64::consts::PI * (3.0 - 5f64.sqrt());
            [(r * phi.cos()) as f32, y as f32, (r * phi.sin()) as f32]
        })
        .collect();
    let mut out = vec![0.0f32; points * 3];
    for _ in 0..3 {
        field.eval(&x, &mut out);
    }
    let cpu0 = process_cpu_ms();
    let eval_ms = median(
        (0..evals)
            .map(|_| {
                let t = Instant::now();
                field.eval(&x, &mut out);
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    );
    let cpu_ms_per_eval = (process_cpu_ms() - cpu0) / evals as f64;
    let gflops = weights.flops_per_eval(points) / (eval_ms * 1e-3) / 1e9;

    let method = Method::Dopri5 { rtol: tol, atol: tol, norm: ErrorNorm::official_diluted(&z) };
    let mut nfe = 0;
    let solve_ms = median(
        (0..solves)
            .map(|_| {
                let mut y = x.clone();
                let t = Instant::now();
                let stats = solve(&mut field, &mut y, 0.0, 0.2f32 as f64, &method).expect("solve");
                nfe = stats.nfe;
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    );
    // Precision of one evaluation on the first `check` points (the kernel ran on all of them).
    let check = check.min(points);
    let (max_abs_err, max_rel_err) = if check > 0 {
        field.eval(&x, &mut out);
        let reference = reference_eval(&weights, &z, &x[..check * 3]);
        let max_abs = out.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        let scale = reference.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        (max_abs as f64, (max_abs / scale) as f64)
    } else {
        (f64::NAN, f64::NAN)
    };
    let threads = rayon::current_num_threads();
    let kernel = field.kernel_name();
    let dim = field.dim();
    if json {
        println!(
            "{{\"hidden\":{hidden},\"latent\":{latent},\"points\":{points},\"threads\":{threads},\"kernel\":\"{kernel}\",\"eval_ms\":{eval_ms:.3},\"gflops\":{gflops:.1},\"cpu_ms_per_eval\":{cpu_ms_per_eval:.2},\"solve_ms\":{solve_ms:.2},\"solve_nfe\":{nfe},\"dim\":{dim},\"check_points\":{check},\"max_abs_err\":{},\"max_rel_err\":{}}}",
            json_number(max_abs_err),
            json_number(max_rel_err)
        );
    } else {
        println!("kernel {kernel}, {threads} threads, hidden {hidden}, N {points}");
        println!("one evaluation: {eval_ms:.3} ms median of {evals} ({gflops:.1} GFLOP/s); CPU time {cpu_ms_per_eval:.2} ms/eval");
        println!("dopri5 solve [0, 0.2], tol {tol:e}, official norm: {solve_ms:.2} ms median of {solves}, nfe {nfe}");
        if check > 0 {
            println!("precision on {check} points vs f64 reference: max abs error {max_abs_err:.2e}, relative to max output {max_rel_err:.2e}");
        }
    }
}

/// JSON has no NaN: an unmeasured value is `null`.
fn json_number(v: f64) -> String {
    if v.is_finite() { format!("{v:.3e}") } else { "null".into() }
}
