"""Smooth: Taubin (lambda|mu) or Laplacian smoothing of the active mesh, in place (undo
restores it).

Taubin is the default because plain Laplacian smoothing shrinks a closed surface every step
(10 steps at 0.5 took 8.6% of a noisy reconstruction's volume); a negative mu step after each
lambda step undoes the shrinkage while still removing noise."""
import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, IntProperty

from .. import lib

# Taubin's pass-band frequency k_PB = 1/lambda + 1/mu: 0.1, his suggested value, gives
# mu = -0.526 for lambda = 0.5.
PASS_BAND = 0.1


def taubin_mu(lam):
    """The mu step that pairs with `lam` (the native call needs mu in [-1, -lam))."""
    return max(-1.0, 1.0 / (PASS_BAND - 1.0 / lam))


def mesh_poll(cls, context, verb):
    """Poll shared by operators that change the active mesh in Object Mode."""
    obj = context.active_object
    if obj is None:
        cls.poll_message_set(f"No active object: select a mesh to {verb}")
        return False
    if obj.type != "MESH":
        cls.poll_message_set(f'"{obj.name}" is {lib.kind_of(obj)}; select a mesh to {verb}')
        return False
    if obj.mode != "OBJECT":
        cls.poll_message_set(f"Leave Edit Mode first: {verb} works in Object Mode")
        return False
    return True


class MESHFLOW_OT_smooth(bpy.types.Operator):
    """Smooth the active mesh's vertices (its active shape key, if it has shape keys) without
    shrinking it (Taubin lambda|mu) or with plain Laplacian steps; topology is unchanged"""

    bl_idname = "meshflow.smooth"
    bl_label = "Smooth"
    bl_options = {"REGISTER", "UNDO"}

    iterations: IntProperty(name="Iterations", default=10, min=1, max=10000,
                            description="Smoothing steps; each moves a vertex toward the mean of its neighbours")
    factor: FloatProperty(name="Factor", default=0.5, min=0.01, max=0.9,
                          description="Fraction of the way to the neighbours' mean per step (lambda)")
    method: EnumProperty(
        name="Method", default="TAUBIN",
        items=[("TAUBIN", "Taubin (keeps volume)", "Each step toward the neighbours' mean is followed by a "
                "slightly larger step back (lambda|mu), so the surface loses noise but not volume"),
               ("LAPLACIAN", "Laplacian (shrinks)", "Plain steps toward the neighbours' mean; a closed "
                "surface shrinks a little every step")])

    @classmethod
    def poll(cls, context):
        return mesh_poll(cls, context, "smooth")

    def execute(self, context):
        obj = context.active_object
        if obj is None:
            self.report({"ERROR"}, "No active object: select a mesh to smooth")
            return {"CANCELLED"}
        if obj.type != "MESH":
            self.report({"ERROR"}, f'"{obj.name}" is {lib.kind_of(obj)}; Smooth needs a mesh')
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
            mu = taubin_mu(self.factor) if self.method == "TAUBIN" else None
            smoothed = lib.native().smooth(vertices, triangles, self.iterations, lam=self.factor, mu=mu)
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
        method = "Taubin" if self.method == "TAUBIN" else "Laplacian"
        self.report({"INFO"}, f'Smoothed the {target} of "{obj.name}" ({method}): {self.iterations} iterations, '
                    f"largest move {moved:.4g}")
        return {"FINISHED"}


classes = (MESHFLOW_OT_smooth,)
