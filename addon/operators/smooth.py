"""Smooth: Laplacian smoothing of the active mesh, in place (undo restores it)."""
import bpy
import numpy as np
from bpy.props import FloatProperty, IntProperty

from .. import lib


class MESHFLOW_OT_smooth(bpy.types.Operator):
    """Laplacian smoothing of the active mesh's vertices (its active shape key, if it has
    shape keys); topology is unchanged"""

    bl_idname = "meshflow.smooth"
    bl_label = "Smooth"
    bl_options = {"REGISTER", "UNDO"}

    iterations: IntProperty(name="Iterations", default=10, min=1, max=10000,
                            description="Smoothing steps; each moves a vertex toward the mean of its neighbours")
    factor: FloatProperty(name="Factor", default=0.5, min=0.01, max=1.0,
                          description="Fraction of the way to the neighbours' mean per step")

    def execute(self, context):
        obj = context.active_object
        if obj is None:
            self.report({"ERROR"}, "No active object: select a mesh to smooth")
            return {"CANCELLED"}
        if obj.type != "MESH":
            self.report({"ERROR"}, f'"{obj.name}" is a {obj.type.lower()} object; Smooth needs a mesh')
            return {"CANCELLED"}
        if obj.mode != "OBJECT":
            self.report({"ERROR"}, "Smooth works in Object Mode: leave Edit Mode first")
            return {"CANCELLED"}
        mesh = obj.data
        vertices, triangles, _ = lib.triangle_arrays(mesh)
        if len(triangles) == 0:
            self.report({"ERROR"}, f'"{obj.name}" has no faces; smoothing needs a surface')
            return {"CANCELLED"}
        key = obj.active_shape_key if mesh.shape_keys else None
        if key is not None:
            # With shape keys the basis holds the rest positions: smooth the active key.
            vertices = np.empty(len(key.data) * 3, dtype=np.float32)
            key.data.foreach_get("co", vertices)
            vertices = vertices.reshape(-1, 3)
        try:
            smoothed = lib.native().smooth(vertices, triangles, self.iterations, lam=self.factor)
        except ValueError as error:
            self.report({"ERROR"}, f'Cannot smooth "{obj.name}": {error}')
            return {"CANCELLED"}
        if key is not None:
            key.data.foreach_set("co", smoothed.ravel())
        else:
            mesh.attributes["position"].data.foreach_set("vector", smoothed.ravel())
        mesh.update()
        moved = float(np.abs(smoothed - vertices).max()) if len(vertices) else 0.0
        target = f'shape key "{key.name}"' if key is not None else "vertices"
        self.report({"INFO"}, f'Smoothed the {target} of "{obj.name}": {self.iterations} iterations, '
                    f"largest move {moved:.4g}")
        return {"FINISHED"}


classes = (MESHFLOW_OT_smooth,)
