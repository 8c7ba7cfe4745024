#!/usr/bin/env bash
# Training speed benchmark: samples (shapes) per second of `meshflow train` for each
# model size, same settings as the shipped run otherwise (batch 8, 2048 input points,
# 2048 surface samples, RK4 2 steps per solve, level-3 template). Prints one JSON line per
# size; copy the numbers into RESULTS.md with the load average (the machine is shared).
#   bench/train/run.sh [STEPS] [THREADS]
set -eu
cd "$(dirname "$0")/../.."
STEPS="${1:-3}"
export RAYON_NUM_THREADS="${2:-1}"
export GLIBC_TUNABLES="glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296:glibc.malloc.top_pad=268435456"
echo "# $(date -u +%FT%TZ) load: $(cut -d' ' -f1-3 /proc/loadavg) threads $RAYON_NUM_THREADS"
for size in tiny small medium; do
    target/release/meshflow train --data .cache/data --bench "$STEPS" --size "$size"
done
