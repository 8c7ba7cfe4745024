"""Smooth: Taubin (lambda|mu) or Laplacian smoothing of the active mesh, in place (undo
restores it). In the UI the native smoothing runs on a worker thread with a progress bar and
Esc cancels it (native_job); the mesh is written only after the call returns, so a cancelled
smooth leaves it as it was.

Taubin is the default because plain Laplacian smoothing shrinks a closed surface every step
(10 steps at 0.5 took 8.6% of a noisy reconstruction's volume); a negative mu step after each
lambda step undoes the shrinkage while still removing noise."""
import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, IntProperty

from .. import lib
from .native_job import NativeJob, NativeJobOperator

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


class SmoothJob(NativeJob):
    """The native smoothing of arrays gathered on the main thread."""

    def __init__(self, obj, key, vertices, triangles, iterations, lam, mu, threads):
        super().__init__()
        self.object_name = obj.name
        self.key_name = key.name if key is not None else None
        self.arrays = (vertices, triangles)
        self.options = dict(iterations=iterations, lam=lam, mu=mu, threads=threads)

    def call(self):
        vertices, triangles = self.arrays
        options = dict(self.options)
        return lib.native().smooth(vertices, triangles, options.pop("iterations"), progress=self.progress, **options)


class MESHFLOW_OT_smooth(NativeJobOperator, bpy.types.Operator):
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

    _thread_name = "meshflow-smooth"
    # Smooth changes the active object only.
    _batch_types = frozenset()
    # Iterations and factor are tweaked from Adjust Last Operation; a re-run there is
    # synchronous (no Esc), as Blender's own Smooth Vertices is.
    _repeatable = True

    def running_message(self):
        return "Smoothing... (Esc cancels)"

    def _gather(self, context):
        obj = context.active_object
        if obj is None:
            raise lib.InputError("No active object: select a mesh to smooth")
        if obj.type != "MESH":
            raise lib.InputError(f'"{obj.name}" is {lib.kind_of(obj)}; Smooth needs a mesh')
        if obj.mode != "OBJECT":
            raise lib.InputError("Smooth works in Object Mode: leave Edit Mode first")
        mesh = obj.data
        vertices, triangles, _ = lib.triangle_arrays(mesh)
        if len(triangles) == 0:
            raise lib.InputError(f'"{obj.name}" has no faces; smoothing needs a surface')
        key = obj.active_shape_key if mesh.shape_keys else None
        if key is not None:
            # With shape keys the basis holds the rest positions: smooth the active key.
            vertices = np.empty(len(key.data) * 3, dtype=np.float32)
            key.data.foreach_get("co", vertices)
            vertices = vertices.reshape(-1, 3)
        mu = taubin_mu(self.factor) if self.method == "TAUBIN" else None
        return SmoothJob(obj, key, vertices, triangles, self.iterations, self.factor, mu, lib.native_threads(context))

    def _finish(self, context, job):
        native = lib.native()
        name = job.object_name
        if isinstance(job.error, native.Cancelled):
            self.report({"WARNING"}, f'Smooth of "{name}" cancelled; nothing was changed')
            return {"CANCELLED"}
        if isinstance(job.error, ValueError):
            self.report({"ERROR"}, f'Cannot smooth "{name}": {job.error}')
            return {"CANCELLED"}
        if job.error is not None:
            self.report({"ERROR"}, f'Smooth failed on "{name}": {job.error}')
            return {"CANCELLED"}
        obj = bpy.data.objects.get(name)
        if obj is None or obj.type != "MESH":
            self.report({"ERROR"}, f'"{name}" was removed while it was being smoothed; nothing was changed')
            return {"CANCELLED"}
        mesh = obj.data
        vertices, smoothed = job.arrays[0], job.result
        key = mesh.shape_keys.key_blocks.get(job.key_name) if job.key_name and mesh.shape_keys else None
        target_count = len(key.data) if key is not None else len(mesh.vertices)
        if (job.key_name and key is None) or target_count != len(smoothed):
            self.report({"ERROR"}, f'"{name}" changed while it was being smoothed; nothing was changed')
            return {"CANCELLED"}
        if key is not None:
            key.data.foreach_set("co", smoothed.ravel())
        else:
            mesh.attributes["position"].data.foreach_set("vector", smoothed.ravel())
        mesh.update()
        moved = float(np.abs(smoothed - vertices).max()) if len(vertices) else 0.0
        target = f'shape key "{key.name}"' if key is not None else "vertices"
        method = "Taubin" if self.method == "TAUBIN" else "Laplacian"
        self.report({"INFO"}, f'Smoothed the {target} of "{name}" ({method}): {self.iterations} iterations, '
                    f"largest move {moved:.4g}")
        return {"FINISHED"}


classes = (MESHFLOW_OT_smooth,)
