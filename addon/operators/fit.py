"""Fit to Points: per-shape fitting, for a closer fit than Reconstruct's default. With the
default topologies (Auto, Sphere, Template Mesh) it is Reconstruct's default path
(meshflow_native.reconstruct: a template of that topology carried onto the points by the
certified flow) with the fit's time budget for the flow instead of Reconstruct's few seconds.
With Network (Icosphere) it is the paper's per-shape fit: the pretrained model's flow,
optimised on this one cloud from its encoding within a time budget and an iteration budget
(whichever ends first), then reconstructed and certified on the icosphere (sphere UVs, one
vertex order for every result). For clouds unlike the training set (a scan, a sculpt).

Every convention is Reconstruct's (it shares Reconstruct's input properties and, through
`native_job.NativeJobOperator`, the same execute/invoke/modal; it is not a subclass of
Reconstruct, because subclassing a registered operator breaks Blender's class lookup for the
parent): the same inputs, a new object named
after the source in its world transform, the source never changed, the certified report,
undo, `execute()` doing all the work headless, and in the UI a worker thread with a
progress bar that Esc cancels. The model itself is never changed."""

import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty

from .. import lib, preferences
from . import native_job, reconstruct

_Reconstruct = reconstruct.MESHFLOW_OT_reconstruct


class FitJob(reconstruct.Job):
    """A reconstruction job that fits first; built from the Job that Reconstruct gathered."""

    def __init__(self, job, time_budget, max_iterations):
        self.__dict__.update(vars(job))
        self.time_budget = time_budget
        self.max_iterations = max_iterations

    def call(self):
        if self.topology != "NETWORK":
            return super().call()  # the default path, with time_budget for its flow
        return lib.native().fit(
            reconstruct.load_model(self.model_path), self.points, time_budget=self.time_budget,
            max_iterations=self.max_iterations, template_level=self.template_level, rtol=self.rtol,
            progress=self.progress, threads=self.threads)


class MESHFLOW_OT_fit(native_job.NativeJobOperator, bpy.types.Operator):
    """Fit a certified closed manifold mesh closely to the active point cloud (or mesh, or
    point file) for a time budget; the result is a new object"""

    bl_idname = "meshflow.fit"
    bl_label = "Fit to Points"
    bl_options = {"REGISTER", "UNDO"}

    # Reconstruct's inputs (the same property definitions, read before either class registers).
    filepath: _Reconstruct.__annotations__["filepath"]
    topology: EnumProperty(
        name="Topology", default="AUTO",
        items=[item for item in _Reconstruct.__annotations__["topology"].keywords["items"] if item[0] != "PREVIEW"]
        + [("NETWORK", "Network (Icosphere)", "The pretrained network's flow, fitted to this cloud on the icosphere "
            "of the template level: genus 0, the sphere UV map and one vertex order for every result")],
        description="Which surface is fitted to the points")
    faces: _Reconstruct.__annotations__["faces"]
    template_object: _Reconstruct.__annotations__["template_object"]
    close_gaps: _Reconstruct.__annotations__["close_gaps"]
    template_level: _Reconstruct.__annotations__["template_level"]
    surface_samples: _Reconstruct.__annotations__["surface_samples"]
    time_budget: FloatProperty(
        name="Time Budget", default=30.0, min=0.1, max=3600.0, unit="TIME_ABSOLUTE",
        description="Seconds of fitting (default: the add-on preference)")
    iterations: IntProperty(
        name="Iterations", default=0, min=0, max=1_000_000,
        description="Network (Icosphere): most optimisation steps; 0: no limit, the time budget alone stops the "
                    "fit (default: the add-on preference)")

    _result_suffix = "_meshflow_fit"
    _face_budget = _Reconstruct._face_budget

    @classmethod
    def poll(cls, context):
        return reconstruct.input_poll(cls, context, "fit")

    def _time_budget(self):
        return self.time_budget

    def _input_object(self, context):
        """The cloud to fit: with a reconstruction active, the cloud it was made from (fitting
        the reconstruction itself would fit the blob, not the scan); else the active object."""
        active = self._batch_object or context.active_object
        kind, source = lib.recorded_source(active)
        if kind == "OBJECT":
            return source
        if kind == "MISSING":
            raise lib.InputError(f'"{active.name}" is a reconstruction, and {source} is gone: select the '
                                 "point cloud to fit (or give a point file)")
        return active

    def _gather(self, context):
        prefs = preferences.get(context)
        if not self.properties.is_property_set("time_budget"):
            self.time_budget = prefs.fit_time_budget
        if not self.properties.is_property_set("iterations"):
            self.iterations = prefs.fit_iterations
        kind, path = lib.recorded_source(context.active_object)
        if kind == "FILE" and not self.filepath:
            self.filepath = path  # the reconstruction came from this point file: fit that
        job = _Reconstruct._gather(self, context)
        return FitJob(job, self.time_budget, self.iterations or None)

    def _finish(self, context, job):
        status = native_job.failed(self, job, "Fit cancelled; nothing was created",
                                   lambda kind: f"Fit failed{kind or ' (' + type(job.error).__name__ + ')'}")
        if status:
            return status
        before = set(bpy.data.objects)
        status = _Reconstruct._finish(self, context, job)
        obj = next(o for o in bpy.data.objects if o not in before)
        if job.topology != "NETWORK":
            surface = job.result["surface"]
            flows = [stage["flow"] for stage in surface["stages"]]
            steps = sum(flow["steps_accepted"] for flow in flows)
            self.report({"INFO"}, f'Fitted "{obj.name}": genus {surface["genus"]}, {len(flows)} flow stage(s), '
                        f'{steps} certified steps in {job.seconds:.1f} s of {job.time_budget:.0f} s, Chamfer x1e3 '
                        f'{1e3 * flows[0]["energy_start"]:.3f} -> {1e3 * flows[-1]["energy_end"]:.3f}')
            return status
        stats = job.result["fit"]
        for key in ("iterations", "seconds", "chamfer_before", "chamfer_after", "improvement_per_second"):
            obj["meshflow_fit_" + key] = stats[key]
        change = 100.0 * (stats["chamfer_after"] - stats["chamfer_before"]) / stats["chamfer_before"]
        self.report({"INFO"}, f'Fitted "{obj.name}": {stats["iterations"]} iterations in {stats["seconds"]:.1f} s '
                    f'({stats["stopped_by"]}), Chamfer x1e3 {1e3 * stats["chamfer_before"]:.3f} -> '
                    f'{1e3 * stats["chamfer_after"]:.3f} ({change:+.1f}%)')
        return status

    _thread_name = "meshflow-fit"

    def running_message(self):
        return f"Fitting for up to {self.time_budget:.0f} s... (Esc cancels)"


classes = (MESHFLOW_OT_fit,)
