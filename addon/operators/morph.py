"""Morph: every reconstruction shares the template's topology and vertex order, so a
second one becomes a shape key of the first, and its value slider interpolates between the
two shapes (vertex space)."""
import bpy
import numpy as np

from .. import lib



class MESHFLOW_OT_morph_add(bpy.types.Operator):
    """Add the other selected reconstruction to the active one as a shape key (same template:
    same topology and vertex order), for a morph slider"""

    bl_idname = "meshflow.morph_add"
    bl_label = "Add Morph Target"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        target = context.active_object
        if target is None or target.type != "MESH":
            cls.poll_message_set("The active object must be a mesh (the reconstruction that receives the shape key)")
            return False
        if target.mode != "OBJECT":
            cls.poll_message_set("Add Morph Target works in Object Mode")
            return False
        if not any(o is not target and o.type == "MESH" for o in context.selected_objects):
            cls.poll_message_set("Select a second reconstruction besides the active one")
            return False
        return True

    def execute(self, context):
        target = context.active_object
        if target is None or target.type != "MESH":
            self.report({"ERROR"}, "The active object must be a mesh (the reconstruction that receives the shape key)")
            return {"CANCELLED"}
        others = [o for o in context.selected_objects if o is not target and o.type == "MESH"]
        if len(others) != 1:
            self.report({"ERROR"}, f"Select exactly one other reconstruction besides the active one (found {len(others)})")
            return {"CANCELLED"}
        source = others[0]
        if target.mode != "OBJECT":
            self.report({"ERROR"}, "Add Morph Target works in Object Mode")
            return {"CANCELLED"}
        a, b = target.data, source.data
        if len(a.vertices) != len(b.vertices) or not np.array_equal(lib.corner_vertices(a), lib.corner_vertices(b)):
            self.report({"ERROR"}, f'"{source.name}" and "{target.name}" have different topology: a morph needs two '
                        "reconstructions from the same template level")
            return {"CANCELLED"}
        co = lib.positions(b)
        # Into the target's object space, so the key shows the source where it stands.
        to_target = np.array(target.matrix_world.inverted() @ source.matrix_world, dtype=np.float64)
        co = co.astype(np.float64) @ to_target[:3, :3].T + to_target[:3, 3]
        if a.shape_keys is None:
            target.shape_key_add(name="Basis", from_mix=False)
        key = target.shape_key_add(name=source.name, from_mix=False)
        key.data.foreach_set("co", co.astype(np.float32).ravel())
        key.slider_min, key.slider_max = 0.0, 1.0
        key.value = 0.0
        a.update()
        self.report({"INFO"}, f'Added "{source.name}" as a shape key of "{target.name}": drag its slider to morph')
        return {"FINISHED"}


classes = (MESHFLOW_OT_morph_add,)
