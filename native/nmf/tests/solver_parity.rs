//! Parity of the ODE solvers and the fused dynamics kernel with torchdiffeq.
//!
//! The fixture (`tests/fixtures/solver/solver_fixture.json`) is written by
//! `tools/parity/make_solver_fixture.py` from the official-style PyTorch dynamics and
//! torchdiffeq; this test needs no torch. Each case must reproduce torchdiffeq's output and
//! its exact number of function evaluations, accepted and rejected steps.

use meshflow_nmf::kernel::{FusedDynamics, OdeFuncWeights};
use meshflow_nmf::ode::{solve, ErrorNorm, Method};
use serde_json::Value;

fn fixture() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/solver/solver_fixture.json");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {path}: {e}"));
    serde_json::from_str(&text).expect("fixture is valid JSON")
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number") as f32).collect()
}

fn weights(net: &Value, hidden: usize, latent: usize) -> OdeFuncWeights {
    let get = |key: &str| floats(&net[key]);
    OdeFuncWeights {
        hidden,
        latent,
        l1_w: get("l1.weight"),
        l1_b: get("l1.bias"),
        cond_w: get("cond.weight"),
        cond_b: get("cond.bias"),
        l2_w: get("l2.weight"),
        l2_b: get("l2.bias"),
        l3_w: get("l3.weight"),
        l3_b: get("l3.bias"),
        l4_w: get("l4.weight"),
        l4_b: get("l4.bias"),
    }
}

#[test]
fn solvers_match_torchdiffeq() {
    let fx = fixture();
    let hidden = fx["hidden"].as_u64().unwrap() as usize;
    let latent = fx["latent"].as_u64().unwrap() as usize;
    let points = fx["points"].as_u64().unwrap() as usize;
    let z = floats(&fx["z"]);
    let x0 = floats(&fx["x0"]);
    let mut failures = Vec::new();
    let cases = fx["cases"].as_array().unwrap();
    assert!(cases.len() >= 10);
    let mut total_rejected = 0;
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let w = weights(&fx["networks"][case["network"].as_str().unwrap()], hidden, latent);
        let mut field = FusedDynamics::new(&w, &z, points);
        let method = match case["method"].as_str().unwrap() {
            "dopri5" => {
                let (rtol, atol) = (case["rtol"].as_f64().unwrap(), case["atol"].as_f64().unwrap());
                let norm = match case["norm"].as_str().unwrap() {
                    "official" => ErrorNorm::official_diluted(&z),
                    _ => ErrorNorm::State,
                };
                Method::Dopri5 { rtol, atol, norm }
            }
            "rk4" => Method::Rk4 { steps: case["steps"].as_u64().unwrap() as usize },
            other => panic!("unknown method {other}"),
        };
        let mut y = x0.clone();
        let (t0, t1) = (case["t0"].as_f64().unwrap(), case["t1"].as_f64().unwrap());
        let stats = solve(&mut field, &mut y, t0, t1, &method).unwrap_or_else(|e| panic!("{name}: {e}"));
        let expected = floats(&case["output"]);
        let max_err = y.iter().zip(&expected).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        let counts = |key: &str| case[key].as_u64().unwrap() as usize;
        let (nfe, accepted, rejected) = (counts("nfe"), counts("accepted"), counts("rejected"));
        total_rejected += rejected;
        eprintln!(
            "{name}: max abs err {max_err:.2e}, nfe {} (torch {nfe}), accepted {} ({accepted}), rejected {} ({rejected})",
            stats.nfe, stats.accepted, stats.rejected
        );
        // The long, sharp runs amplify last-bit differences of the network over many steps:
        // measured 4.5e-5 with the f32 kernel and 2.3e-4 with the default AMX bf16x6 kernel,
        // whose single evaluations are as close to f64 as the f32 kernel's (3.5e-7 vs 4.4e-7
        // relative), so the difference is rounding order, not precision. The step counts
        // below stay exact; the paper-style [0, 0.2] solves keep the tight bound.
        let tol = if t1.abs() > 0.5 || t0.abs() > 0.5 { 5e-4 } else { 1e-5 };
        if max_err > tol || stats.nfe != nfe || stats.accepted != accepted || stats.rejected != rejected {
            failures.push(format!("{name}: err {max_err:e} (tol {tol:e}), stats {stats:?} vs nfe {nfe} acc {accepted} rej {rejected}"));
        }
    }
    assert!(total_rejected > 0, "the fixture should exercise rejected steps");
    assert!(failures.is_empty(), "mismatches:\n{}", failures.join("\n"));
}
