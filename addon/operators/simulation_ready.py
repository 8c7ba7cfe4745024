"""Make Simulation Ready: the paper's experiment in one click. The selected point cloud or
mesh becomes a certified manifold mesh at a chosen vertex count (Reconstruct's default path
with the face budget of that many vertices, so the body keeps the cloud's shape and holes;
Sphere gives exactly the icosphere's vertex count, Network Preview the pretrained network at
the template level of that count), which gets a Soft Body with the paper's rubber
settings (pull 0.9, push 0.9, bending 10; the other values are the drop test's, in
droptest/settings.py), and, when no object in the scene collides yet, a ground plane with a
Collision modifier one body size below it. Pressing Play then drops it as the paper did.

Everything else is Reconstruct's (it reuses Reconstruct's input gathering and result
creation through the same mixin, as Fit to Points does): the source is never changed, and
a result that the checker did not certify gets no soft body."""
import bpy
import numpy as np
from bpy.props import EnumProperty
from mathutils import Vector

from .. import lib
from ..droptest import DropTestSettings
from ..droptest import scene as drop_scene
from . import native_job, reconstruct

_Reconstruct = reconstruct.MESHFLOW_OT_reconstruct

# Template levels and their vertex counts (an icosphere of level L has 10 * 4^L + 2).
VERTEX_COUNTS = (("2", 162), ("3", 642), ("4", 2562), ("5", 10242))


# A soft body's springs are about a fiftieth of its size at 2,562 vertices: a position step
# of a thousandth of the size is 5% of a spring, where the simulation stops being smooth.
_WORLD_PRECISION_OF_SIZE = 1e-3


def world_precision_warning(body):
    """A warning when `body` is so far from the world origin that Blender's soft body, which
    integrates its points in single-precision world coordinates, moves them in steps coarser
    than _WORLD_PRECISION_OF_SIZE of its size (a georeferenced scan 10^7 units out: steps of
    one unit); None otherwise. The mesh itself is fine there: Reconstruct stores it about
    its own centre, with the offset in its transform."""
    corners = np.array([body.matrix_world @ Vector(corner) for corner in body.bound_box], dtype=np.float64)
    size = float(np.ptp(corners, axis=0).max())
    step = float(np.spacing(np.float32(np.abs(corners).max())))
    if not size > 0.0 or step <= _WORLD_PRECISION_OF_SIZE * size:
        return None
    return (f'"{body.name}" is {np.abs(corners).max():,.0f} units from the world origin, where Blender\'s soft body '
            f"moves its points in steps of {step:g} ({step / size:.1%} of its size): move it (and its ground) near the "
            "origin before pressing Play")


def has_collider(scene):
    return any(m.type == "COLLISION" for obj in scene.objects for m in obj.modifiers)


def add_ground(context, body, settings):
    """A square Collision plane under `body`, one body size below its lowest point."""
    corners = [body.matrix_world @ vertex.co for vertex in body.data.vertices]
    low = min(c.z for c in corners)
    xs, ys = [c.x for c in corners], [c.y for c in corners]
    size = max(max(xs) - min(xs), max(ys) - min(ys), max(c.z for c in corners) - low)
    half = 10.0 * size
    cx, cy, z = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2, low - settings.drop_height * size
    mesh = bpy.data.meshes.new("Meshflow Ground")
    mesh.from_pydata([(cx - half, cy - half, z), (cx + half, cy - half, z), (cx + half, cy + half, z),
                      (cx - half, cy + half, z)], [], [(0, 1, 2, 3)])
    ground = bpy.data.objects.new(lib.unique_name("Meshflow Ground"), mesh)
    lib.link_like(ground, body, context)
    ground.modifiers.new("Collision", "COLLISION")
    floor = settings.floor
    ground.collision.damping = floor.damping
    # The drop test's thicknesses are for a 2 m body; scale them to this one.
    ground.collision.thickness_outer = floor.thickness_outer * size / 2.0
    ground.collision.thickness_inner = floor.thickness_inner * size / 2.0
    ground.collision.cloth_friction = floor.friction
    return ground


class MESHFLOW_OT_make_simulation_ready(native_job.NativeJobOperator, bpy.types.Operator):
    """Reconstruct the selected point cloud or mesh as a certified manifold at a chosen vertex
    count and give it the paper's rubber Soft Body (and a collision ground if the scene has
    none), so pressing Play shows the drop"""

    bl_idname = "meshflow.make_simulation_ready"
    bl_label = "Make Simulation Ready"
    bl_options = {"REGISTER", "UNDO"}

    filepath: _Reconstruct.__annotations__["filepath"]
    surface_samples: _Reconstruct.__annotations__["surface_samples"]
    topology: _Reconstruct.__annotations__["topology"]
    template_object: _Reconstruct.__annotations__["template_object"]
    close_gaps: _Reconstruct.__annotations__["close_gaps"]
    vertex_count: EnumProperty(
        name="Vertices", default="4",
        items=[(level, f"{count:,}", f"{count:,} vertices (icosphere level {level}; Auto and Template Mesh land "
                "near it)") for level, count in VERTEX_COUNTS],
        description="Vertex count of the soft body; 2,562 is the paper's")

    _thread_name = "meshflow-simulation-ready"
    _result_suffix = "_softbody"
    _input_object = _Reconstruct._input_object
    _time_budget = _Reconstruct._time_budget

    @classmethod
    def poll(cls, context):
        return reconstruct.input_poll(cls, context, "make simulation ready")

    @property
    def template_level(self):
        return int(self.vertex_count)

    def _face_budget(self):
        """Faces of a closed genus-0 triangle mesh with the chosen vertex count (F = 2V - 4);
        the icosphere of that level has exactly them."""
        return 2 * dict(VERTEX_COUNTS)[self.vertex_count] - 4

    def running_message(self):
        return "Reconstructing for the soft body... (Esc cancels)"

    def _gather(self, context):
        return _Reconstruct._gather(self, context)

    def _finish(self, context, job):
        before = set(bpy.data.objects)
        status = _Reconstruct._finish(self, context, job)
        new = [obj for obj in bpy.data.objects if obj not in before]
        if "FINISHED" not in status or not new:
            return status
        body = new[0]
        if not body.get("meshflow_certified"):
            self.report({"WARNING"}, f'"{body.name}" is not certified manifold, so it gets no soft body '
                        "(a soft body needs one closed shell)")
            return {"FINISHED"}
        settings = DropTestSettings()
        scene = context.scene
        modifier = drop_scene.configure_soft_body(body, settings)
        modifier.point_cache.frame_end = max(scene.frame_end, settings.frame_count)
        ground = None
        if not has_collider(scene):
            ground = add_ground(context, body, settings)
        scene.frame_start, scene.frame_end = 1, max(scene.frame_end, settings.frame_count)
        scene.frame_current = 1
        material = settings.material
        self.report({"INFO"}, f'"{body.name}": {len(body.data.vertices):,} vertices, certified, with a rubber '
                    f"Soft Body (pull {material.pull}, push {material.push}, bending {material.bend})"
                    + (f' over the new ground "{ground.name}"' if ground else " (the scene's collider is the ground)")
                    + ": press Play")
        far = world_precision_warning(body)
        if far:
            self.report({"WARNING"}, far)
        return {"FINISHED"}


classes = (MESHFLOW_OT_make_simulation_ready,)
