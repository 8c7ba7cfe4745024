"""Structural checks of the extension zips, for the platforms whose Blender cannot run here.

`make addon` leaves this machine's zip in dist/ and `make release` all four (Windows x64,
macOS arm64 and x64, Linux x64). For each zip that exists: Blender's own `extension validate`
accepts it, it is under 30 MB, its generated manifest names exactly its platform and the one
wheel it holds, and that wheel's native module is sound for the platform
(tools/release/binary_check.py: right format and CPU, exports PyInit_meshflow_native, links
only the platform's system libraries, glibc symbols within the manylinux tag, a tag that
admits glibc 2.28 or macOS 11.2). This machine's zip must exist; the cross-built ones are
skipped when `make release` has not run, except for the platforms MESHFLOW_RELEASE_PLATFORMS
names (`make release-check` names those it built), which must all be there.

The checker's own tests take each real module and change one fact at a time (a too-new glibc
symbol or minimum macOS, a linked libpython, Python.framework, MinGW runtime or
python311.dll, no entry point, the wrong format or tag), and rewrite a real wheel with one
defect (the entry point's name changed in the module's bytes, the file renamed to a tag it does
not meet): each must be reported.
"""
import importlib.util
import os
import shutil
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
# The Rust target each platform's wheel is built for (`make release-wheel-TRIPLE`).
TRIPLES = {"linux-x64": "x86_64-unknown-linux-gnu", "windows-x64": "x86_64-pc-windows-gnu",
           "macos-arm64": "aarch64-apple-darwin", "macos-x64": "x86_64-apple-darwin"}
# The platforms whose zips must exist (`make release-check`): a missing one fails, not skips.
REQUIRED = set(os.environ.get("MESHFLOW_RELEASE_PLATFORMS", "").split())
assert REQUIRED <= set(PLATFORMS), f"MESHFLOW_RELEASE_PLATFORMS names unknown platforms {REQUIRED - set(PLATFORMS)}"


def _manifest():
    with open(os.path.join(ROOT, "addon", "blender_manifest.toml"), "rb") as fh:
        return tomllib.load(fh)


@pytest.mark.parametrize("platform", PLATFORMS)
def test_platform_zip_is_sound(platform):
    path = package_addon.zip_path(os.path.join(ROOT, "dist"), _manifest(), platform)
    if not os.path.isfile(path):
        if platform == package_addon.host_platform():
            pytest.fail(f"{path} is missing: `make addon` builds this machine's zip")
        if platform in REQUIRED:
            pytest.fail(f"{path} is missing: `make release` built its wheel, but not the zip")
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
    if platform in REQUIRED:  # the zip holds the wheel `make release` has just built, not an older one
        built = os.path.join(ROOT, "target", "wheels-release", TRIPLES[platform], os.path.basename(wheels[0]))
        assert os.path.isfile(built), f"{path} holds {wheels[0]}, which `make release` did not build"
        with open(built, "rb") as a, open(os.path.join(extracted, wheels[0]), "rb") as b:
            assert a.read() == b.read(), f"{path} holds another {os.path.basename(built)} than {built}"


def _zip_wheel(platform):
    """The wheel inside a platform's zip in dist/, extracted into target/release-check/."""
    path = package_addon.zip_path(os.path.join(ROOT, "dist"), _manifest(), platform)
    if not os.path.isfile(path):
        if platform in REQUIRED:
            pytest.fail(f"no {platform} zip in dist/")
        pytest.skip(f"no {platform} zip (the checker's own tests read its real module)")
    with zipfile.ZipFile(path) as zf:
        wheel_name = next(n for n in zf.namelist() if n.endswith(".whl"))
        extracted = os.path.join(ROOT, "target", "release-check", "checker-" + platform)
        zf.extract(wheel_name, extracted)
    return os.path.join(extracted, wheel_name)


def _zip_module(platform):
    """The native module of a platform's zip in dist/, parsed, and its wheel's platform tag."""
    wheel = _zip_wheel(platform)
    with zipfile.ZipFile(wheel) as wf:
        module = next(n for n in wf.namelist() if n.endswith((".so", ".pyd")))
        return binary_check.read_binary(wf.read(module)), binary_check.wheel_platform(wheel)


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
    assert any("excludes glibc 2.28" in p for p in binary_check.check_binary(binary, "manylinux_2_34_x86_64"))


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


def test_checker_rejects_what_windows_lacks():
    """The PE checks can fail: the real Windows module with one fact changed at a time."""
    binary, tag = _zip_module("windows-x64")
    assert binary.format == "pe" and tag == "win_amd64"
    assert binary_check.check_binary(binary, tag) == []

    def problems(**changed):
        return binary_check.check_binary(binary_check.Binary(**{**binary.__dict__, **changed}), tag)

    assert any("libgcc_s_seh-1.dll" in p for p in problems(needed=binary.needed + ["libgcc_s_seh-1.dll"]))
    assert any("python311.dll" in p for p in problems(needed=binary.needed + ["python311.dll"]))
    without_abi3 = [lib for lib in binary.needed if lib.lower() != "python3.dll"]
    assert any("python3.dll" in p for p in problems(needed=without_abi3))
    assert any("PyInit_meshflow_native" in p for p in problems(exports=binary.exports - {binary_check.ENTRY}))
    assert any("needs pe/aarch64" in p for p in binary_check.check_binary(binary, "win_arm64"))


def _rewrite_wheel(wheel, out, change_module=None):
    """A copy of `wheel` at `out`, its native module's bytes passed through `change_module`."""
    with zipfile.ZipFile(wheel) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if change_module and info.filename.endswith((".so", ".pyd")):
                data = change_module(data)
            dst.writestr(info, data)
    return out


# A tag each platform's real module does not meet: a newer glibc or macOS than the add-on's
# minimum, or another CPU.
WRONG_TAG = {
    "linux-x64": "manylinux_2_34_x86_64",
    "windows-x64": "win_arm64",
    "macos-arm64": "macosx_12_0_arm64",
    "macos-x64": "macosx_12_0_x86_64",
}


@pytest.mark.parametrize("platform", PLATFORMS)
def test_check_wheel_rejects_a_defective_wheel(platform, tmp_path):
    """The whole wheel check, on the real wheel with one real defect written into it."""
    wheel = _zip_wheel(platform)
    name = os.path.basename(wheel)
    assert binary_check.check_wheel(wheel) == []

    entry = binary_check.ENTRY.encode()
    renamed = entry[:-1] + b"X"

    def drop_entry(data):
        assert entry in data, "the module does not hold its entry point's name"
        return data.replace(entry, renamed)

    no_entry = _rewrite_wheel(wheel, str(tmp_path / name), drop_entry)
    assert any("does not export PyInit_meshflow_native" in p for p in binary_check.check_wheel(no_entry)), \
        binary_check.check_wheel(no_entry)

    tag = binary_check.wheel_platform(name)
    wrong = str(tmp_path / name.replace(tag, WRONG_TAG[platform]))
    shutil.copyfile(wheel, wrong)
    found = binary_check.check_wheel(wrong)
    assert any("WHEEL does not declare" in p for p in found), found
    assert any(("excludes" in p) or ("needs pe/aarch64" in p) for p in found), found
