"""Blender for the tests: the real `bpy` module (PyPI bpy 5.0.1), a clean user profile in a
temporary folder, and the built extension zip installed into it and enabled, exactly as an
artist would install it. Nothing from the add-on is imported behind Blender's back: tests
drive `bpy.ops.meshflow.*`, and the native module is the one Blender installed from the
zip's wheel.

bpy can be imported once per process, so every Blender test shares this one session; the
`factory_scene` fixture resets the scene (factory startup) before each test.
"""
import os
import subprocess
import sys
import tempfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ADDON_MODULE = "bl_ext.user_default.meshflow"

# The profile must be chosen before bpy is first imported (by any test module).
PROFILE = tempfile.mkdtemp(prefix="meshflow-blender-profile-")
PROFILE_ENV = {
    name: os.path.join(PROFILE, name.lower())
    for name in ("BLENDER_USER_RESOURCES", "BLENDER_USER_CONFIG", "BLENDER_USER_SCRIPTS",
                 "BLENDER_USER_EXTENSIONS", "BLENDER_USER_DATAFILES")
}
os.environ.update(PROFILE_ENV)


def addon_zip():
    """The extension zip from `make addon` (MESHFLOW_ADDON_ZIP, else dist/); built when absent."""
    path = os.environ.get("MESHFLOW_ADDON_ZIP")
    if path:
        if not os.path.isfile(path):
            pytest.fail(f"MESHFLOW_ADDON_ZIP={path} does not exist")
        return path
    # `make release` leaves one zip per platform in dist/: take this machine's.
    host = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "release", "package_addon.py"),
                           "--print-host-zip"], check=True, capture_output=True, text=True).stdout.strip()
    if not os.path.isfile(host):
        subprocess.run(["make", "-C", ROOT, "addon"], check=True)
    return host


@pytest.fixture(scope="session")
def blender():
    """The bpy module with the extension installed from its zip into the clean profile."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert ADDON_MODULE not in bpy.context.preferences.addons, "the profile is not clean"
    result = bpy.ops.extensions.package_install_files(
        filepath=addon_zip(), repo="user_default", enable_on_install=True)
    assert result == {"FINISHED"}, result
    assert ADDON_MODULE in bpy.context.preferences.addons, "the extension did not enable"
    return bpy


@pytest.fixture
def factory_scene(blender):
    """A fresh factory-startup scene (one window, no objects); the extension stays enabled."""
    blender.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    assert ADDON_MODULE in blender.context.preferences.addons
    return blender


@pytest.fixture
def native(blender):
    """The native module as Blender installed it from the extension's wheel."""
    import meshflow_native

    return meshflow_native


def undo_context(bpy):
    """Headless, ed.undo polls for a screen: give it the window's one."""
    window = bpy.context.window_manager.windows[0]
    return bpy.context.temp_override(window=window, screen=window.screen)


def cli_env():
    """Environment for a subprocess Blender that uses the same profile."""
    return {**os.environ, **PROFILE_ENV}


PYTHON = sys.executable
