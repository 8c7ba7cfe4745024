"""The sidebar panel: View3D > N > Mesh Flow."""
import os

import bpy

from . import preferences, report
from .droptest import cost
from .operators import droptest, native_job


def _draw_reconstruct(layout, context):
    box = layout.box()
    box.label(text="Reconstruct", icon="MESH_ICOSPHERE")
    model = preferences.model_path(context)
    if model and os.path.isfile(model):
        box.label(text=f"Model: {os.path.basename(model)}")
    elif model:
        box.label(text=f"Model file not found: {model}", icon="ERROR")
        box.label(text="Set the model file in Preferences > Add-ons > Mesh Flow")
    else:
        box.label(text="No model file: set it in Preferences", icon="ERROR")
    box.operator("meshflow.reconstruct", icon="OUTLINER_OB_POINTCLOUD")
    box.operator("meshflow.reconstruct_image", icon="IMAGE_DATA")
    # Fit to Points: the fitting mode; its budgets default to the preferences.
    box.operator("meshflow.fit", icon="MOD_SHRINKWRAP")
    box.operator("meshflow.make_simulation_ready", icon="MOD_SOFT")


def _draw_check(layout, context):
    box = layout.box()
    box.label(text="Check", icon="CHECKMARK")
    box.operator("meshflow.check", icon="VIEWZOOM")
    obj = context.active_object
    entry = report.get(obj)
    if entry is None:
        return
    if entry.stale:
        box.label(text="Report is stale: the mesh changed; check again", icon="ERROR")
    elif entry.stale is None:
        box.label(text="Report may be stale (large mesh in Edit Mode)", icon="QUESTION")
    data = entry.report
    col = box.column(align=True)
    if data.get("soft_body_ready"):
        col.label(text="Soft-body ready", icon="CHECKMARK")
    else:
        col.label(text="Not soft-body ready:", icon="CANCEL")
        for reason in data.get("reasons", []):
            col.label(text=f"  {reason}")

    selectable = obj.mode == "EDIT" and entry.indices_match_base and not entry.stale
    col = box.column(align=True)
    for key, label, _ in report.ROWS:
        count = entry.count(key)
        if key == "self_intersecting_faces" and not data.get("self_intersections_checked", True):
            col.label(text=f"{label}: not checked", icon="QUESTION")
            continue
        text = f"{label}: {count}"
        if key == "self_intersecting_faces" and data.get("self_intersecting_pairs"):
            text += f" ({data['self_intersecting_pairs']} pairs)"
        if count and selectable:
            col.operator("meshflow.select_report_row", text=text, icon="RESTRICT_SELECT_OFF").row = key
        else:
            col.label(text=text, icon="ERROR" if count else "CHECKMARK")
    if obj.mode == "EDIT" and not entry.indices_match_base:
        box.label(text="Checked with topology-changing modifiers: check in Edit Mode to select", icon="INFO")
    elif obj.mode != "EDIT" and any(entry.count(key) for key, _, _ in report.ROWS):
        box.label(text="Enter Edit Mode and click a row to select", icon="INFO")

    col = box.column(align=True)
    polygons = data.get("polygons")
    col.label(text=f"Vertices: {data.get('vertices', 0):,}   Polygons: "
              + (f"{polygons:,}" if polygons is not None else "-") + f" ({data.get('faces', 0):,} triangles)")
    col.label(text=f"Shells: {data.get('shells')}   Watertight: {'yes' if data.get('watertight') else 'no'}")
    genus = data.get("genus")
    col.label(text=f"Euler: {data.get('euler_characteristic')}   Genus: {'-' if genus is None else genus}")
    col.label(text=f"Volume: {data.get('volume', 0.0):.6g}")
    if data.get("vertices"):
        # This machine's measured solver cost when a drop test ran, else the default figure.
        col.label(text="Soft body, 72 frames: " + cost.CALIBRATION.describe(data["vertices"], 72, True))


def _draw_edit(layout, context):
    box = layout.box()
    box.label(text="Smooth and Morph", icon="MOD_SMOOTH")
    box.operator("meshflow.smooth")
    box.operator("meshflow.morph_add", icon="SHAPEKEY_DATA")
    obj = context.active_object
    keys = obj.data.shape_keys if obj is not None and obj.type == "MESH" else None
    if keys is not None:
        col = box.column(align=True)
        for block in keys.key_blocks[1:]:
            col.prop(block, "value", text=block.name, slider=True)


class VIEW3D_PT_meshflow(bpy.types.Panel):
    bl_label = "Mesh Flow"
    bl_idname = "VIEW3D_PT_meshflow"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Mesh Flow"

    def draw(self, context):
        layout = self.layout
        # Long jobs running now (Reconstruct, Fit, Check, ...), with their progress.
        for line in native_job.RUNNING.values():
            layout.label(text=line, icon="TIME")
        _draw_reconstruct(layout, context)
        _draw_check(layout, context)
        _draw_edit(layout, context)
        droptest.draw_panel(layout.box(), context)


classes = (VIEW3D_PT_meshflow,)
