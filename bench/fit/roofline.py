"""Roofline of one fit step and of one training sample (bench/fit/RESULTS.md, "Roofline").

Counts the floating-point operations of the step from the network's shapes (an FMA is 2
FLOPs), part by part, and divides by this CPU's measured single-core rates (the
`fma_peak` example of meshflow-nmf: the FMA peak, and the `gemm` crate at the step's
642 × 128 × 128 shape) to give the least time a step can take on one core at today's
settings. Usage:

    python3 bench/fit/roofline.py FMA_PEAK_JSON [--level 3] [--points 2048] [--samples 2048]
        [--rk-steps 2] [--stages 4] [--sizes small,paper]

FMA_PEAK_JSON is a file of `fma_peak` output lines (the median of its lines is used).

What is counted, per row (template vertex) and dynamics evaluation, with H = hidden:
- forward (dynamics_grad::forward): l1 3→H, the condition product, l2 and l3 H→H with
  bias, ReLU and residual, l4 H→3 and tanh: 2·(3H + 2H² + 3H) multiply-adds' FLOPs plus
  about 8H elementwise;
- VJP (dynamics_grad::backward): for each of l2, l3 both ∂input = g·W and ∂W = gᵀ·x (2·2H²
  each), for l1 and l4 their width-3 products (2·2·3H each) and ~10H elementwise;
- the RK stage combinations (a few FLOPs per coordinate, counted);
- the loss: area-weighted sampling (~30 FLOPs per sample), the KD-tree Chamfer in both
  directions (not FLOP-bound: each query visits a few leaves; counted as 3 coordinates × 3
  FLOPs × ~32 candidates per query, an estimate), its gradient scattered to the vertices;
- Adam: ~10 FLOPs per fitted parameter (memory-bound in practice).
The dynamics products are ≥ 97% of the total, which is why the bound is set by them.
A training sample adds the encoder (PointNet 1×1 convolutions over the input points,
forward and backward: ∂W for every layer, ∂input for every layer but the first) and the
cond/InstanceNorm MLP gradients.
"""
import argparse
import json
import statistics

SIZES = {
    # models/nmf-small.json and NmfConfig::paper() (native/nmf/src/network/config.rs).
    "small": dict(hidden=128, latent=256, conv=[64, 64, 128, 256], fc=[128, 128], norm_hidden=64),
    "paper": dict(hidden=512, latent=1000, conv=[128, 128, 256, 1000], fc=[256, 128], norm_hidden=256),
}


def vertices(level):
    return 10 * 4 ** level + 2


def fitted_parameters(s):
    h, z, nh = s["hidden"], s["latent"], s["norm_hidden"]
    dynamics = (3 * h + h) + 2 * (h * h + h) + (3 * h + 3) + (z * h + h)
    norm = (z * nh + nh) + (nh * 3 + 3)
    return 6 * dynamics + 4 * norm


def step_flops(s, level, points, samples, rk_steps, stages):
    h = s["hidden"]
    n = vertices(level)
    evals = 6 * rk_steps * stages
    forward_row = 2 * (3 * h + 2 * h * h + 3 * h) + 8 * h
    vjp_row = 2 * 2 * (2 * h * h) + 2 * 2 * (2 * 3 * h) + 10 * h
    combos = 6 * rk_steps * n * 3 * (2 * stages + 2 * stages)  # stage states + the final sum, forward and back
    parts = {
        "dynamics forward": evals * n * forward_row,
        "dynamics VJP": evals * n * vjp_row,
        "RK stage sums": combos,
        "sampling": 2 * samples * 30 * 2,
        "Chamfer (KD-tree, est.)": (n + 2 * samples + 3 * points) * 2 * 32 * 9,
        "Adam": 10 * fitted_parameters(s),
    }
    return parts


def encoder_flops(s, points):
    widths = [3] + s["conv"]
    fwd = sum(2 * points * a * b for a, b in zip(widths, widths[1:]))
    # Backward: ∂W for every layer, ∂input for all but the first.
    bwd = fwd + sum(2 * points * a * b for a, b in list(zip(widths, widths[1:]))[1:])
    head = [s["conv"][-1]] + s["fc"] + [s["latent"]]
    fc = 3 * sum(2 * a * b for a, b in zip(head, head[1:]))
    return fwd + bwd + fc


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("peak_json")
    ap.add_argument("--level", type=int, default=3)
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--samples", type=int, default=2048)
    ap.add_argument("--rk-steps", type=int, default=2)
    ap.add_argument("--stages", type=int, default=4)
    ap.add_argument("--sizes", default="small,paper")
    a = ap.parse_args()
    lines = [json.loads(l) for l in open(a.peak_json) if l.strip().startswith("{")]
    peak = statistics.median(l["fma_peak_gflops"] for l in lines) * 1e9
    gemm = statistics.median(l["gemm_gflops"] for l in lines) * 1e9
    print(f"FMA peak {peak / 1e9:.1f} GFLOP/s per core, gemm at 642x128x128 {gemm / 1e9:.1f} GFLOP/s "
          f"(medians of {len(lines)} runs)\n")
    for name in a.sizes.split(","):
        s = SIZES[name]
        parts = step_flops(s, a.level, a.points, a.samples, a.rk_steps, a.stages)
        total = sum(parts.values())
        print(f"## {name} (hidden {s['hidden']}), level {a.level} ({vertices(a.level)} vertices), "
              f"{a.rk_steps} steps x {a.stages} stages per solve\n")
        print("| part | GFLOP | share |\n|---|---:|---:|")
        for k, v in parts.items():
            print(f"| {k} | {v / 1e9:.4f} | {100 * v / total:.1f}% |")
        print(f"| **fit step** | **{total / 1e9:.3f}** | |")
        enc = encoder_flops(s, a.points)
        sample = total + enc
        print(f"| encoder fwd+bwd (training only) | {enc / 1e9:.4f} | |")
        print(f"| **training sample** | **{sample / 1e9:.3f}** | |\n")
        print(f"- fit step at the FMA peak: {1e3 * total / peak:.1f} ms; at the gemm rate: {1e3 * total / gemm:.1f} ms")
        print(f"- training sample at the FMA peak: {1e3 * sample / peak:.1f} ms ({peak / sample:.2f} samples/s per core); "
              f"at the gemm rate: {1e3 * sample / gemm:.1f} ms ({gemm / sample:.2f} samples/s)\n")


if __name__ == "__main__":
    main()
