#!/usr/bin/env bash
# The issue-4 evaluation: every method on the test split, clean and noisy sparse inputs,
# then tools/eval/RESULTS.md (tools/eval/notes.md with the tables put in; copied into
# models/MODEL_CARD.md "Evaluation").
#
#   tools/eval/run.sh                 # everything that is not done yet (resumes per shape)
#   STAGES="nmf poisson" tools/eval/run.sh
#
# Stages: inputs nmf laplace mlp poisson fit tables. Results: .cache/eval/<clean|noisy>/<method>.jsonl
# (one line per shape; shapes already there are skipped, so an interrupted run resumes).
# Needs: target/release/meshflow (make build), the data set (make data), .cache/venv-bench
# (Open3D 0.20) and, for the MLP rows, .cache/models/mlp-small.safetensors
# (rebuild: see models/MODEL_CARD.md "MLP-deformation baseline").
set -eu
cd "$(dirname "$0")/../.."
MESHFLOW="${MESHFLOW:-target/release/meshflow}"
PY="${PY:-.cache/venv-bench/bin/python}"
ROOT="${EVAL_ROOT:-.cache/eval}"
STAGES="${STAGES:-inputs nmf laplace mlp poisson fit tables}"
MLP_MODEL="${MLP_MODEL:-.cache/models/mlp-small.safetensors}"
# The binary that runs `reconstruct --mode fit` (any meshflow build that has it).
FIT_MESHFLOW="${FIT_MESHFLOW:-$MESHFLOW}"
# Fitting budget per shape (`reconstruct --mode fit`), and the stratified subset it runs on:
# the first shape of each of the 26 test categories in split order (fitting all 255 shapes twice
# does not fit in a session on 2 shared cores).
FIT_ARGS="${FIT_ARGS:---model models/nmf-small.safetensors --time-budget 15}"
FIT_SUBSET="${FIT_SUBSET:---per-category 1 --total 26}"
# One thread per job: the machine's cores are shared.
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
NICE="nice -n ${EVAL_NICE:-10}"
has() { case " $STAGES " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }

mkdir -p "$ROOT/clean" "$ROOT/noisy"
if has inputs; then
    $NICE "$PY" tools/eval/eval.py noisy --out "$ROOT/inputs/noisy"
    # shellcheck disable=SC2086
    [ -f "$ROOT/fit_subset.txt" ] || $NICE "$PY" tools/eval/eval.py subset $FIT_SUBSET --out "$ROOT/fit_subset.txt"
fi
for cond in clean noisy; do
    inputs=()
    [ "$cond" = noisy ] && inputs=(--inputs "$ROOT/inputs/noisy")
    out="$ROOT/$cond"
    if has nmf; then
        $NICE "$MESHFLOW" eval --method nmf --label nmf "${inputs[@]}" --out "$out/nmf.jsonl" > /dev/null
    fi
    if has laplace; then
        $NICE "$MESHFLOW" eval --method nmf --smooth 3 --label nmf-laplace3 "${inputs[@]}" --out "$out/nmf-laplace3.jsonl" > /dev/null
    fi
    if has mlp; then
        if [ -f "$MLP_MODEL" ]; then
            $NICE "$MESHFLOW" eval --method mlp --model "$MLP_MODEL" --label mlp "${inputs[@]}" --out "$out/mlp.jsonl" > /dev/null
        else
            echo "run.sh: $MLP_MODEL missing; MLP rows skipped" >&2
        fi
    fi
    if has poisson; then
        # Depth 5 is the face budget of NMF on the whole test split (mean ≈ 4,500 faces); depth
        # 6 (≈ 4× that) is the depth the calibration on the first shapes suggested, kept as a row.
        for depth in 5 6; do
            name=poisson-d$depth
            $NICE "$PY" tools/eval/eval.py poisson --depth "$depth" "${inputs[@]}" --out "$out/$name-meshes"
            $NICE "$MESHFLOW" eval --method meshes --meshes "$out/$name-meshes" --times "$out/$name-meshes/times.json" \
                --label "$name" "${inputs[@]}" --out "$out/$name.jsonl" > /dev/null
        done
    fi
    if has fit; then
        if "$FIT_MESHFLOW" reconstruct --help 2>/dev/null | grep -q -- "--mode"; then
            # shellcheck disable=SC2086
            $NICE "$PY" tools/eval/eval.py fit --ids "$ROOT/fit_subset.txt" "${inputs[@]}" --meshflow "$FIT_MESHFLOW" \
                --out "$out/fit-meshes" -- $FIT_ARGS
            [ -f "$out/fit-meshes/times.json" ] && $NICE "$MESHFLOW" eval --method meshes --meshes "$out/fit-meshes" \
                --times "$out/fit-meshes/times.json" --ids "$ROOT/fit_subset.txt" --label nmf-fit "${inputs[@]}" --out "$out/nmf-fit.jsonl" > /dev/null
        else
            echo "run.sh: this meshflow has no \`reconstruct --mode fit\`; fitting rows skipped" >&2
        fi
    fi
done
if has tables; then
    "$PY" tools/eval/eval.py tables --root "$ROOT" --notes tools/eval/notes.md --out tools/eval/RESULTS.md > /dev/null
    echo "run.sh: wrote tools/eval/RESULTS.md" >&2
fi
