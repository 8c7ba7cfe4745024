#!/usr/bin/env bash
# Time per fit step of the cheaper step settings (bench/fit/RESULTS.md, "Fewer FLOPs per
# step"): the engine's step (meshflow-nmf's `fit_step` example) at each SCHEME:RK_STEPS:LEVEL,
# in interleaved rounds on the bundled vase, 1 thread. Prints per-settings medians of wall
# and CPU time (every step but the first of each round) and keeps the raw lines in results/.
# Usage: bench/fit/schemes.sh [ROUNDS] [STEPS_PER_ROUND] [SETTINGS...]
set -euo pipefail
cd "$(dirname "$0")/../.."
ROUNDS=${1:-3}
STEPS=${2:-3}
shift 2 || true
SETTINGS=("$@")
[ ${#SETTINGS[@]} -gt 0 ] || SETTINGS=(rk4:2:3 midpoint:2:3 euler:2:3 rk4:1:3 midpoint:1:3 euler:1:3 rk4:2:4 rk4:2:5)
CLOUD=blend-scenes/samples/vase.ply
MODEL=models/nmf-small.safetensors
[ -n "${SKIP_BUILD:-}" ] || cargo build --release --locked -p meshflow-nmf --example fit_step
mkdir -p bench/fit/results
stamp=$(date -u +%Y%m%dT%H%MZ)
out=bench/fit/results/schemes-$stamp.jsonl
{ date -u; grep -m1 'model name' /proc/cpuinfo; uptime; } > "bench/fit/results/schemes-$stamp.machine"
export RAYON_NUM_THREADS=1
for round in $(seq 0 $((ROUNDS - 1))); do
  for s in "${SETTINGS[@]}"; do
    target/release/examples/fit_step "$MODEL" "$CLOUD" 1 "$STEPS" engine "$s" | sed "s/\"round\":0/\"round\":$round/" >> "$out"
  done
  uptime >> "bench/fit/results/schemes-$stamp.machine"
done
python3 - "$out" <<'PY'
import collections, json, statistics as st, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
by = collections.defaultdict(list)
for r in rows:
    if r["step"] > 0:
        by[r["settings"]].append(r)
base = st.median(r["cpu"] for r in by["rk4:2:3"]) if "rk4:2:3" in by else None
print("| settings | steps | wall (ms) | cpu (ms) | cpu / rk4:2:3 |\n|---|---:|---:|---:|---:|")
for k, v in by.items():
    cpu = st.median(r["cpu"] for r in v)
    print(f"| {k} | {len(v)} | {1e3 * st.median(r['total'] for r in v):.1f} | {1e3 * cpu:.0f} | "
          f"{cpu / base if base else float('nan'):.3f} |")
PY
