#!/usr/bin/env bash
# Training speed benchmark: samples (shapes) per second of `meshflow train` for each
# model size and gradient backend (engine: the fit engine's hand-written backward; autograd:
# candle over the batched graph), interleaved, same settings as the shipped run otherwise
# (2048 input points, 2048 surface samples, RK4 2 steps per solve, level-3 template).
# Prints one JSON line per (round, size, backend); copy the medians into RESULTS.md with the
# load average (the machine is shared).
#   bench/train/run.sh [STEPS] [THREADS] [SIZES] [BATCH] [ROUNDS]
set -eu
cd "$(dirname "$0")/../.."
STEPS="${1:-3}"
export RAYON_NUM_THREADS="${2:-1}"
SIZES="${3:-small paper}"
BATCH="${4:-8}"
ROUNDS="${5:-2}"
DATA="${DATA:-.cache/data}"
export GLIBC_TUNABLES="glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296:glibc.malloc.top_pad=268435456"
echo "# $(date -u +%FT%TZ) load: $(cut -d' ' -f1-3 /proc/loadavg) threads $RAYON_NUM_THREADS $(grep -m1 'model name' /proc/cpuinfo)"
for round in $(seq "$ROUNDS"); do
    for size in $SIZES; do
        for backend in engine autograd; do
            target/release/meshflow train --data "$DATA" --bench "$STEPS" --size "$size" --batch "$BATCH" --backend "$backend"
        done
    done
done
echo "# $(date -u +%FT%TZ) load: $(cut -d' ' -f1-3 /proc/loadavg)"
