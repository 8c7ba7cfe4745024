"""Builds the extension zips, one per platform, with Blender's own extension CLI.

    python tools/release/package_addon.py --out dist WHEEL...

The add-on is staged in target/addon-stage (the tracked addon/ is never edited): the add-on's
files, the shipped models with their card and attributions, and the given wheels in
`wheels/`. The staged manifest's `platforms` and `wheels` lines are rewritten to exactly those
wheels and the Blender platforms they serve (`manylinux_2_28_x86_64` -> `linux-x64`,
`win_amd64` -> `windows-x64`, `macosx_11_0_arm64` -> `macos-arm64`, `macosx_10_12_x86_64`
-> `macos-x64`). Then `extension build --split-platforms` writes one zip per platform, each
holding only its own wheel and a manifest whose generated `[build.generated]` table names
that platform and wheel, and `extension validate` checks every zip.

Blender's CLI is the one inside the PyPI `bpy` module of the running interpreter
(`bpy/<version>/scripts/addons_core/bl_pkg/cli/blender_ext.py`), so no Blender binary is
needed. Plain Python and the standard library: it runs the same on Linux, macOS and Windows.
"""
from __future__ import annotations

import argparse
import glob
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STAGE = os.path.join(ROOT, "target", "addon-stage")
# Order of the platforms in the staged manifest (and so of the zips).
PLATFORM_ORDER = ["linux-x64", "linux-arm64", "windows-x64", "windows-arm64", "macos-arm64", "macos-x64"]
MODEL_PATTERNS = ["*.safetensors", "*.json", "MODEL_CARD.md", "ATTRIBUTION.md"]
# Blender's extension platform rules allow 30 MB and more, but the project keeps each zip under this.
MAX_ZIP_BYTES = 30 * 1000 * 1000


def blender_ext_cli() -> str:
    """Path of Blender's extension CLI inside the installed `bpy` module (not imported)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        sys.exit("package_addon: the `bpy` module is not installed in this Python (make venv)")
    found = sorted(glob.glob(os.path.join(spec.submodule_search_locations[0], "*", "scripts",
                                          "addons_core", "bl_pkg", "cli", "blender_ext.py")))
    if not found:
        sys.exit("package_addon: bpy has no bl_pkg/cli/blender_ext.py")
    return found[-1]


def blender_platform(wheel: str) -> str:
    """The Blender platform (`linux-x64`, ...) of a wheel file name, by Blender's own rule."""
    tag = os.path.basename(wheel)[:-len(".whl")].split("-")[-1]
    os_part = ("linux" if tag.startswith(("manylinux", "musllinux", "linux")) else
               "windows" if tag.startswith("win") else
               "macos" if tag.startswith("macosx") else None)
    machine = ("x64" if tag.endswith(("x86_64", "amd64")) else
               "arm64" if tag.endswith(("aarch64", "arm64")) else None)
    if os_part is None or machine is None:
        sys.exit(f"package_addon: cannot tell the platform of wheel {wheel}")
    return f"{os_part}-{machine}"


def toml_list(values: list[str]) -> str:
    return "[" + ", ".join(f'"{v}"' for v in values) + "]"


def stage(wheels: list[str]) -> list[str]:
    """Fills target/addon-stage; returns the platforms its manifest now lists."""
    shutil.rmtree(STAGE, ignore_errors=True)
    shutil.copytree(os.path.join(ROOT, "addon"), STAGE,
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "wheels", "models"))
    os.makedirs(os.path.join(STAGE, "wheels"))
    os.makedirs(os.path.join(STAGE, "models"))
    for pattern in MODEL_PATTERNS:
        for path in glob.glob(os.path.join(ROOT, "models", pattern)):
            shutil.copy2(path, os.path.join(STAGE, "models"))
    by_platform: dict[str, str] = {}
    for wheel in wheels:
        platform = blender_platform(wheel)
        if platform in by_platform:
            sys.exit(f"package_addon: two wheels for {platform}: {by_platform[platform]} and {wheel}")
        by_platform[platform] = wheel
        shutil.copy2(wheel, os.path.join(STAGE, "wheels"))
    platforms = [p for p in PLATFORM_ORDER if p in by_platform]
    manifest_path = os.path.join(STAGE, "blender_manifest.toml")
    with open(manifest_path, encoding="utf-8") as fh:
        text = fh.read()
    listed = [f"./wheels/{os.path.basename(by_platform[p])}" for p in platforms]
    for key, value in (("platforms", platforms), ("wheels", listed)):
        text, count = re.subn(rf"(?ms)^{key} = \[.*?\]", f"{key} = {toml_list(value)}", text)
        if count != 1:
            sys.exit(f"package_addon: addon/blender_manifest.toml must have one `{key} = [...]` line")
    with open(manifest_path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
    with open(manifest_path, "rb") as fh:
        tomllib.load(fh)  # still TOML
    return platforms


def host_platform() -> str:
    """This machine's Blender platform, by the rule of Blender's `platform_from_this_system`."""
    import platform
    system = {"darwin": "macos"}.get(platform.system().lower(), platform.system().lower())
    machine = platform.machine().lower()
    machine = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64"}.get(machine, machine)
    return f"{system}-{machine}"


def zip_path(out: str, manifest: dict, platform: str) -> str:
    """Where `extension build --split-platforms --output-dir out` writes a platform's zip."""
    return os.path.join(out, f"{manifest['id']}-{manifest['version']}-{platform.replace('-', '_')}.zip")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=os.path.join(ROOT, "dist"), help="folder for the zips")
    parser.add_argument("--print-host-zip", action="store_true",
                        help="print the path of this machine's zip in --out and exit")
    parser.add_argument("wheels", nargs="*", help="meshflow_native wheels, at most one per platform")
    args = parser.parse_args()
    if args.print_host_zip:
        with open(os.path.join(ROOT, "addon", "blender_manifest.toml"), "rb") as fh:
            print(zip_path(args.out, tomllib.load(fh), host_platform()))
        return 0
    if not args.wheels:
        parser.error("no wheels given")
    platforms = stage(args.wheels)
    with open(os.path.join(STAGE, "blender_manifest.toml"), "rb") as fh:
        manifest = tomllib.load(fh)
    os.makedirs(args.out, exist_ok=True)
    zips = [zip_path(args.out, manifest, p) for p in platforms]
    for path in zips:
        if os.path.exists(path):
            os.remove(path)
    cli = blender_ext_cli()
    subprocess.run([sys.executable, cli, "build", "--split-platforms",
                    "--source-dir", STAGE, "--output-dir", args.out], check=True)
    failed = False
    for path in zips:
        if not os.path.isfile(path):
            print(f"package_addon: Blender's build wrote no {path}", file=sys.stderr)
            failed = True
            continue
        subprocess.run([sys.executable, cli, "validate", path], check=True)
        size = os.path.getsize(path)
        if size >= MAX_ZIP_BYTES:
            print(f"package_addon: {path} is {size / 1e6:.1f} MB, over {MAX_ZIP_BYTES / 1e6:.0f} MB", file=sys.stderr)
            failed = True
        print(f"package_addon: {path} {size / 1e6:.1f} MB, {platforms[zips.index(path)]}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
