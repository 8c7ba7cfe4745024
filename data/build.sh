#!/usr/bin/env bash
# Rebuild the training data set from nothing: `bash data/build.sh` (what `make data` runs).
# Makes the data venv once, then runs data/build_dataset.py, which caches every download and
# every shape under .cache/data/, so a second run takes seconds.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.cache/venv-data"
export PIP_CACHE_DIR="${PIP_CACHE_DIR:-$ROOT/.cache/pip}"
if [[ ! -f "$VENV/.installed" || "$ROOT/data/requirements.txt" -nt "$VENV/.installed" ]]; then
    python3 -m venv "$VENV"
    "$VENV/bin/python" -m pip install -q -r "$ROOT/data/requirements.txt"
    touch "$VENV/.installed"
fi
# One worker process, one BLAS thread, niced: the machine is shared with compilers.
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1
nice -n 10 "$VENV/bin/python" "$ROOT/data/build_dataset.py" --out "$ROOT/.cache/data" "$@"
# Single-view renders: 137x137 Workbench views of every shape under .cache/data/renders/,
# through the dev venv's bpy; shapes already rendered are skipped (~0.06 s per view).
BPY_PYTHON="$ROOT/.venv/bin/python"
if [[ ! -x "$BPY_PYTHON" ]]; then
    echo "data/build.sh: $BPY_PYTHON is missing (make the dev venv first: make venv); renders not built" >&2
    exit 1
fi
exec nice -n 10 "$BPY_PYTHON" "$ROOT/data/render_views.py" --data "$ROOT/.cache/data"
