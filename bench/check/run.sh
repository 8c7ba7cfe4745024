#!/usr/bin/env bash
# The checker benchmark: cross-check, then speed, in one run on this machine.
#   bash bench/check/run.sh            everything (about 10 minutes on 2 cores)
#   bash bench/check/run.sh crosscheck only the cross-check
#   bash bench/check/run.sh speed      only the speed run
# Logs and speed.json go to .cache/bench/; the tables are copied into RESULTS.md by hand.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
export CARGO_HOME="$ROOT/.cache/cargo"
export PIP_CACHE_DIR="$ROOT/.cache/pip"
BENCH_VENV="$ROOT/.cache/venv-bench"
BENCH_PY="$BENCH_VENV/bin/python"
OUT="$ROOT/.cache/bench"
what="${1:-all}"
mkdir -p "$OUT"

# The peers, pinned to the versions RESULTS.md was measured with.
if [ ! -f "$BENCH_VENV/.installed" ]; then
    python3 -m venv "$BENCH_VENV"
    "$BENCH_PY" -m pip install -q trimesh==5.2.5 open3d==0.20.0 pymeshlab==2025.7.post1 \
        numpy==2.4.6 scipy==1.17.1
    touch "$BENCH_VENV/.installed"
fi
# Open3D's wheel links libusb-1.0, which a slim Debian lacks.
if ! "$BENCH_PY" -c "import open3d" 2>/dev/null; then
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null
    else
        echo "run.sh: Open3D needs libusb-1.0-0 (apt-get install libusb-1.0-0)" >&2
        exit 1
    fi
fi
# Blender's peers run in the dev venv (bpy 5.0.1).
make -s venv
cargo build --release -p meshflow-cli
# Measure a copy: other builds in this tree may replace target/release/meshflow mid-run.
cp "${CARGO_TARGET_DIR:-target}/release/meshflow" "$OUT/meshflow"
export MESHFLOW="$OUT/meshflow"

if [ ! -f "$OUT/meshes/manifest.json" ] || [ bench/check/make_meshes.py -nt "$OUT/meshes/manifest.json" ]; then
    "$BENCH_PY" bench/check/make_meshes.py --out "$OUT/meshes"
fi

status=0
if [ "$what" = all ] || [ "$what" = crosscheck ]; then
    # A definitional disagreement fails the run, but the speed run still goes ahead.
    "$BENCH_PY" bench/check/crosscheck.py --details "$OUT/crosscheck-details.md" \
        | tee "$OUT/crosscheck.md" || status=$?
fi
if [ "$what" = all ] || [ "$what" = speed ]; then
    "$BENCH_PY" bench/check/speed.py | tee "$OUT/speed.md" || status=$?
fi
exit "$status"
