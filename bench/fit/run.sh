#!/usr/bin/env bash
# Fit-step benchmark: today's candle-autograd step vs the fit engine, interleaved rounds on
# the same cloud with the same seeds (meshflow-nmf's `fit_step` example), at 1 and 2 threads.
# Prints the per-phase medians (summarize.py) and keeps the raw JSON lines in results/.
# Usage: bench/fit/run.sh [CLOUD] [ROUNDS] [STEPS_PER_ROUND]
set -euo pipefail
cd "$(dirname "$0")/../.."
CLOUD=${1:-blend-scenes/samples/vase.ply}
ROUNDS=${2:-3}
STEPS=${3:-3}
cargo build --release --locked -p meshflow-nmf --example fit_step
mkdir -p bench/fit/results
stamp=$(date -u +%Y%m%dT%H%MZ)
{ date -u; grep -m1 'model name' /proc/cpuinfo; uptime; } > "bench/fit/results/$stamp.machine"
for threads in 1 2; do
  RAYON_NUM_THREADS=$threads target/release/examples/fit_step models/nmf-small.safetensors "$CLOUD" "$ROUNDS" "$STEPS" \
    | tee -a "bench/fit/results/$stamp.jsonl"
done
uptime >> "bench/fit/results/$stamp.machine"
python3 bench/fit/summarize.py "bench/fit/results/$stamp.jsonl"
