#!/usr/bin/env bash
# Training throughput per core, in on-CPU time: samples per CPU-second of one training step
# (forward, loss, backward, Adam), for each model size, gradient path and integration
# scheme, in interleaved rounds. Runs the `train_bench` example of meshflow-nmf (its file
# says what each variant runs); every step's on-CPU time covers every thread of the process,
# so other jobs on a shared machine slow the wall clock but not this measure.
#   bench/train/speed.sh [ROUNDS] [STEPS] [SIZES] [VARIANTS]
# VARIANTS: comma list of VIA:BACKEND:SCHEME:STEPS_PER_SOLVE (default: the trainer's autograd
# and engine steps at RK4 x 2, and the engine step at RK4 x 2 and midpoint x 1).
# Batch 8 for small, 2 for paper (BATCH_small / BATCH_paper override). One JSON line per
# (round, size, variant) on stdout; summarise with bench/train/summarize.py.
set -eu
cd "$(dirname "$0")/../.."
ROUNDS="${1:-3}"
STEPS="${2:-2}"
SIZES="${3:-small paper}"
VARIANTS="${4:-trainer:autograd:rk4:2,trainer:engine:rk4:2,engine:engine:rk4:2,engine:engine:midpoint:1}"
DATA="${DATA:-.cache/data}"
BIN="${BIN:-target/release/examples/train_bench}"
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
export GLIBC_TUNABLES="glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296:glibc.malloc.top_pad=268435456"
echo "# $(date -u +%FT%TZ) load: $(cut -d' ' -f1-3 /proc/loadavg) threads $RAYON_NUM_THREADS $(grep -m1 'model name' /proc/cpuinfo)"
for round in $(seq "$ROUNDS"); do
    for size in $SIZES; do
        batch_var="BATCH_$size"
        batch="${!batch_var:-$([ "$size" = paper ] && echo 2 || echo 8)}"
        for variant in ${VARIANTS//,/ }; do
            IFS=: read -r via backend scheme k <<< "$variant"
            "$BIN" speed --data "$DATA" --size "$size" --via "$via" --backend "$backend" \
                --scheme "$scheme" --steps-per-solve "$k" --batch "$batch" --steps "$STEPS" \
                | sed "s/^{/{\"round\":$round,/"
        done
    done
done
echo "# $(date -u +%FT%TZ) load: $(cut -d' ' -f1-3 /proc/loadavg)"
