#!/bin/sh
# Runs fuzz targets for SECONDS (default 60) each, one after another, on one core.
# Usage (from native/fuzz): ./run_all.sh [SECONDS] [TARGET...]   (default: every target)
export CARGO_HOME="${CARGO_HOME:-$(cd ../.. && pwd)/.cache/cargo}"
seconds="${1:-60}"
[ $# -gt 0 ] && shift
targets="${*:-read_obj read_ply read_stl read_points_xyz read_npy mesh_ops check_mesh reconstruct_points decode_image}"
python3 make_seeds.py || exit 1
status=0
for target in $targets; do
    echo "== $target"
    cargo +nightly fuzz run --fuzz-dir . -O "$target" -- \
        -max_total_time="$seconds" -timeout=2 -rss_limit_mb=2048 -max_len=65536 -print_final_stats=1 \
        > "target/$target.log" 2>&1 || status=1
    grep -E "^(stat::|Done)|panicked|ERROR|SUMMARY|crash-|timeout-|oom-|^error" "target/$target.log"
done
exit $status
