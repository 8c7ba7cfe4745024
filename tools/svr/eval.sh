#!/usr/bin/env bash
# The paper's SVR table on held-out test renders:
#   tools/svr/eval.sh [SVR_MODEL] [SHAPES]      (defaults: models/svr-small.safetensors, 64)
# For SHAPES test shapes spread evenly over the split (all: 255), each shape's fixed test
# render → `meshflow train-svr --predict-split` (the network's points) → `meshflow eval
# --method nmf --inputs` (the shipped point-cloud NMF, certified mesh, the paper's metrics
# against the ground truth), and the same shapes from their ground-truth points through the
# same NMF (what one view loses). Writes .cache/eval/svr/ and prints the table rows
# (tools/svr/table.py), which go in tools/svr/RESULTS.md and models/MODEL_CARD.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
MODEL="${1:-models/svr-small.safetensors}"
SHAPES="${2:-64}"
OUT=.cache/eval/svr
BIN=target/release/meshflow
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
rm -rf "$OUT" && mkdir -p "$OUT"
total=$(wc -l < .cache/data/splits/test.txt)
awk -v n="$SHAPES" -v t="$total" 'BEGIN { for (i = 0; i < n && i < t; i++) want[int(i * t / n) + 1] = 1 } want[NR]' \
    .cache/data/splits/test.txt > "$OUT/ids.txt"
nice -n 10 "$BIN" train-svr --predict-split test --model "$MODEL" --predict-out "$OUT/predicted"
nice -n 10 "$BIN" eval --method nmf --inputs "$OUT/predicted" --ids "$OUT/ids.txt" --label svr \
    --out "$OUT/svr.jsonl" > "$OUT/svr.log" 2>&1
nice -n 10 "$BIN" eval --method nmf --ids "$OUT/ids.txt" --label points \
    --out "$OUT/points.jsonl" > "$OUT/points.log" 2>&1
.cache/venv-torch/bin/python tools/svr/table.py "$OUT"
# The user path on the same renders: `meshflow image` (PNG decode, mask framing at
# --object-fill, network, NMF, certification), scored as meshes with its own wall time.
IMG="$OUT/image"
mkdir -p "$IMG/meshes"
echo "{" > "$IMG/times.json"
first=1
while read -r id; do
    start=$(date +%s.%N)
    nice -n 10 "$BIN" image ".cache/data/renders/$id/00.png" -o "$IMG/meshes/$id.obj" --object-fill "${OBJECT_FILL:-0.8}" > /dev/null 2>> "$IMG/errors.log" || true
    end=$(date +%s.%N)
    [ "$first" -eq 1 ] || echo "," >> "$IMG/times.json"
    first=0
    printf '"%s": %.4f' "$id" "$(echo "$end - $start" | bc)" >> "$IMG/times.json"
done < "$OUT/ids.txt"
echo "}" >> "$IMG/times.json"
nice -n 10 "$BIN" eval --method meshes --meshes "$IMG/meshes" --times "$IMG/times.json" --ids "$OUT/ids.txt" \
    --label image --out "$OUT/image.jsonl" > "$OUT/image.log" 2>&1
.cache/venv-torch/bin/python - "$OUT" <<'PY'
import json, sys
s = json.load(open(f"{sys.argv[1]}/image.summary.json"))["groups"]["all"]
# `--method meshes` does not certify; the column shows single closed shells (meshflow image certified them).
print(f"| the test render's PNG → `meshflow image` (object fill 0.8) | {s['shapes']} | {s['chamfer_x1e3']:.2f} | "
      f"{s['normal_consistency']:.3f} | {s['fscore']:.4f} | {s['nm_vertices_1e5']:.1f} | {s['nm_edges_1e5']:.1f} | "
      f"{s['nm_faces_percent']:.2f} | {s['self_intersection_percent']:.2f} | {s['single_closed_shell_percent']:.0f}* | {s['seconds']:.2f} |")
PY
