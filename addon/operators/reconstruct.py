"""Reconstruct: a certified manifold mesh from a point cloud (or from a mesh, re-meshed),
by Neural Mesh Flow. The result is a new object; the source is never modified.

Headless and from scripts `execute()` does all the work. In the UI `invoke()` runs the same
native call on a worker thread (it releases the GIL), polls its `Progress` from a timer for
the progress bar, and Esc cancels it."""
import os

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty
from mathutils import Matrix, Vector

from .. import lib, preferences
from . import native_job

def load_model(path):
    return native_job.cached_model("Model", path)


def input_poll(cls, context, verb):
    """Poll of the operators that read a point cloud or a mesh: the active object must be
    one. Headless, with no active object, scripts may still pass `filepath`."""
    obj = context.active_object
    if obj is None:
        if bpy.app.background:
            return True
        cls.poll_message_set(f"No active object: select a point cloud or a mesh to {verb}")
        return False
    if obj.type not in {"MESH", "POINTCLOUD"}:
        cls.poll_message_set(f'"{obj.name}" is {lib.kind_of(obj)}; select a point cloud or a mesh')
        return False
    return True


# Topologies that run the pretrained network (and so need the model file); every other one
# is the default path, meshflow_native.reconstruct.
NETWORK_TOPOLOGIES = frozenset({"PREVIEW", "NETWORK"})


class Job(native_job.NativeJob):
    """Everything a reconstruction needs, gathered on the main thread."""

    def __init__(self, points, source, name, matrix, note, model_path, rtol, threads, template_level,
                 centre=(0.0, 0.0, 0.0), filepath="", topology="PREVIEW", faces=5000, template=None,
                 close_gaps=None, time_budget=None):
        super().__init__()
        # AUTO / SPHERE / TEMPLATE: the default path (meshflow_native.reconstruct, a template
        # carried onto the points by the certified flow); PREVIEW: the pretrained network alone.
        self.topology = topology
        self.faces = faces
        # TEMPLATE: (vertices float32 [V,3], triangles int32 [T,3]) of the artist's mesh.
        self.template = template
        # AUTO: gaps narrower than this (the points' units) are closed; None: from the spacing.
        self.close_gaps = close_gaps
        # Seconds for the flow; None: the native default.
        self.time_budget = time_budget
        self.points = points
        # The points are relative to `centre` (source object space); the result's transform
        # adds it back (lib.centred says why).
        self.centre = centre
        self.filepath = filepath
        self.source_name = source.name if source is not None else None
        self.name = name
        self.matrix = matrix
        self.note = note
        self.model_path = model_path
        self.rtol = rtol
        self.threads = threads
        self.template_level = template_level

    def call(self):
        if self.topology not in NETWORK_TOPOLOGIES:
            options = {}
            if self.time_budget is not None:
                options["time_budget"] = self.time_budget
            topology = "auto" if self.topology == "TEMPLATE" else self.topology.lower()
            return lib.native().reconstruct(
                self.points, faces=self.faces, topology=topology, template=self.template,
                close_gaps=self.close_gaps, progress=self.progress, threads=self.threads, **options)
        return lib.native().preview(
            load_model(self.model_path), self.points, template_level=self.template_level, rtol=self.rtol,
            progress=self.progress, threads=self.threads)


def _mesh_object_names(self, context, edit_text):
    return [obj.name for obj in bpy.data.objects
            if obj.type == "MESH" and edit_text.lower() in obj.name.lower()]


def template_arrays(context, name):
    """(vertices, triangles) of the mesh object `name` with its modifiers, for the TEMPLATE
    topology. Raises lib.InputError naming what is wrong."""
    if not name:
        raise lib.InputError("Topology is Template Mesh: choose the template mesh object (any genus, closed)")
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise lib.InputError(f'There is no object named "{name}" to use as the template mesh')
    if obj.type != "MESH":
        raise lib.InputError(f'The template "{name}" is {lib.kind_of(obj)}; choose a closed mesh object')
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    with lib.EvaluatedMesh(obj, context.evaluated_depsgraph_get()) as mesh:
        vertices, triangles, _ = lib.triangle_arrays(mesh)
    if len(triangles) == 0:
        raise lib.InputError(f'The template "{name}" has no faces; choose a closed mesh object')
    # Only its shape matters: the flow fits the template into the cloud's bounding box.
    return np.ascontiguousarray(vertices, dtype=np.float32), np.ascontiguousarray(triangles, dtype=np.int32)


# The properties the default path adds to Reconstruct (and that Fit to Points and Make
# Simulation Ready share by annotation).
TEMPLATE_OBJECT = StringProperty(
    name="Template Mesh", default="", search=_mesh_object_names,
    description="Topology Template Mesh: a closed mesh object of your own, of any genus, whose topology the "
                "result keeps (it is fitted into the points' bounds and carried onto them); it is not changed")
CLOSE_GAPS = FloatProperty(
    name="Close Gaps Up To", default=0.0, min=0.0, soft_max=10.0, subtype="DISTANCE", unit="LENGTH", precision=4,
    description="Topology Auto: gaps and holes narrower than this width (the object's own units) are closed, wider "
                "ones stay open as real holes; 0 decides from the points' spacing")


class MESHFLOW_OT_reconstruct(native_job.NativeJobOperator, bpy.types.Operator):
    """Reconstruct a closed manifold mesh from the active point cloud (a mesh without faces, a
    Point Cloud object), a mesh to re-mesh, or a point-cloud file; the result is a new object"""

    bl_idname = "meshflow.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(
        name="Point File", subtype="FILE_PATH", default="",
        description="Reconstruct this point cloud file (PLY, OBJ, XYZ, NPY) instead of the active object")
    topology: EnumProperty(
        name="Topology", default="AUTO",
        items=[
            ("AUTO", "Auto", "The genus and separate parts the points support: a template built from the cloud, "
             "carried onto the points by the certified flow"),
            ("SPHERE", "Sphere", "Genus 0 from the icosphere, carried onto the points by the certified flow: "
             "every result shares one vertex order and the sphere UV map"),
            ("TEMPLATE", "Template Mesh", "The topology of a closed mesh object of your own (any genus), carried "
             "onto the points by the certified flow"),
            ("PREVIEW", "Network Preview", "The pretrained network alone: an instant genus-0 preview from the "
             "icosphere of the template level"),
        ],
        description="Which surface is fitted to the points")
    faces: IntProperty(
        name="Faces", default=5000, min=80, max=2_000_000,
        description="Face budget of the result (Auto, Sphere and Template Mesh)")
    template_object: TEMPLATE_OBJECT
    close_gaps: CLOSE_GAPS
    template_level: IntProperty(
        name="Template Level", default=4, min=2, max=6,
        description="Network Preview: icosphere subdivision of the template: 4 gives 2562 vertices, as in the paper")
    surface_samples: IntProperty(
        name="Surface Samples", default=30000, min=1000, max=10_000_000,
        description="Points sampled from a mesh's surface when a mesh with faces is re-meshed")

    _thread_name = "meshflow-reconstruct"
    # The new object is named <source><suffix>.
    _result_suffix = "_meshflow"

    @classmethod
    def poll(cls, context):
        return input_poll(cls, context, "reconstruct")

    def _input_object(self, context):
        """The object to reconstruct: the one a batch is at (native_job.NativeJobOperator
        runs every selected cloud), else the active one."""
        return self._batch_object or context.active_object

    def running_message(self):
        return "Reconstructing... (Esc cancels)"

    # --- input ------------------------------------------------------------------------
    def _gather(self, context):
        """A Job, or raises lib.InputError with the reason."""
        offset = np.zeros(3)  # where the points' frame sits in the source's object space
        prefs = preferences.get(context)
        model_path = preferences.model_path(context)
        # Fit to Points and Make Simulation Ready gather through this method too. Only the
        # network needs the model file.
        topology = self.topology
        template = template_arrays(context, self.template_object) if topology == "TEMPLATE" else None
        if topology in NETWORK_TOPOLOGIES:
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
            source = self._input_object(context)
            if source is None:
                raise lib.InputError("No active object: select a point cloud or a mesh, or give a point file")
            if source.type not in {"MESH", "POINTCLOUD"}:
                raise lib.InputError(f'"{source.name}" is {lib.kind_of(source)}; '
                                     "Reconstruct needs a point cloud or a mesh")
            if source.mode == "EDIT":
                source.update_from_editmode()
            depsgraph = context.evaluated_depsgraph_get()
            if source.type == "MESH" and len(source.data.polygons) > 0:
                with lib.EvaluatedMesh(source, depsgraph) as mesh:
                    vertices, triangles, _ = lib.triangle_arrays(mesh)
                # Sampled in the local frame, so samples far from the origin keep their precision.
                vertices, offset = lib.centred(vertices)
                try:
                    points = native.sample_surface(vertices, triangles, self.surface_samples, seed=0)
                except ValueError as error:
                    raise lib.InputError(f'Cannot sample the surface of "{source.name}": {error}') from error
            else:
                points = lib.point_array(source, depsgraph)
            name, matrix = source.name, source.matrix_world.copy()
        points, note = lib.validated_points(points)
        points, centre = lib.centred(points)
        centre = centre + offset
        return Job(points, source, name, matrix, note, model_path,
                   prefs.solver_tolerance, lib.native_threads(context), self.template_level, centre=centre,
                   filepath=bpy.path.abspath(self.filepath) if self.filepath else "",
                   topology=topology, faces=self._face_budget(), template=template,
                   close_gaps=self.close_gaps if topology == "AUTO" and self.close_gaps > 0.0 else None,
                   time_budget=self._time_budget())

    def _face_budget(self):
        return self.faces

    def _time_budget(self):
        """Seconds for the default path's flow; None: the native default."""
        return None

    # --- output -----------------------------------------------------------------------
    def _finish(self, context, job):
        status = native_job.failed(self, job, "Reconstruction cancelled; nothing was created",
                                   lambda kind: f"Reconstruction failed{kind}")
        if status:
            return status
        result = job.result
        source = bpy.data.objects.get(job.source_name) if job.source_name else None
        matrix = job.matrix if job.matrix is not None else Matrix.Identity(4)
        obj = native_job.result_object(context, job.name + self._result_suffix, result, source=source,
                                       matrix_world=matrix @ Matrix.Translation(Vector(job.centre)))
        obj["meshflow_source"] = job.name
        lib.record_source(obj, source, job.filepath)
        if job.topology in NETWORK_TOPOLOGIES:
            obj["meshflow_template_level"] = job.template_level
        else:
            obj["meshflow_topology"] = job.topology
            obj["meshflow_genus"] = int(result["surface"]["genus"])

        summary = (f'"{obj.name}" from {len(job.points):,} points: {len(result["vertices"])} vertices, '
                   f'{len(result["faces"])} faces in {job.seconds:.1f} s')
        if job.note:
            summary += f" ({job.note})"
        if job.topology not in NETWORK_TOPOLOGIES:
            summary += f', genus {int(result["surface"]["genus"])}'
        if result["certified"]:
            rounds = result.get("certification_rounds", 0)
            self.report({"INFO"}, summary + ", certified manifold"
                        + (f" after {rounds} stricter re-solve{'s' if rounds > 1 else ''}" if rounds else ""))
        else:
            self.report({"WARNING"}, summary + ", NOT certified: " + "; ".join(result.get("defects", [])))
        # Fewer faces than asked: the last subdivision could not be certified (thin walls).
        stopped = result.get("surface", {}).get("subdivision_stopped")
        if stopped:
            self.report({"WARNING"}, f'"{obj.name}": {stopped}')
        return {"FINISHED"}


classes = (MESHFLOW_OT_reconstruct,)
