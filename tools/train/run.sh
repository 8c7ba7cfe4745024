#!/usr/bin/env bash
# Start or resume the NMF training run in the background-safe way used for the shipped model:
#   nohup tools/train/run.sh [RUN_DIR] [extra `meshflow train` args] > /dev/null 2>&1 &
# Resumes from RUN_DIR's latest checkpoint (the `meshflow train` default), restarts after a
# crash (up to 20 times), and appends everything it prints to RUN_DIR/train.out.
# MESHFLOW_BIN picks the binary to copy (default target/release/meshflow); MESHFLOW_NICE the
# niceness (default 5). The MLP baseline: MESHFLOW_NICE=10 tools/train/run.sh .cache/train/mlp-small --arch mlp --steps 1500
# One candle thread by default: the machine's 2 cores are shared (override MESHFLOW_TRAIN_THREADS).
set -u
cd "$(dirname "$0")/../.."
RUN_DIR="${1:-.cache/train/nmf-small}"
shift || true
mkdir -p "$RUN_DIR"
# A private copy of the binary, so rebuilds of target/ do not change a running job.
BIN="${MESHFLOW_BIN:-target/release/meshflow}"
if [ ! -x "$RUN_DIR/meshflow" ] || [ "$BIN" -nt "$RUN_DIR/meshflow" ]; then
    cp "$BIN" "$RUN_DIR/meshflow.tmp" && mv "$RUN_DIR/meshflow.tmp" "$RUN_DIR/meshflow"
fi
export RAYON_NUM_THREADS="${MESHFLOW_TRAIN_THREADS:-1}"
# Keep freed tensor memory in the heap instead of unmapping it: candle allocates a fresh
# multi-MB buffer per op, and page faults on new mappings were a large share of a step.
export GLIBC_TUNABLES="glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296:glibc.malloc.top_pad=268435456"
echo $$ > "$RUN_DIR/run.pid"
for attempt in $(seq 1 20); do
    echo "=== $(date -u +%FT%TZ) attempt $attempt: $RUN_DIR/meshflow train --run-dir $RUN_DIR $*" >> "$RUN_DIR/train.out"
    started=$(date +%s)
    nice -n "${MESHFLOW_NICE:-5}" "$RUN_DIR/meshflow" train --run-dir "$RUN_DIR" "$@" >> "$RUN_DIR/train.out" 2>&1
    status=$?
    echo "=== $(date -u +%FT%TZ) exit $status" >> "$RUN_DIR/train.out"
    [ "$status" -eq 0 ] && break
    # A failure within a minute of starting (bad arguments, missing data) would repeat.
    [ $(( $(date +%s) - started )) -lt 60 ] && break
    sleep 30
done
rm -f "$RUN_DIR/run.pid"
