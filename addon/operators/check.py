"""Check: the native exact checker on the active mesh, stored for the panel's rows. In the UI
it runs on a worker thread with a progress bar, and Esc cancels it (native_job); the check only
reads the mesh, so a cancelled check leaves the scene and the stored report as they were."""
import json
import os

import bpy
from bpy.props import BoolProperty, FloatProperty, StringProperty

from .. import lib, report
from . import native_job
from .native_job import NativeJob, NativeJobOperator

# Object types whose evaluated geometry is a surface the checker can look at.
SURFACE_TYPES = {"MESH", "CURVE", "SURFACE", "META", "FONT"}


def checkable_object(context):
    """(object, None) or (None, reason)."""
    obj = context.active_object
    if obj is None:
        return None, "No active object: select a mesh to check"
    if obj.type == "POINTCLOUD":
        return None, f'"{obj.name}" is a point cloud and has no surface to check; reconstruct it first'
    if obj.type not in SURFACE_TYPES:
        return None, f'"{obj.name}" is {lib.kind_of(obj)}; Check needs a mesh'
    return obj, None


class CheckJob(NativeJob):
    """The native check of arrays gathered on the main thread; `fields` are what _finish
    stores with the report."""

    def __init__(self, vertices, triangles, degenerate_relative_area, self_intersections, threads, fields):
        super().__init__()
        self.arrays = (vertices, triangles)
        self.options = dict(degenerate_relative_area=degenerate_relative_area,
                            self_intersections=self_intersections, threads=threads)
        self.fields = fields

    def call(self):
        return lib.native().check(*self.arrays, progress=self.progress, **self.options)


class MESHFLOW_OT_check(NativeJobOperator, bpy.types.Operator):
    """Check the active mesh (with its modifiers; the base mesh in Edit Mode): manifoldness,
    orientation, self-intersections and soft-body readiness, exactly"""

    bl_idname = "meshflow.check"
    bl_label = "Check Mesh"
    bl_options = {"REGISTER", "UNDO"}

    self_intersections: BoolProperty(
        name="Self-Intersections", default=True,
        description="Test every pair of nearby faces for intersection (exact; the slowest check)")
    degenerate_relative_area: FloatProperty(
        name="Degenerate Area", default=0.0, min=0.0, max=1.0, precision=8,
        description="Also count faces whose area is below this fraction of the mean face area as "
        "degenerate (0: only exactly zero-area faces)")
    report_path: StringProperty(
        name="Report File", subtype="FILE_PATH", default="",
        description="Also write the report as JSON to this file (for pipelines)")

    @classmethod
    def poll(cls, context):
        _, problem = checkable_object(context)
        if problem:
            cls.poll_message_set(problem)
        return problem is None

    _thread_name = "meshflow-check"
    # Check reads the active object only: never a batch over the selection (whose finishing
    # expects one new object per job).
    _batch_types = frozenset()

    def running_message(self):
        return "Checking... (Esc cancels)"

    def _gather(self, context):
        obj, problem = checkable_object(context)
        if problem:
            raise lib.InputError(problem)

        in_edit_mode = obj.mode == "EDIT"
        if in_edit_mode:
            # Indices must match the elements the rows will select: the base mesh.
            obj.update_from_editmode()
        base_vertices = len(obj.data.vertices) if obj.type == "MESH" else -1
        base_edges = len(obj.data.edges) if obj.type == "MESH" else -1
        base_faces = len(obj.data.polygons) if obj.type == "MESH" else -1
        base_fingerprint = lib.mesh_fingerprint(obj.data) if obj.type == "MESH" else ""

        depsgraph = context.evaluated_depsgraph_get()
        if in_edit_mode:
            mesh = obj.data
            vertices, triangles, polygon_of_triangle = lib.triangle_arrays(mesh)
            polygons = len(mesh.polygons)
            checked_fingerprint = base_fingerprint
            indices_match_base = True
        else:
            with lib.EvaluatedMesh(obj, depsgraph) as mesh:
                vertices, triangles, polygon_of_triangle = lib.triangle_arrays(mesh)
                polygons = len(mesh.polygons)
                # Without modifiers or shape keys the evaluated mesh is the base mesh.
                undeformed = obj.type == "MESH" and not obj.modifiers and obj.data.shape_keys is None
                checked_fingerprint = base_fingerprint if undeformed else lib.mesh_fingerprint(mesh)
                # Deform-only modifiers keep every index; anything that adds or removes
                # elements does not, and then the rows cannot select on the base mesh.
                indices_match_base = (len(mesh.vertices), len(mesh.edges), len(mesh.polygons)) == (
                    base_vertices, base_edges, base_faces)
        if len(triangles) == 0:
            raise lib.InputError(f'"{obj.name}" has no faces to check (a point cloud? use Reconstruct)')
        fields = dict(
            object_name=obj.name,
            source="BASE" if in_edit_mode else "EVALUATED",
            checked_fingerprint=checked_fingerprint,
            base_fingerprint=base_fingerprint,
            indices_match_base=indices_match_base,
            polygon_of_triangle=polygon_of_triangle,
        )
        job = CheckJob(vertices, triangles, self.degenerate_relative_area, self.self_intersections,
                       lib.native_threads(context), fields)
        job.polygons = polygons
        return job

    def _finish(self, context, job):
        name = job.fields["object_name"]
        status = native_job.failed(self, job, f'Check of "{name}" cancelled; nothing was changed',
                                   lambda kind: f'Check failed on "{name}"')
        if status:
            return status
        result = job.result
        polygons = job.polygons
        defects = result.pop("defects")
        # The checker sees triangles (Blender's own triangulation of n-gons); Blender counts
        # polygons. Both, named, so the numbers match the viewport's statistics.
        result["polygons"] = polygons
        result["triangles"] = result["faces"]
        entry = report.StoredCheck(report=result, defects=defects, **job.fields)
        report.store(entry)
        in_edit_mode = job.fields["source"] == "BASE"

        if self.report_path:
            path = bpy.path.abspath(self.report_path)
            try:
                os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
                with open(path, "w", encoding="utf-8") as out:
                    json.dump(result, out, indent=1)
            except OSError as error:
                self.report({"ERROR"}, f"Cannot write the report to {path}: {error}")
                return {"CANCELLED"}

        problems = [f"{entry.count(key)} {label.lower()}" for key, label, _ in report.ROWS if entry.count(key)]
        where = "base mesh" if in_edit_mode else "with modifiers"
        counts = f"{result['vertices']:,} vertices, {polygons:,} polygons ({result['faces']:,} triangles)"
        if result.get("soft_body_ready"):
            self.report({"INFO"}, f'"{name}" ({where}, {counts}): manifold and soft-body ready')
        else:
            reasons = result.get("reasons") or problems
            self.report({"WARNING"}, f'"{name}" ({where}, {counts}) is not soft-body ready: '
                        + "; ".join(str(r) for r in reasons))
        return {"FINISHED"}


classes = (MESHFLOW_OT_check,)
