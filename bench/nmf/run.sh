#!/usr/bin/env bash
# NMF speed benchmark: our fused Rust engine against the official and an
# optimized PyTorch formulation, same machine, same seeded weights, same inputs, interleaved
# rounds; writes bench/nmf/RESULTS.md. Usage: bench/nmf/run.sh [ROUNDS]   (default 3)
#
# Needs the torch venv (.cache/venv-torch: torch, torchdiffeq, numpy). The checkpoint
# (.cache/bench/nmf_paper_random.pt, 32 MB, official torch.save format) is generated, not
# committed.
set -euo pipefail
cd "$(dirname "$0")/../.."
export CARGO_HOME="${CARGO_HOME:-$PWD/.cache/cargo}"
PY=${PY:-.cache/venv-torch/bin/python}
ROUNDS=${1:-3}
B=.cache/bench
RUNS=$B/runs-$(date -u +%Y%m%dT%H%M%S)
mkdir -p "$RUNS"

# SKIP_BUILD=1 uses the binaries already in target/release.
if [ -z "${SKIP_BUILD:-}" ]; then
  cargo build --release -q -p meshflow-nmf --example bench_dynamics
  cargo build --release -q -p meshflow-cli
fi
[ -f $B/nmf_paper_random.pt ] || $PY bench/nmf/bench_pytorch.py prepare > "$RUNS/prepare.json"

# The AMX path (split-bf16 tiles) runs beside the default f32 kernel where the CPU and OS allow it.
AMX=
if MESHFLOW_DYNAMICS_KERNEL=amx target/release/examples/bench_dynamics --hidden 64 --latent 8 --points 64 \
     --evals 1 --solves 1 --check 0 > /dev/null 2> "$RUNS/amx_probe.txt"; then
  AMX=1
fi

common=(--checkpoint $B/nmf_paper_random.pt --points $B/points.npy --template $B/template_ico4.obj)
# Appends the JSON line of a command, with its peak RSS, to $RUNS/$1.jsonl.
record() {
  local name=$1; shift
  local json rss
  json=$(/usr/bin/time -f "%M" -o "$RUNS/$name.rss" "$@" | tail -n 1)
  rss=$(tail -n 1 "$RUNS/$name.rss")
  echo "{\"run\": $json, \"peak_rss_kb\": $rss, \"load\": \"$(cut -d' ' -f1-3 /proc/loadavg)\"}" >> "$RUNS/$name.jsonl"
}

# The f32 rows name their kernel: the default is the AMX path where the CPU has it, then
# AVX-512, then AVX2 + FMA (this project's AMD EPYC), then the portable gemm path.
F32_KERNEL=portable
if grep -qw avx512f /proc/cpuinfo; then F32_KERNEL=avx512
elif grep -qw avx2 /proc/cpuinfo && grep -qw fma /proc/cpuinfo; then F32_KERNEL=avx2; fi

for round in $(seq 1 "$ROUNDS"); do
  echo "round $round/$ROUNDS (load $(cut -d' ' -f1 /proc/loadavg))" >&2
  MESHFLOW_DYNAMICS_KERNEL=$F32_KERNEL record rust_eval target/release/examples/bench_dynamics --json --evals 30 --solves 5
  record torch_eval $PY bench/nmf/bench_pytorch.py eval "${common[@]}" --repeats 30
  # One thread each: the kernels compared without thread-scheduling effects of a busy machine.
  RAYON_NUM_THREADS=1 MESHFLOW_DYNAMICS_KERNEL=$F32_KERNEL record rust_eval_1t target/release/examples/bench_dynamics --json --evals 30 --solves 3
  MESHFLOW_DYNAMICS_KERNEL=portable record rust_eval_portable target/release/examples/bench_dynamics --json --evals 30 --solves 3
  if [ -n "$AMX" ]; then
    MESHFLOW_DYNAMICS_KERNEL=amx record rust_eval_amx target/release/examples/bench_dynamics --json --evals 30 --solves 5
    MESHFLOW_DYNAMICS_KERNEL=amx-bf16x3 record rust_eval_amx_bf16x3 target/release/examples/bench_dynamics --json --evals 30 --solves 3
    RAYON_NUM_THREADS=1 MESHFLOW_DYNAMICS_KERNEL=amx record rust_eval_amx_1t target/release/examples/bench_dynamics --json --evals 30 --solves 3
  fi
  record torch_eval_1t $PY bench/nmf/bench_pytorch.py eval "${common[@]}" --repeats 30 --threads 1
  MESHFLOW_DYNAMICS_KERNEL=$F32_KERNEL record rust_full target/release/meshflow forward "${common[@]}" --out "$RUNS/rust_out.npy" --json
  # The whole process on the portable path too: what the fused kernel buys end to end.
  if [ "$F32_KERNEL" != portable ]; then
    MESHFLOW_DYNAMICS_KERNEL=portable record rust_full_portable target/release/meshflow forward "${common[@]}" --out "$RUNS/rust_out_portable.npy" --json
  fi
  if [ -n "$AMX" ]; then
    MESHFLOW_DYNAMICS_KERNEL=amx record rust_full_amx target/release/meshflow forward "${common[@]}" --out "$RUNS/rust_out_amx.npy" --json
  fi
  record torch_optimized $PY bench/nmf/bench_pytorch.py full "${common[@]}" --formulation optimized --repeats 1 --out "$RUNS/torch_optimized_out.npy"
  record torch_official $PY bench/nmf/bench_pytorch.py full "${common[@]}" --formulation official --repeats 1 --out "$RUNS/torch_official_out.npy"
done

lscpu | grep -E "Model name|^CPU\(s\)|L2 cache" > "$RUNS/machine.txt"
# The FMA peak needs the clock and the vector width: the nominal MHz and the CPU flags.
grep -m1 'cpu MHz' /proc/cpuinfo | tr -s ' \t' ' ' > "$RUNS/clock.txt"
grep -m1 '^flags' /proc/cpuinfo > "$RUNS/flags.txt"
echo "F32_KERNEL=$F32_KERNEL" > "$RUNS/kernel.txt"
date -u "+%Y-%m-%d %H:%M UTC" > "$RUNS/date.txt"
# AVX-512 machines keep the file name of their results; others write RESULTS-<kernel>.md.
OUT=bench/nmf/RESULTS.md
[ "$F32_KERNEL" = avx512 ] || OUT=bench/nmf/RESULTS-$F32_KERNEL.md
$PY bench/nmf/summarize.py "$RUNS" > "$OUT"
cat "$OUT"
