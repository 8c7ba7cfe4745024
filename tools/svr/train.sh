#!/usr/bin/env bash
# Start or resume the single-view training run the background-safe way:
#   nohup tools/svr/train.sh [RUN_DIR] [extra `meshflow train-svr` args] > /dev/null 2>&1 &
# Resumes RUN_DIR's latest checkpoint (the `meshflow train-svr` default), restarts after a
# crash (up to 20 times), appends everything it prints to RUN_DIR/train.out.
# One candle thread, niced: the machine's 2 cores are shared (override MESHFLOW_TRAIN_THREADS).
set -u
cd "$(dirname "$0")/../.."
RUN_DIR="${1:-.cache/train/svr-small}"
shift || true
mkdir -p "$RUN_DIR"
# A private copy of the binary, so rebuilds of target/ do not change a running job.
if [ ! -x "$RUN_DIR/meshflow" ] || [ target/release/meshflow -nt "$RUN_DIR/meshflow" ]; then
    cp target/release/meshflow "$RUN_DIR/meshflow.tmp" && mv "$RUN_DIR/meshflow.tmp" "$RUN_DIR/meshflow"
fi
export RAYON_NUM_THREADS="${MESHFLOW_TRAIN_THREADS:-1}"
# No malloc tunables that keep freed memory: the run stays at ~1.5 GB RSS (1.2 GB of it the
# packed renders while loading).
echo $$ > "$RUN_DIR/run.pid"
for attempt in $(seq 1 20); do
    echo "=== $(date -u +%FT%TZ) attempt $attempt: $RUN_DIR/meshflow train-svr --run-dir $RUN_DIR $*" >> "$RUN_DIR/train.out"
    started=$(date +%s)
    nice -n 10 "$RUN_DIR/meshflow" train-svr --run-dir "$RUN_DIR" "$@" >> "$RUN_DIR/train.out" 2>&1
    status=$?
    echo "=== $(date -u +%FT%TZ) exit $status" >> "$RUN_DIR/train.out"
    [ "$status" -eq 0 ] && break
    [ $(( $(date +%s) - started )) -lt 60 ] && break
    sleep 30
done
rm -f "$RUN_DIR/run.pid"
