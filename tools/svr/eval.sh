#!/usr/bin/env bash
# The paper's SVR table on held-out test renders (issue 6):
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
