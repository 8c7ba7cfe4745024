#!/usr/bin/env bash
# Fit-step benchmark: the candle-autograd step, the fit engine on its portable path (the
# `gemm` crate), the fit engine on the CPU's fused path (AVX2 + FMA here), and the same step
# in PyTorch autograd (tools/parity/torch_fit_step.py, the same definition the parity fixture
# of the engine's gradients is written with), in interleaved rounds on the same cloud, weights,
# code, template and targets, at 1 and 2 threads. Prints the per-phase medians
# (summarize.py) and keeps the raw JSON lines in results/.
# Usage: bench/fit/run.sh [CLOUD] [ROUNDS] [STEPS_PER_ROUND]
set -euo pipefail
cd "$(dirname "$0")/../.."
CLOUD=${1:-blend-scenes/samples/vase.ply}
ROUNDS=${2:-3}
STEPS=${3:-3}
PY=${PY:-.cache/venv-torch/bin/python}
MODEL=models/nmf-small.safetensors
[ -n "${SKIP_BUILD:-}" ] || cargo build --release --locked -p meshflow-nmf --example fit_step
mkdir -p bench/fit/results .cache/bench
stamp=$(date -u +%Y%m%dT%H%MZ)
out=bench/fit/results/$stamp.jsonl
FIXTURE=.cache/bench/fit-fixture-$stamp
# What the steps consume, for the PyTorch side: the same code, template and targets.
target/release/examples/fit_step --fixture "$FIXTURE" "$MODEL" "$CLOUD" "$STEPS"
{ date -u; grep -m1 'model name' /proc/cpuinfo; grep -m1 'cpu MHz' /proc/cpuinfo; uptime; } > "bench/fit/results/$stamp.machine"
step() { target/release/examples/fit_step "$MODEL" "$CLOUD" 1 "$STEPS" "$1"; }
for round in $(seq 0 $((ROUNDS - 1))); do
  for threads in 1 2; do
    export RAYON_NUM_THREADS=$threads
    step autograd | sed "s/\"round\":0/\"round\":$round/" | tee -a "$out"
    MESHFLOW_DYNAMICS_KERNEL=portable step engine \
      | sed "s/\"round\":0/\"round\":$round/; s/\"backend\":\"engine\"/\"backend\":\"engine-portable\"/" | tee -a "$out"
    step engine | sed "s/\"round\":0/\"round\":$round/" | tee -a "$out"
    $PY tools/parity/torch_fit_step.py "$MODEL" "$FIXTURE" --steps "$STEPS" --threads "$threads" --round "$round" | tee -a "$out"
  done
  uptime >> "bench/fit/results/$stamp.machine"
done
python3 bench/fit/summarize.py "$out"
