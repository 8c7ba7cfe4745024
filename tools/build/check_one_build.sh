#!/usr/bin/env bash
# Checks that the three ways this workspace is compiled share one build of the dependency
# tree: `cargo build --release` (the CLI), `cargo test --release` (adds dev-dependencies) and
# maturin's `cargo rustc --release -p meshflow-python` (the wheel), plus the targeted
# `cargo test -p meshflow-mesh` / `-p meshflow-nmf` runs. Cargo resolves features per
# invocation; a dependency that gets other features in one of them is compiled again, with
# everything above it. The pins in native/workspace-hack/Cargo.toml keep them equal.
#
# Reads cargo's unit graphs (no compilation; `--unit-graph` is unstable, hence
# RUSTC_BOOTSTRAP). Exit status 1 and the differing units when a pin is missing.
set -euo pipefail
cd "$(dirname "$0")/../.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
export RUSTC_BOOTSTRAP=1 PYO3_PYTHON=${PYO3_PYTHON:-$PWD/.venv/bin/python}
graph() { cargo "$@" --locked -Z unstable-options --unit-graph; }
graph build --release >"$tmp/build.json"
graph test --release --no-run >"$tmp/test.json"
graph rustc --release -p meshflow-python --lib >"$tmp/wheel.json"
graph test --release -p meshflow-mesh --no-run >"$tmp/test-mesh.json"
graph test --release -p meshflow-nmf --no-run >"$tmp/test-nmf.json"
python3 - "$tmp" <<'PY'
import json, sys
def units(name):
    out = {}
    for u in json.load(open(f"{sys.argv[1]}/{name}.json"))["units"]:
        package = u["pkg_id"].split("#")[-1]
        if package.startswith("meshflow") or "/" in package:
            continue  # the workspace's own crates
        key = (package, u["target"]["name"], u["mode"])
        out.setdefault(key, set()).add(tuple(u["features"]))
    return out
base = units("build")
bad = 0
for name in ["test", "wheel", "test-mesh", "test-nmf"]:
    other = units(name)
    shared = set(base) & set(other)
    differ = sorted(k for k in shared if base[k] != other[k])
    print(f"cargo build vs {name}: {len(shared)} shared dependency units, {len(differ)} with other features")
    for k in differ:
        print(f"  {k[0]} ({k[2]} {k[1]}): {sorted(base[k])} vs {sorted(other[k])}")
    bad += len(differ)
sys.exit(1 if bad else 0)
PY
