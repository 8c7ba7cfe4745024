# SPDX-License-Identifier: GPL-3.0-or-later
"""Mesh Flow: manifold meshes from point clouds by Neural Mesh Flow, with an exact
manifold and soft-body-readiness checker, for Blender 4.2 and later.

The heavy lifting is native (the `meshflow_native` wheel shipped in ./wheels); the
operators here convert Blender data to arrays and back."""
import bpy

from . import operators, preferences, report, ui

_classes = preferences.classes + operators.classes + ui.classes


def register():
    for cls in _classes:
        bpy.utils.register_class(cls)
    report.register()


def unregister():
    report.unregister()
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)
