#!/usr/bin/env bash
# The paper's evaluation: every method on the test split, clean and noisy sparse inputs,
# then tools/eval/RESULTS.md (tools/eval/notes.md with the tables put in; copied into
# models/MODEL_CARD.md "Evaluation").
#
#   tools/eval/run.sh                 # everything that is not done yet (resumes per shape)
#   STAGES="nmf poisson" tools/eval/run.sh
#
# Stages: inputs nmf laplace mlp poisson alpha-wrap surface fit save tables, and failure-pictures
# (not run by default: docs/images/eval-default-path-failures-<clean|noisy>.png, the judged shapes
# the surface stage got wrong or gave no output for, input beside output, from $ROOT's
# surface.jsonl and surface-meshes) (surface: the default path,
# `meshflow eval --method surface --faces 5000`, on the ids in $ROOT/<cond>-subset.txt when that file exists). Results: .cache/eval/<clean|noisy>/<method>.jsonl
# (one line per shape; shapes already there are skipped, so an interrupted run resumes).
# The committed copies of the per-shape results are in tools/eval/results/ (copy them back into
# .cache/eval/ to regenerate the tables without rerunning).
# Needs: target/release/meshflow (make build), the data set (make data), .cache/venv-bench
# (python3 -m venv .cache/venv-bench && .cache/venv-bench/bin/pip install open3d-cpu==0.20.0
# matplotlib; Open3D needs Debian's libusb-1.0-0 and libgomp1), for the alpha-wrap stage the CGAL
# driver (tools/eval/alpha_wrap/build.sh builds it into .cache/alpha-wrap/, installing Debian's
# libcgal-dev when missing) and, for the MLP rows, the baseline's weights (MLP_MODEL; rebuild: see
# models/MODEL_CARD.md "MLP-deformation baseline").
set -eu
cd "$(dirname "$0")/../.."
MESHFLOW="${MESHFLOW:-target/release/meshflow}"
PY="${PY:-.cache/venv-bench/bin/python}"
ROOT="${EVAL_ROOT:-.cache/eval}"
STAGES="${STAGES:-inputs nmf laplace mlp poisson alpha-wrap surface fit save tables}"
MLP_MODEL="${MLP_MODEL:-tools/eval/baselines/mlp-small.safetensors}"
# The binary that runs `reconstruct --mode fit` (any meshflow build that has it).
FIT_MESHFLOW="${FIT_MESHFLOW:-$MESHFLOW}"
# Fitting: an ITERATION budget per shape, so the result does not depend on the machine's load
# (or on the process being paused); the time budget is set out of reach. 40 steps are about 14 s
# of fitting (15 s for the whole fit process) on a free core (tools/eval/notes.md, "NMF fit"). All test shapes by default;
# FIT_SUBSET="--per-category 1 --total 26" fits only a stratified subset (first shape of each
# category, as the run of 2026-12-14 did). FIT_JOBS shapes are fitted at once (1 thread each).
FIT_ITERATIONS="${FIT_ITERATIONS:-40}"
FIT_ARGS="${FIT_ARGS:---model models/nmf-small.safetensors --iterations $FIT_ITERATIONS --time-budget 100000}"
FIT_SUBSET="${FIT_SUBSET:-}"
FIT_JOBS="${FIT_JOBS:-2}"
# One thread per job: the machine's cores are shared.
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
NICE="nice -n ${EVAL_NICE:-10}"
has() { case " $STAGES " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }

mkdir -p "$ROOT/clean" "$ROOT/noisy"
if has inputs; then
    $NICE "$PY" tools/eval/eval.py noisy --out "$ROOT/inputs/noisy"
    if [ -n "$FIT_SUBSET" ]; then
        # shellcheck disable=SC2086
        [ -f "$ROOT/fit_subset.txt" ] || $NICE "$PY" tools/eval/eval.py subset $FIT_SUBSET --out "$ROOT/fit_subset.txt"
    fi
fi
for cond in clean noisy; do
    inputs=()
    [ "$cond" = noisy ] && inputs=(--inputs "$ROOT/inputs/noisy")
    out="$ROOT/$cond"
    if has nmf; then
        mkdir -p "$out/nmf-meshes"
        $NICE "$MESHFLOW" eval --method nmf --label nmf "${inputs[@]}" --save-meshes "$out/nmf-meshes" \
            --out "$out/nmf.jsonl" > /dev/null
    fi
    if has laplace; then
        # The pretrained meshes saved by the nmf stage, smoothed (s/shape = NMF's + smoothing);
        # without them (an older nmf.jsonl), NMF is run again.
        if "$PY" tools/eval/eval.py laplace-inputs --jsonl "$out/nmf.jsonl" --meshes "$out/nmf-meshes"; then
            $NICE "$MESHFLOW" eval --method meshes --meshes "$out/nmf-meshes" --times "$out/nmf-meshes/times.json" \
                --smooth 3 --label nmf-laplace3 "${inputs[@]}" --out "$out/nmf-laplace3.jsonl" > /dev/null
        else
            $NICE "$MESHFLOW" eval --method nmf --smooth 3 --label nmf-laplace3 "${inputs[@]}" --out "$out/nmf-laplace3.jsonl" > /dev/null
        fi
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
        for depth in ${POISSON_DEPTHS:-5 6}; do
            name=poisson-d$depth
            # Open3D 0.20 now and then dies with a segmentation fault between shapes (not on a
            # given shape: the same shape then runs fine); the stage resumes, so try again.
            for try in 1 2 3; do
                $NICE "$PY" tools/eval/eval.py poisson --depth "$depth" "${inputs[@]}" --out "$out/$name-meshes" && break
                echo "run.sh: poisson exited with $? (try $try); resuming" >&2
            done
            $NICE "$MESHFLOW" eval --method meshes --meshes "$out/$name-meshes" --times "$out/$name-meshes/times.json" \
                --label "$name" "${inputs[@]}" --out "$out/$name.jsonl" > /dev/null
        done
    fi
    if has alpha-wrap; then
        # CGAL 3D Alpha Wrapping at one setting from the cloud's own spacing (alpha = 6 d,
        # offset = d / 2, d = mean distance to the 6 nearest neighbours; ALPHA_WRAP_ARGS changes it).
        [ -x .cache/alpha-wrap/alpha_wrap ] || bash tools/eval/alpha_wrap/build.sh
        # shellcheck disable=SC2086
        $NICE "$PY" tools/eval/eval.py alpha-wrap "${inputs[@]}" --out "$out/alpha-wrap-meshes" ${ALPHA_WRAP_ARGS:-}
        $NICE "$MESHFLOW" eval --method meshes --meshes "$out/alpha-wrap-meshes" --times "$out/alpha-wrap-meshes/times.json" \
            --label alpha-wrap "${inputs[@]}" --out "$out/alpha-wrap.jsonl" > /dev/null
    fi
    if has surface; then
        ids=()
        [ -f "$ROOT/$cond-subset.txt" ] && ids=(--ids "$ROOT/$cond-subset.txt")
        mkdir -p "$out/surface-meshes"
        # SURFACE_ARGS="--time-budget 60": a wall budget out of reach, so that on a loaded machine
        # the flow still runs its iterations (the default 8 s budget cuts it there).
        # shellcheck disable=SC2086
        $NICE "$MESHFLOW" eval --method surface --faces 5000 --label surface ${SURFACE_ARGS:-} "${ids[@]}" "${inputs[@]}" \
            --save-meshes "$out/surface-meshes" --out "$out/surface.jsonl" > /dev/null
    fi
    if has fit; then
        if "$FIT_MESHFLOW" reconstruct --help 2>/dev/null | grep -q -- "--mode"; then
            ids=()
            [ -n "$FIT_SUBSET" ] && ids=(--ids "$ROOT/fit_subset.txt")
            # FIT_JOBS workers share the folder (each shape is claimed by one of them).
            for _ in $(seq "$FIT_JOBS"); do
                # shellcheck disable=SC2086
                $NICE "$PY" tools/eval/eval.py fit "${ids[@]}" "${inputs[@]}" --meshflow "$FIT_MESHFLOW" \
                    --out "$out/fit-meshes" -- $FIT_ARGS &
            done
            wait
            "$PY" tools/eval/eval.py fit-index --out "$out/fit-meshes" > /dev/null
            [ -s "$out/fit-meshes/done.txt" ] && $NICE "$MESHFLOW" eval --method meshes --meshes "$out/fit-meshes" \
                --times "$out/fit-meshes/times.json" --ids "$out/fit-meshes/done.txt" --label nmf-fit "${inputs[@]}" \
                --out "$out/nmf-fit.jsonl" > /dev/null
        else
            echo "run.sh: this meshflow has no \`reconstruct --mode fit\`; fitting rows skipped" >&2
        fi
    fi
done
if has failure-pictures; then
    for cond in clean noisy; do
        inputs=()
        [ "$cond" = noisy ] && inputs=(--inputs "$ROOT/inputs/noisy")
        $NICE "$PY" tools/eval/render.py --out "docs/images/eval-default-path-failures-$cond.png" \
            --failures "$ROOT/$cond/surface.jsonl" "${inputs[@]}" \
            --method "default path=$ROOT/$cond/surface-meshes" --rows "default path=$ROOT/$cond/surface.jsonl"
    done
fi
# save: the per-shape results into tools/eval/results/ (committed; a file is replaced only by
# one with at least as many shapes). The tables are made from that folder, so they can be
# regenerated on a machine without .cache/eval.
RESULTS_DIR="${RESULTS_DIR:-tools/eval/results}"
if has save; then
    "$PY" tools/eval/eval.py save --root "$ROOT" --to "$RESULTS_DIR"
fi
if has tables; then
    "$PY" tools/eval/eval.py tables --root "$RESULTS_DIR" --notes tools/eval/notes.md --out tools/eval/RESULTS.md > /dev/null
    echo "run.sh: wrote tools/eval/RESULTS.md" >&2
fi
