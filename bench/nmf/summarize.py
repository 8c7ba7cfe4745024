"""Turns one bench/nmf/run.sh run directory into the RESULTS.md table (stdout)."""

import json
import os
import statistics
import sys

import numpy as np

run_dir = sys.argv[1]


def rows(name):
    with open(os.path.join(run_dir, name + ".jsonl")) as f:
        return [json.loads(line) for line in f if line.strip()]


def optional_rows(name):
    """Rows of a run that only exists on some machines (the AMX path), else []."""
    path = os.path.join(run_dir, name + ".jsonl")
    return rows(name) if os.path.exists(path) else []


def med(values):
    return statistics.median(values)


rust_eval, torch_eval = rows("rust_eval"), rows("torch_eval")
rust_eval_1t, torch_eval_1t = rows("rust_eval_1t"), rows("torch_eval_1t")
rust_eval_portable = rows("rust_eval_portable")
rust_full, opt, off = rows("rust_full"), rows("torch_optimized"), rows("torch_official")
rounds = len(rust_full)

ours_ms = med([r["run"]["forward_ms"] for r in rust_full])
ours_load_ms = med([r["run"]["load_ms"] for r in rust_full])
opt_ms = med([r["run"]["median_ms"] for r in opt])
off_ms = med([r["run"]["median_ms"] for r in off])
eval_ms = med([r["run"]["eval_ms"] for r in rust_eval])
eval_cpu = med([r["run"]["cpu_ms_per_eval"] for r in rust_eval])
gflop = 2 * 2520 * (3 * 512 + 2 * 512 * 512 + 3 * 512) / 1e9
torch_opt_eval = med([r["run"]["optimized_eval_ms"] for r in torch_eval])
torch_off_eval = med([r["run"]["official_eval_ms"] for r in torch_eval])
eval_1t = med([r["run"]["eval_ms"] for r in rust_eval_1t])
eval_portable = med([r["run"]["eval_ms"] for r in rust_eval_portable])
eval_portable_cpu = med([r["run"]["cpu_ms_per_eval"] for r in rust_eval_portable])
torch_opt_eval_1t = med([r["run"]["optimized_eval_ms"] for r in torch_eval_1t])
torch_opt_cpu = med([r["run"]["optimized_eval_cpu_ms"] for r in torch_eval])
torch_opt_cpu_1t = med([r["run"]["optimized_eval_cpu_ms"] for r in torch_eval_1t])
torch_off_cpu = med([r["run"]["official_eval_cpu_ms"] for r in torch_eval])
eval_1t_cpu = med([r["run"]["cpu_ms_per_eval"] for r in rust_eval_1t])
rust_solve = med([r["run"]["solve_ms"] for r in rust_eval])
torch_solve = med([r["run"]["optimized_solve_ms"] for r in torch_eval])
rust_eval_amx, rust_eval_amx3 = optional_rows("rust_eval_amx"), optional_rows("rust_eval_amx_bf16x3")
rust_eval_amx_1t, rust_full_amx = optional_rows("rust_eval_amx_1t"), optional_rows("rust_full_amx")
have_amx = bool(rust_full_amx and rust_eval_amx)
rust_full_portable = optional_rows("rust_full_portable")
loads = [r["load"].split()[0] for r in rust_full + rust_full_amx + rust_full_portable + opt + off]
kernel = rust_eval[-1]["run"]["kernel"]
KERNEL_LABEL = {
    "avx512": "f32 AVX-512 kernel",
    "avx2": "f32 AVX2 + FMA kernel",
    "portable": "portable path (`gemm` crate)",
}.get(kernel, kernel)


def read_optional(name):
    path = os.path.join(run_dir, name)
    return open(path).read().strip() if os.path.exists(path) else ""


# FMA peak of one core at the nominal clock: FMA pipes × f32 lanes × 2 FLOP per cycle. Two
# 256-bit FMA pipes on AVX2 CPUs (AMD Zen, Intel since Haswell), two 512-bit ones on the
# AVX-512 server parts this benchmark has run on. Boost clocks can exceed the nominal one.
flags = read_optional("flags.txt").split()
mhz = float(read_optional("clock.txt").split(":")[-1] or "nan") if read_optional("clock.txt") else float("nan")
lanes = 16 if "avx512f" in flags else 8 if "fma" in flags else 4
peak_core = 2 * lanes * 2 * mhz / 1e3
run_date = read_optional("date.txt")

out_rust = np.load(os.path.join(run_dir, "rust_out.npy"))
out_off = np.load(os.path.join(run_dir, "torch_official_out.npy"))
out_opt = np.load(os.path.join(run_dir, "torch_optimized_out.npy"))

with open(os.path.join(run_dir, "machine.txt")) as f:
    machine = " / ".join(" ".join(line.split()) for line in f)


def mb(rows_):
    return med([r["peak_rss_kb"] for r in rows_]) / 1024


def err(rows_):
    """Max precision error over the rounds of a bench_dynamics run (relative to max output)."""
    vals = [r["run"].get("max_rel_err") for r in rows_]
    vals = [v for v in vals if v is not None]
    return f"{max(vals):.1e}" if vals else "—"


def eval_row(label, rows_):
    e, c = med([r["run"]["eval_ms"] for r in rows_]), med([r["run"]["cpu_ms_per_eval"] for r in rows_])
    return f"| {label} | {e:.2f} | {gflop / e * 1e3:.0f} | {c:.2f} | {err(rows_)} |"


amx_full_rows = ""
amx_round_lines = ""
amx_eval_rows = ""
amx_note = ""
if have_amx:
    amx_ms = med([r["run"]["forward_ms"] for r in rust_full_amx])
    amx_load_ms = med([r["run"]["load_ms"] for r in rust_full_amx])
    amx_kernel = rust_eval_amx[-1]["run"]["kernel"]
    out_amx = np.load(os.path.join(run_dir, "rust_out_amx.npy"))
    amx_full_rows = (
        f"| **meshflow, AMX path** (`MESHFLOW_DYNAMICS_KERNEL=amx`: {amx_kernel}) | **{amx_ms:.0f}** "
        f"(+{amx_load_ms:.0f} checkpoint load) | {rust_full_amx[-1]['run']['nfe_total']} | {mb(rust_full_amx):.0f} | "
        f"**{amx_ms / opt_ms:.2f}×** / **{amx_ms / off_ms:.3f}×** |\n"
    )
    amx_round_lines = (
        f"\nAMX path: per-round times {[round(r['run']['forward_ms']) for r in rust_full_amx]}; same-round ratios "
        f"AMX / optimized {[round(a['run']['forward_ms'] / b['run']['median_ms'], 2) for a, b in zip(rust_full_amx, opt)]}, "
        f"AMX / official {[round(a['run']['forward_ms'] / b['run']['median_ms'], 3) for a, b in zip(rust_full_amx, off)]}."
    )
    amx_eval_rows = "\n".join(
        row
        for row in [
            eval_row(f"**meshflow AMX path** ({amx_kernel}: 6 bf16 tile products, f32-exact split), 2 threads", rust_eval_amx),
            eval_row("meshflow AMX bf16x3 (`amx-bf16x3`: 3 products, 16-bit split), 2 threads", rust_eval_amx3)
            if rust_eval_amx3
            else "",
            eval_row(f"meshflow AMX path ({amx_kernel}), 1 thread", rust_eval_amx_1t) if rust_eval_amx_1t else "",
        ]
        if row
    ) + "\n"
    amx_note = f"""
## The AMX path and its precision

On CPUs with AMX-BF16 whose OS grants the tile state (Linux `arch_prctl(ARCH_REQ_XCOMP_PERM)`,
checked once per process), `MESHFLOW_DYNAMICS_KERNEL=amx` runs the two 512×512 residual layers on
AMX tiles (`TDPBF16PS`, f32 accumulation); l1, l4 and the epilogue stay AVX-512 f32. Plain bf16
(8-bit mantissa) is too coarse for rtol 1e-5, so every f32 is split into bf16 parts:

- `amx` = **bf16x6**: `x = hi + mid + lo` is exact (24 bits), and the six products of order
  ≥ 2⁻¹⁶ (`hh + hm + mh + hl + mm + lh`) are kept; the dropped ones are ~2⁻²⁴, f32's own rounding.
- `amx-bf16x3`: `x ≈ hi + lo` (16 bits), products `hh + hl + lh` (relative error ~2⁻¹⁷ per product).

Weights are split and packed once per shape in VNNI tile order; activations are split once per
layer (the first residual layer's epilogue writes the second layer's split input directly).
"Max rel. error" is one evaluation on 400 points against the f64 reference (`reference_eval`),
as max |error| / max |output|. Full inference: max |AMX − f32 kernel| = {np.abs(out_amx - out_rust).max():.2e},
max |AMX − official PyTorch| = {np.abs(out_amx - out_off).max():.2e} (output magnitude {np.abs(out_off).max():.3f});
the step counts are identical ({rust_full_amx[-1]['run']['nfe_total']} vs {rust_full[-1]['run']['nfe_total']} evaluations).
bf16x6 is the default kernel where the CPU and OS allow AMX, then the f32 AVX-512 kernel, then
the portable `gemm` path (`native/nmf/src/kernel/mod.rs`, `Kernel::default_for_cpu`).
"""


portable_full_row = ""
if rust_full_portable:
    pf = med([r["run"]["forward_ms"] for r in rust_full_portable])
    portable_full_row = (
        f"| meshflow `meshflow forward`, portable path (`MESHFLOW_DYNAMICS_KERNEL=portable`) | {pf:.0f} | "
        f"{rust_full_portable[-1]['run']['nfe_total']} | {mb(rust_full_portable):.0f} | {ours_ms / pf:.2f}× (kernel vs portable) |\n"
    )

# Whole process (checkpoint load included) against PyTorch's whole `full` measurement.
whole = [(a["run"]["forward_ms"] + a["run"]["load_ms"]) / b["run"]["median_ms"] for a, b in zip(rust_full, opt)]

print(f"""# NMF inference speed: meshflow (Rust, fused kernel) vs PyTorch

{f"Run of {run_date}. " if run_date else ""}Generated by `bench/nmf/run.sh` ({rounds} interleaved rounds; medians). Machine: {machine}.
Load average (1 min) during the full-inference runs: {min(loads)}–{max(loads)} on 2 cores — the
machine is shared with other jobs, so absolute times are inflated and noisy; the ratios come from
interleaved runs under the same conditions.

Setup: paper-size network (encoder 128-128-256-1000, 3 deform blocks × 2 NODE blocks, hidden 512,
latent 1000, 4 instance norms; 8.0 M parameters), seeded random weights saved once in the official
checkpoint format and loaded by both sides; 2562 input points; level-4 icosphere template (2562
vertices); dopri5, rtol = atol = 1e-5, the official run's error norm (its diluted [x | z] norm; the
optimized PyTorch formulation reproduces it with a custom torchdiffeq norm); 2 threads
(`torch.set_num_threads(2)`, rayon's 2 workers).

## Full inference (6 NODE solves)

| | time (ms) | nfe | peak RSS (MB) | ours / this (AMX row: vs optimized / vs official) |
|---|---:|---:|---:|---:|
| **meshflow** `meshflow forward`, {KERNEL_LABEL} (`MESHFLOW_DYNAMICS_KERNEL={kernel}`) | **{ours_ms:.0f}** (+{ours_load_ms:.0f} checkpoint load) | {rust_full[-1]['run']['nfe_total']} | {mb(rust_full):.0f} | 1 |
{portable_full_row}| PyTorch optimized (cond once, 3-D state, odeint) | {opt_ms:.0f} | {opt[-1]['run']['nfe_total']} | {mb(opt):.0f} | **{ours_ms / opt_ms:.2f}×** (goal ≤ 0.8×) |
| PyTorch official (1003-dim state, odeint_adjoint) | {off_ms:.0f} | {off[-1]['run']['nfe_total']} | {mb(off):.0f} | **{ours_ms / off_ms:.3f}×** (goal ≤ 0.1×) |
{amx_full_rows}
Per-round times (ms): meshflow {[round(r['run']['forward_ms']) for r in rust_full]}, optimized
{[round(r['run']['median_ms']) for r in opt]}, official {[round(r['run']['median_ms']) for r in off]}.
Same-round ratios: ours / optimized {[round(a['run']['forward_ms'] / b['run']['median_ms'], 2) for a, b in zip(rust_full, opt)]},
ours / official {[round(a['run']['forward_ms'] / b['run']['median_ms'], 3) for a, b in zip(rust_full, off)]}.{amx_round_lines}
Peak RSS is of the whole process (Python + torch runtime on the PyTorch side).

Same weights, same result: max |meshflow − official| = {np.abs(out_rust - out_off).max():.2e},
max |meshflow − optimized| = {np.abs(out_rust - out_opt).max():.2e} (output magnitude
{np.abs(out_off).max():.3f}).

## One dynamics evaluation (N = 2520, hidden 512, {gflop:.2f} GFLOP)

| | wall (ms) | GFLOP/s (wall) | CPU time (ms, all threads) | max rel. error |
|---|---:|---:|---:|---:|
| **meshflow** fused kernel ({KERNEL_LABEL}), 2 threads | **{eval_ms:.2f}** | **{gflop / eval_ms * 1e3:.0f}** | {eval_cpu:.2f} → {2 * gflop / eval_cpu * 1e3:.0f} GFLOP/s if both cores were free | {err(rust_eval)} |
{amx_eval_rows}| meshflow portable path (`gemm` crate per block + epilogue pass), 2 threads | {eval_portable:.2f} | {gflop / eval_portable * 1e3:.0f} | {eval_portable_cpu:.2f} | {err(rust_eval_portable)} |
| PyTorch optimized (cond once), 2 threads | {torch_opt_eval:.2f} | {gflop / torch_opt_eval * 1e3:.0f} | {torch_opt_cpu:.2f} | |
| PyTorch official (cond on every point, 1003-dim input), 2 threads | {torch_off_eval:.2f} | — | {torch_off_cpu:.2f} | |
| meshflow {KERNEL_LABEL}, 1 thread | {eval_1t:.2f} | {gflop / eval_1t * 1e3:.0f} | {eval_1t_cpu:.2f} | |
| PyTorch optimized, 1 thread | {torch_opt_eval_1t:.2f} | {gflop / torch_opt_eval_1t * 1e3:.0f} | {torch_opt_cpu_1t:.2f} | |

Reading the table: per core, the fused kernel and PyTorch's sgemm are close (1 thread:
{eval_1t_cpu:.1f} vs {torch_opt_cpu_1t:.1f} ms of CPU per evaluation); the large 2-thread gap on this oversubscribed
machine is PyTorch's OpenMP threads waiting on each other ({torch_opt_cpu:.0f} ms of CPU per evaluation with 2
threads) while the kernel's rayon workers take tile blocks dynamically and spend the same CPU
time with 1 or 2 threads. The GFLOP/s goal assumes two free cores, which this machine did not
have during any run; the CPU-time column gives the estimate for that case.

FMA peak of this CPU at its nominal {mhz:.0f} MHz: {peak_core:.0f} GFLOP/s per core ({lanes} f32 lanes × 2
FMA pipes × 2 FLOP per cycle), {2 * peak_core:.0f} GFLOP/s for both cores. The fused kernel's CPU time per
evaluation is {gflop / eval_1t_cpu * 1e3:.0f} GFLOP per CPU-second at 1 thread ({gflop / eval_1t_cpu * 1e3 / peak_core * 100:.0f}% of one core's peak; the
portable path {gflop / eval_portable_cpu * 1e3:.0f} GFLOP per CPU-second of its 2-thread run, PyTorch {gflop / torch_opt_cpu_1t * 1e3:.0f} at 1 thread).
CPU times come from /proc (10 ms ticks), so they are coarse.

Whole process: `meshflow forward` including its checkpoint load, over PyTorch optimized's
`full` time, per round: {[round(x, 2) for x in whole]} (median {med(whole):.2f}×).

One dopri5 solve over [0, 0.2] (14 evaluations): meshflow {rust_solve:.0f} ms{f", AMX path {med([r['run']['solve_ms'] for r in rust_eval_amx]):.0f} ms" if have_amx else ""}, PyTorch optimized
{torch_solve:.0f} ms.
{amx_note}
How the kernel gets there: `s = tanh(cond(z))` is one vector per shape; rows are split into
tile-aligned blocks that one thread carries through all four layers in its L2; the two 512×512
layers run a 14×32 AVX-512 micro-kernel (28 accumulators in registers, full k) against weights
packed once per shape, or on AVX2-only CPUs a 6×16 AVX2 + FMA micro-kernel (12 accumulators)
against 16-column panels, with bias, ReLU and the residual add applied to the accumulators before
the store; l1 (with ⊙s) and l4 (with tanh) are vectorised passes over the block. Nothing is
allocated per evaluation. "CPU time per evaluation" is the process's CPU time divided by the
evaluations: on this oversubscribed machine it is the steadier measure of the kernel itself.

Solver parity with torchdiffeq (`native/nmf/tests/solver_parity.rs`, fixture from
`tools/parity/make_solver_fixture.py`): 17 cases (official [x | z] state and 3-D state, dopri5 at
1e-3 and 1e-5, a sharp field with rejected steps, backward in time, rk4) reproduce torchdiffeq's
nfe, accepted and rejected counts exactly, and its outputs to ≤ 5e-5 (≤ 4e-7 on the paper-style
[0, 0.2] solves; the long, sharp runs amplify last-bit differences of the network).

Memory stays bounded: the solver allocates its stage buffers once per solve and the kernel its
activation blocks once per shape (`ode::tests::memory_is_bounded_by_a_fixed_set_of_buffers`).
""")
