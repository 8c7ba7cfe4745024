#!/usr/bin/env bash
# Convergence study of the per-shape fit (meshflow-nmf's `fit_converge` example): each named
# variant of FitOptions' convergence settings on each validation-split cloud, interleaved per
# cloud, with the same budget in steps (the runs are seeded and single-threaded, so they
# reproduce exactly whatever the machine's load). Two processes share the clouds.
# Writes bench/fit/results/converge-<stamp>.jsonl and prints the summary (converge_summary.py).
# Usage: [REFERENCE=variant] bench/fit/converge.sh [BUDGET] [VARIANTS] [CLOUD_IDS...]
# (a variant may carry its own budget, `mid2@43it`; REFERENCE is the one the others are
# paired with, `plain` by default).
set -euo pipefail
cd "$(dirname "$0")/../.."
BUDGET=${1:-20it}
VARIANTS=${2:-plain,lr1e-3,lr2e-3,lr1e-3-lap01,lr1e-3-edge,plateau2e-3,lr1e-3-lap10,lr1e-3-lap100,lr1e-3-edge1}
shift 2 || true
DATA=${DATA:-.cache/data}
IDS=("$@")
if [ ${#IDS[@]} -eq 0 ]; then
  # Genus-0 and open shapes of the validation split (never the test split).
  IDS=(proc-blob-0004 proc-superquadric-0001 proc-swept-0006 sh3d-scopia-medicoscopia-bottle2 sh3d-scopia-bowl
       sh3d-blendswap-cc-by-green-stool fg-733-733 proc-blob-0005 proc-superquadric-0012 proc-swept-0008)
fi
for id in "${IDS[@]}"; do grep -qx "$id" "$DATA/splits/val.txt" || { echo "$id is not in the validation split" >&2; exit 1; }; done
cargo build --release --locked -p meshflow-nmf --example fit_converge
mkdir -p bench/fit/results
stamp=$(date -u +%Y%m%dT%H%MZ)
out="bench/fit/results/converge-$stamp.jsonl"
{ date -u; grep -m1 'model name' /proc/cpuinfo; uptime; } > "bench/fit/results/converge-$stamp.machine"
half=$(( (${#IDS[@]} + 1) / 2 ))
run() { RAYON_NUM_THREADS=1 target/release/examples/fit_converge models/nmf-small.safetensors "$BUDGET" "$VARIANTS" "${@/#/$DATA/points/}"; }
paths() { for id in "$@"; do echo "$id.npy"; done; }
run $(paths "${IDS[@]:0:$half}") > "$out.a" &
run $(paths "${IDS[@]:$half}") > "$out.b" &
wait
cat "$out.a" "$out.b" > "$out" && rm "$out.a" "$out.b"
uptime >> "bench/fit/results/converge-$stamp.machine"
python3 bench/fit/converge_summary.py --reference "${REFERENCE:-plain}" "$out"
