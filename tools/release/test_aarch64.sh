#!/usr/bin/env bash
# Builds the Rust crates for aarch64 Linux on this x86_64 machine and runs their unit tests
# under qemu-user, which exercises the non-x86 code paths (the BVH's scalar leaf tests, the
# portable dynamics kernel on the gemm crate's NEON micro-kernels, no AVX2/AVX-512/AMX code).
#
#   tools/release/test_aarch64.sh [--no-run] [CRATE...]    (default: meshflow-mesh meshflow-nmf)
#
# Needs Debian's gcc-aarch64-linux-gnu (the linker and the arm64 glibc in /usr/aarch64-linux-gnu)
# and qemu-user-static. The build goes to target/cross-aarch64/, apart from the native builds.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
no_run=()
if [[ ${1:-} == --no-run ]]; then no_run=(--no-run); shift; fi
crates=("$@")
[[ ${#crates[@]} -gt 0 ]] || crates=(meshflow-mesh meshflow-nmf)
for tool in aarch64-linux-gnu-gcc qemu-aarch64-static; do
    command -v "$tool" >/dev/null || { echo "test_aarch64: $tool is missing (apt-get install gcc-aarch64-linux-gnu qemu-user-static)" >&2; exit 1; }
done
export CARGO_TARGET_DIR=$root/target/cross-aarch64
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64-static -L /usr/aarch64-linux-gnu"
rustup target add aarch64-unknown-linux-gnu >/dev/null
cd "$root"
for crate in "${crates[@]}"; do
    cargo test --release --locked --target aarch64-unknown-linux-gnu -p "$crate" --lib "${no_run[@]}"
done
