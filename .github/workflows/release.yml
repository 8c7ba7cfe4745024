# Release: the four extension zips, cross-built on Linux exactly as `make release` builds them
# on the project's own machine, then installed and tested on real machines of each platform,
# where the project's machine can only check them structurally (docs/platforms.md).
#
# Run it from the Actions tab (workflow_dispatch) or by pushing a tag v*. The zips are the
# `zips` artifact of the run; a tag also attaches them to the GitHub release.
name: release

on:
  workflow_dispatch:
  push:
    tags: ["v*"]

permissions:
  contents: write

jobs:
  cross:
    name: make release (cross-build the four zips on Linux)
    runs-on: ubuntu-24.04
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with: { python-version: "3.11" }
      - uses: dtolnay/rust-toolchain@stable
      - uses: Swatinem/rust-cache@v2
      - run: make release
      - uses: actions/upload-artifact@v4
        with:
          name: zips
          path: |
            dist/meshflow-*.zip
            target/wheels-release/*/*.whl

  test:
    # Each platform installs the zip that `make release` cross-built for it into a clean
    # Blender profile (tests/conftest.py) and runs the whole Python/Blender suite against it,
    # after the Rust suite built natively there.
    needs: cross
    name: test ${{ matrix.platform }} (${{ matrix.os }}${{ matrix.container && format(', {0}', matrix.container) || '' }})
    strategy:
      fail-fast: false
      matrix:
        include:
          - { os: ubuntu-24.04, platform: linux_x64, bpy: "5.0.1" }
          # glibc 2.28, the oldest Linux the manylinux_2_28 wheel promises.
          - { os: ubuntu-24.04, platform: linux_x64, bpy: "5.0.1", container: "rockylinux:8" }
          - { os: windows-2022, platform: windows_x64, bpy: "5.0.1" }
          - { os: macos-14, platform: macos_arm64, bpy: "5.0.1" }
          # Blender 5 runs on Apple silicon only; Intel Macs run Blender 4.2 LTS, the
          # add-on's blender_version_min. macos-15-intel is GitHub's last Intel image
          # (macos-13 was retired in December 2025).
          - { os: macos-15-intel, platform: macos_x64, bpy: "4.2.0" }
    runs-on: ${{ matrix.os }}
    container: ${{ matrix.container }}
    defaults:
      run: { shell: bash }
    steps:
      - if: matrix.container == 'rockylinux:8'
        run: dnf install -y python3.11 gcc git make && ln -sf /usr/bin/python3.11 /usr/local/bin/python3
      - uses: actions/checkout@v4
      - if: matrix.container == ''
        uses: actions/setup-python@v5
        with: { python-version: "3.11" }
      - uses: dtolnay/rust-toolchain@stable
      - uses: actions/download-artifact@v4
        with: { name: zips }
      - name: venv with the platform's bpy
        run: |
          python3 -m venv .venv || python -m venv .venv
          PY=$(ls .venv/bin/python .venv/Scripts/python.exe 2>/dev/null | head -1)
          "$PY" -m pip install -q --upgrade pip
          "$PY" -m pip install -q "bpy==${{ matrix.bpy }}" "numpy>=1.26,<3" "pytest>=8"
          echo "PY=$PY" >> "$GITHUB_ENV"
      - run: cargo build --release --locked && cargo test --release --locked
      - name: Python and Blender tests from the cross-built zip
        run: |
          EXE=$([ "$RUNNER_OS" = Windows ] && echo .exe || true)
          MESHFLOW_ADDON_ZIP="$PWD/dist/meshflow-0.1.0-${{ matrix.platform }}.zip" \
          MESHFLOW_CLI="$PWD/target/release/meshflow$EXE" "$PY" -m pytest -q tests

  arm64-linux:
    # The Rust suites natively on an ARM CPU (the project's machine runs them for aarch64 only
    # under qemu-user): the non-x86 code paths (the BVH's scalar leaf tests, the dynamics on
    # the gemm crate's NEON kernels) on real hardware. No zip is made for Linux arm64 (the four
    # zips are listed in docs/platforms.md); this job tests the code, not an artefact.
    name: cargo test (aarch64 Linux, native)
    runs-on: ubuntu-24.04-arm
    steps:
      - uses: actions/checkout@v4
      - uses: dtolnay/rust-toolchain@stable
      - uses: Swatinem/rust-cache@v2
      - run: cargo build --release --locked && cargo test --release --locked

  publish:
    needs: test
    if: startsWith(github.ref, 'refs/tags/v')
    runs-on: ubuntu-24.04
    steps:
      - uses: actions/download-artifact@v4
        with: { name: zips }
      - uses: softprops/action-gh-release@v2
        with: { files: "dist/meshflow-*.zip" }
