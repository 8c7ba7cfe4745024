"""Reconstruct: a certified manifold mesh from a point cloud (or from a mesh, re-meshed),
by Neural Mesh Flow. The result is a new object; the source is never modified.

Headless and from scripts `execute()` does all the work. In the UI `invoke()` runs the same
native call on a worker thread (it releases the GIL), polls its `Progress` from a timer for
the progress bar, and Esc cancels it."""
import os

import bpy
import numpy as np
from bpy.props import IntProperty, StringProperty

from .. import lib, preferences, report
from . import native_job

def load_model(path):
    return native_job.cached_model("Model", path)


class Job(native_job.NativeJob):
    """Everything a reconstruction needs, gathered on the main thread."""

    def __init__(self, points, source, name, matrix, note, model_path, rtol, threads, template_level):
        super().__init__()
        self.points = points
        self.source_name = source.name if source is not None else None
        self.name = name
        self.matrix = matrix
        self.note = note
        self.model_path = model_path
        self.rtol = rtol
        self.threads = threads
        self.template_level = template_level

    def call(self):
        return lib.native().reconstruct(
            load_model(self.model_path), self.points, template_level=self.template_level, rtol=self.rtol,
            progress=self.progress, threads=self.threads)


class MESHFLOW_OT_reconstruct(native_job.NativeJobOperator, bpy.types.Operator):
    """Reconstruct a closed manifold mesh from the active point cloud (a mesh without faces, a
    Point Cloud object), a mesh to re-mesh, or a point-cloud file; the result is a new object"""

    bl_idname = "meshflow.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(
        name="Point File", subtype="FILE_PATH", default="",
        description="Reconstruct this point cloud file (PLY, OBJ, XYZ, NPY) instead of the active object")
    template_level: IntProperty(
        name="Template Level", default=4, min=2, max=6,
        description="Icosphere subdivision of the template: 4 gives 2562 vertices, as in the paper")
    surface_samples: IntProperty(
        name="Surface Samples", default=30000, min=1000, max=10_000_000,
        description="Points sampled from a mesh's surface when a mesh with faces is re-meshed")

    _thread_name = "meshflow-reconstruct"

    def running_message(self):
        return "Reconstructing... (Esc cancels)"

    # --- input ------------------------------------------------------------------------
    def _gather(self, context):
        """A Job, or raises lib.InputError with the reason."""
        prefs = preferences.get(context)
        model_path = preferences.model_path(context)
        if not model_path:
            raise lib.InputError("No NMF model file: set one in Preferences > Add-ons > Mesh Flow "
                                 "(this build of the extension has no models/ folder)")
        if not os.path.isfile(model_path):
            raise lib.InputError(f"The model file {model_path} does not exist")
        native = lib.native()

        if self.filepath:
            path = bpy.path.abspath(self.filepath)
            try:
                points = native.read_points(path)
            except (OSError, ValueError) as error:
                raise lib.InputError(f"Cannot read points from {path}: {error}") from error
            source, name, matrix = None, os.path.splitext(os.path.basename(path))[0], None
        else:
            source = context.active_object
            if source is None:
                raise lib.InputError("No active object: select a point cloud or a mesh, or give a point file")
            if source.type not in {"MESH", "POINTCLOUD"}:
                raise lib.InputError(f'"{source.name}" is a {source.type.lower()} object; '
                                     "Reconstruct needs a point cloud or a mesh")
            if source.mode == "EDIT":
                source.update_from_editmode()
            depsgraph = context.evaluated_depsgraph_get()
            if source.type == "MESH" and len(source.data.polygons) > 0:
                with lib.EvaluatedMesh(source, depsgraph) as mesh:
                    vertices, triangles, _ = lib.triangle_arrays(mesh)
                try:
                    points = native.sample_surface(vertices, triangles, self.surface_samples, seed=0)
                except ValueError as error:
                    raise lib.InputError(f'Cannot sample the surface of "{source.name}": {error}') from error
            else:
                points = lib.point_array(source, depsgraph)
            name, matrix = source.name, source.matrix_world.copy()
        points, note = lib.validated_points(points)
        return Job(points, source, name, matrix, note, model_path,
                   prefs.solver_tolerance, prefs.threads, self.template_level)

    # --- output -----------------------------------------------------------------------
    def _finish(self, context, job):
        native = lib.native()
        if isinstance(job.error, native.Cancelled):
            self.report({"WARNING"}, "Reconstruction cancelled; nothing was created")
            return {"CANCELLED"}
        if isinstance(job.error, (OSError, ValueError)):
            self.report({"ERROR"}, f"Reconstruction failed: {job.error}")
            return {"CANCELLED"}
        if job.error is not None:
            self.report({"ERROR"}, f"Reconstruction failed ({type(job.error).__name__}): {job.error}")
            return {"CANCELLED"}
        result = job.result
        mesh = lib.new_mesh(job.name + "_meshflow", result["vertices"], result["faces"], uvs=result["uvs"])
        obj = bpy.data.objects.new(lib.unique_name(job.name + "_meshflow"), mesh)
        source = bpy.data.objects.get(job.source_name) if job.source_name else None
        lib.link_like(obj, source, context)
        if job.matrix is not None:
            obj.matrix_world = job.matrix
        obj["meshflow_source"] = job.name
        obj["meshflow_template_level"] = job.template_level
        obj["meshflow_certified"] = bool(result["certified"])
        for other in context.view_layer.objects.selected:
            other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self._store_report(obj, mesh, result)

        summary = (f'"{obj.name}" from {len(job.points):,} points: {len(result["vertices"])} vertices, '
                   f'{len(result["faces"])} faces in {job.seconds:.1f} s')
        if job.note:
            summary += f" ({job.note})"
        if result["certified"]:
            rounds = result["certification_rounds"]
            self.report({"INFO"}, summary + ", certified manifold"
                        + (f" after {rounds} stricter re-solve{'s' if rounds > 1 else ''}" if rounds else ""))
        else:
            self.report({"WARNING"}, summary + ", NOT certified: " + "; ".join(result["defects"]))
        return {"FINISHED"}

    @staticmethod
    def _store_report(obj, mesh, result):
        checked = dict(result["report"])
        defects = checked.pop("defects")
        fingerprint = lib.mesh_fingerprint(mesh)
        report.store(report.StoredCheck(
            object_name=obj.name, report=checked, defects=defects, source="BASE",
            checked_fingerprint=fingerprint, base_fingerprint=fingerprint, indices_match_base=True,
            polygon_of_triangle=np.arange(len(result["faces"]), dtype=np.int32)))


classes = (MESHFLOW_OT_reconstruct,)
