"""Structural checks of the extension zips, for the platforms whose Blender cannot run here.

`make addon` leaves this machine's zip in dist/ and `make release` all four (Windows x64,
macOS arm64 and x64, Linux x64). For each zip that exists: Blender's own `extension validate`
accepts it, it is under 30 MB, its generated manifest names exactly its platform and the one
wheel it holds, and that wheel's native module is sound for the platform
(tools/release/binary_check.py: right format and CPU, exports PyInit_meshflow_native, links
only the platform's system libraries, glibc symbols within the manylinux tag). This machine's
zip must exist; the cross-built ones are skipped when `make release` has not run.
"""
import importlib.util
import os
import subprocess
import sys
import tomllib
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RELEASE = os.path.join(ROOT, "tools", "release")


def _load(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(RELEASE, f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


binary_check = _load("binary_check")
package_addon = _load("package_addon")

PLATFORMS = ["linux-x64", "windows-x64", "macos-arm64", "macos-x64"]


def _manifest():
    with open(os.path.join(ROOT, "addon", "blender_manifest.toml"), "rb") as fh:
        return tomllib.load(fh)


@pytest.mark.parametrize("platform", PLATFORMS)
def test_platform_zip_is_sound(platform):
    path = package_addon.zip_path(os.path.join(ROOT, "dist"), _manifest(), platform)
    if not os.path.isfile(path):
        if platform == package_addon.host_platform():
            pytest.fail(f"{path} is missing: `make addon` builds this machine's zip")
        pytest.skip(f"{os.path.basename(path)} not built (`make release` cross-builds it)")
    assert os.path.getsize(path) < package_addon.MAX_ZIP_BYTES
    subprocess.run([sys.executable, package_addon.blender_ext_cli(), "validate", path], check=True,
                   capture_output=True)
    with zipfile.ZipFile(path) as zf:
        generated = tomllib.loads(zf.read("blender_manifest.toml").decode())["build"]["generated"]
        wheels = [n for n in zf.namelist() if n.startswith("wheels/") and n.endswith(".whl")]
        assert generated["platforms"] == [platform]
        assert generated["wheels"] == [f"./{w}" for w in wheels] and len(wheels) == 1, (generated, wheels)
        assert package_addon.blender_platform(wheels[0]) == platform
        extracted = os.path.join(ROOT, "target", "release-check", platform)
        zf.extract(wheels[0], extracted)
    assert binary_check.check_wheel(os.path.join(extracted, wheels[0])) == []


def _zip_module(platform):
    """The native module of a platform's zip in dist/, parsed, and its wheel's platform tag."""
    path = package_addon.zip_path(os.path.join(ROOT, "dist"), _manifest(), platform)
    if not os.path.isfile(path):
        pytest.skip(f"no {platform} zip (the checker's own tests read its real module)")
    with zipfile.ZipFile(path) as zf:
        wheel_name = next(n for n in zf.namelist() if n.endswith(".whl"))
        extracted = os.path.join(ROOT, "target", "release-check", "checker-" + platform)
        zf.extract(wheel_name, extracted)
    with zipfile.ZipFile(os.path.join(extracted, wheel_name)) as wf:
        module = next(n for n in wf.namelist() if n.endswith((".so", ".pyd")))
        return binary_check.read_binary(wf.read(module)), binary_check.wheel_platform(wheel_name)


def _linux_module():
    return _zip_module("linux-x64")


def test_linux_module_is_manylinux_2_28_or_older():
    binary, tag = _linux_module()
    assert tag.startswith("manylinux_2_") and int(tag.split("_")[2]) <= 28, tag
    assert binary_check.check_binary(binary, tag) == []
    assert max(binary.glibc_versions)[:2] <= (2, 28)


def test_checker_rejects_what_a_platform_lacks():
    """The checks can fail: the real Linux module, judged with one fact changed at a time."""
    binary, tag = _linux_module()
    newer = (2, int(tag.split("_")[2]) + 1)
    too_new = binary_check.Binary(**{**binary.__dict__, "glibc_versions": binary.glibc_versions | {newer}})
    assert any("newer than its tag" in p for p in binary_check.check_binary(too_new, tag))
    extra = binary_check.Binary(**{**binary.__dict__, "needed": binary.needed + ["libpython3.11.so.1.0"]})
    assert any("libpython3.11" in p for p in binary_check.check_binary(extra, tag))
    no_entry = binary_check.Binary(**{**binary.__dict__, "exports": binary.exports - {binary_check.ENTRY}})
    assert any("PyInit_meshflow_native" in p for p in binary_check.check_binary(no_entry, tag))
    assert any("needs pe/x86_64" in p for p in binary_check.check_binary(binary, "win_amd64"))


@pytest.mark.parametrize("platform", ["macos-arm64", "macos-x64"])
def test_checker_rejects_what_macos_lacks(platform):
    """The Mach-O checks can fail: the real macOS module with one fact changed at a time."""
    binary, tag = _zip_module(platform)
    assert binary.format == "macho" and binary.macos_min is not None
    assert binary.macos_min[:2] <= binary_check.MACOS_MIN_SUPPORTED
    too_new = binary_check.Binary(**{**binary.__dict__, "macos_min": (14, 0, 0)})
    assert any("newer than its tag" in p for p in binary_check.check_binary(too_new, tag))
    framework = "/Library/Frameworks/Python.framework/Versions/3.11/Python"
    linked = binary_check.Binary(**{**binary.__dict__, "needed": binary.needed + [framework]})
    assert any("Python.framework" in p for p in binary_check.check_binary(linked, tag))
    no_entry = binary_check.Binary(**{**binary.__dict__, "exports": binary.exports - {binary_check.ENTRY}})
    assert any("PyInit_meshflow_native" in p for p in binary_check.check_binary(no_entry, tag))
    assert any("excludes macOS" in p for p in binary_check.check_binary(binary, "macosx_12_0_" + tag.split("_", 3)[3]))
