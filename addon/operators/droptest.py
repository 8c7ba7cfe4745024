"""Operators for the paper's rubber drop test, and the panel section that shows its result.

`meshflow.drop_test` does all its work in `execute()` (headless and from scripts); `invoke()`
runs the same frames from a timer so the UI stays live, shows progress, and Esc cancels.
"""
import os
import sys
import tempfile
import time

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from .. import droptest
from ..droptest import cost
from . import native_job

# Latest result per tested object name, for the panel: passed, lines, report, plot, scene.
RESULTS = {}
# The run in progress per tested object name, for the panel: its progress line.
RUNNING = {}

# Longest stretch of frames one timer tick may simulate before giving the UI back.
_TICK_BUDGET_S = 0.05


def _default_report_path(obj_name):
    """Next to the saved .blend (in droptest/), else in the system's temp folder."""
    file_name = bpy.path.clean_name(obj_name) + ".json"
    if bpy.data.filepath:
        return os.path.join(os.path.dirname(bpy.data.filepath), "droptest", file_name)
    return os.path.join(tempfile.gettempdir(), "meshflow_droptest", file_name)


class MESHFLOW_OT_drop_test(bpy.types.Operator):
    """Drop a soft-body copy of the active mesh onto a floor (the paper's rubber test) and judge it"""

    bl_idname = "meshflow.drop_test"
    bl_label = "Drop Test"
    bl_options = {"REGISTER", "UNDO"}

    report_path: StringProperty(
        name="Report", subtype="FILE_PATH", default="",
        description="JSON report path (the PNG plot goes beside it); empty: next to the .blend, or a temp folder")
    frame_count: IntProperty(name="Frames", default=droptest.DropTestSettings.frame_count, min=2, max=2000,
                             description="Frames to simulate at 24 fps")
    drop_height: FloatProperty(name="Drop Height", default=droptest.DropTestSettings.drop_height, min=0.05, max=20.0,
                               description="Height of the lowest point above the floor, in object sizes")
    resolution: EnumProperty(
        name="Resolution",
        items=[("ORIGINAL", "Original", "Drop the mesh as it is (stiffness depends on its edge lengths)"),
               ("VERTEX_BUDGET", "Vertex Budget", "Drop an even remesh at a fixed vertex count, so meshes compare at equal stiffness (a voxel remesh, or the certified surface remesh where the voxel one breaks thin walls)")],
        default="ORIGINAL")
    vertex_budget: IntProperty(name="Vertex Budget", default=droptest.Resolution.vertex_budget, min=50,
                               max=droptest.DropTestSettings.max_body_vertices,
                               description="Target vertex count of the remeshed copy")
    reference_object: StringProperty(name="Reference", default="",
                                     description="Name of a mesh (e.g. the ground truth) dropped beside it for comparison")
    self_collision: BoolProperty(name="Self Collision", default=droptest.SoftBodyMaterial.use_self_collision,
                                 description="Soft-body self collision (not in the paper's settings): cost grows with "
                                             "vertices squared, and it swells walls thinner than its balls")
    keep_scene: BoolProperty(name="Keep Scene", default=True,
                             description="Keep the drop-test scene (with its cached simulation) to inspect it")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        if context.mode != "OBJECT":
            cls.poll_message_set("the drop test runs in Object Mode")
            return False
        if obj is None:
            cls.poll_message_set("no active object: select the mesh to drop")
            return False
        if obj.type != "MESH":
            cls.poll_message_set(f"'{obj.name}' is not a mesh (its type is {obj.type.lower()}): select the mesh to drop")
            return False
        return True

    def _settings(self):
        return droptest.DropTestSettings(
            frame_count=self.frame_count,
            drop_height=self.drop_height,
            resolution=droptest.Resolution(mode=self.resolution, vertex_budget=self.vertex_budget),
            material=droptest.SoftBodyMaterial(use_self_collision=self.self_collision),
        )

    def _start(self, context):
        """Build the test, or report why not and return None."""
        if context.mode != "OBJECT":
            self.report({"ERROR"}, "the drop test runs in Object Mode")
            return None
        source = context.active_object
        reference = None
        if self.reference_object:
            reference = bpy.data.objects.get(self.reference_object)
            if reference is None:
                self.report({"ERROR"}, f"reference object '{self.reference_object}' not found")
                return None
        try:
            test = droptest.DropTest(context, source, self._settings(), reference)
            test.setup()
        except (ValueError, RuntimeError) as error:
            self.report({"ERROR"}, str(error))
            return None
        return test

    def _finish(self, context, test):
        try:
            report = test.finish()
            path = bpy.path.abspath(self.report_path) if self.report_path else _default_report_path(test.source.name)
            json_path, png_path = droptest.write_report(report, path)
        except (OSError, ValueError) as error:
            test.discard()
            self.report({"ERROR"}, f"drop test report could not be written: {error}")
            return {"CANCELLED"}
        finally:
            test.restore()
        scene_name = test.scene.name
        if not self.keep_scene:
            test.discard()
            scene_name = None
        lines = droptest.summary_lines(report)
        RESULTS[test.source.name] = {"passed": report["passed"], "status": report["status"], "lines": lines,
                                     "report": json_path, "plot": png_path, "scene": scene_name}
        level = {"INFO"} if report["passed"] else {"WARNING"}
        detail = "" if report["passed"] else f": {report['reason']}"
        self.report(level, f"Drop test {lines[0]}{detail}; report {json_path}")
        return {"FINISHED"}

    def _announce(self, test):
        """The estimate, before the first frame (status bar and, headless, stderr)."""
        message = (f"Drop test of '{test.source.name}': {test.vertex_count:,} vertices x {test.frame_count} frames, "
                   f"estimated {cost.format_duration(test.estimate_before_s)} "
                   f"({'measured' if cost.CALIBRATION.measured[self.self_collision] else 'not yet measured'} on this machine)")
        self.report({"INFO"}, message)
        if bpy.app.background:
            print(f"meshflow: {message}", file=sys.stderr, flush=True)
        warning = test.precheck_warning()
        if warning:
            self.report({"WARNING"}, f"Drop test of '{test.source.name}': {warning}")
            if bpy.app.background:
                print(f"meshflow: {warning}", file=sys.stderr, flush=True)

    def execute(self, context):
        if native_job.refuse_repeat(self):
            return {"CANCELLED"}
        if bpy.app.background and native_job.runs_modal(context):
            return self.invoke(context, None)
        test = self._start(context)
        if test is None:
            return {"CANCELLED"}
        wm = context.window_manager
        self._announce(test)

        def progress(test):
            wm.progress_update(int(100 * test.frame / test.frame_count))
            if bpy.app.background:
                print(f"meshflow: drop test {test.progress_line()}", file=sys.stderr, flush=True)

        wm.progress_begin(0, 100)
        try:
            test.run(progress=progress)
        except RuntimeError as error:
            test.discard()
            self.report({"ERROR"}, f"drop test failed: {error}")
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        return self._finish(context, test)

    def invoke(self, context, event):
        if not native_job.runs_modal(context):
            return self.execute(context)
        self._test = self._start(context)
        if self._test is None:
            return {"CANCELLED"}
        wm = context.window_manager
        self._announce(self._test)
        RUNNING[self._test.source.name] = f"estimated {cost.format_duration(self._test.estimate_before_s)} (Esc stops)"
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _stop(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        RUNNING.pop(self._test.source.name, None)
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        native_job.redraw_sidebars(context)

    def cancel(self, context):
        """Blender ends the run (a file is loaded, Blender quits): nothing is kept."""
        self._stop(context)
        self._test.discard()

    def modal(self, context, event):
        test = self._test
        if event.type == "ESC":
            self._stop(context)
            test.discard()
            self.report({"INFO"}, f"drop test stopped at frame {test.frame} of {test.frame_count}; nothing was kept")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        deadline = time.perf_counter() + _TICK_BUDGET_S
        try:
            while not test.done and time.perf_counter() < deadline:
                test.step(context)
        except (RuntimeError, ReferenceError) as error:  # e.g. the scene was deleted meanwhile
            self._stop(context)
            test.discard()
            self.report({"ERROR"}, f"drop test failed: {error}")
            return {"CANCELLED"}
        context.window_manager.progress_update(int(100 * test.frame / test.frame_count))
        line = test.progress_line()
        RUNNING[test.source.name] = line + " (Esc stops)"
        if context.workspace is not None:
            context.workspace.status_text_set(f"Drop test: {line}; Esc stops")
        native_job.redraw_sidebars(context)
        if not test.done:
            return {"RUNNING_MODAL"}
        self._stop(context)
        return self._finish(context, test)


class MESHFLOW_OT_drop_test_show_scene(bpy.types.Operator):
    """Show the drop-test scene of the active object in this window, or go back"""

    bl_idname = "meshflow.drop_test_show_scene"
    bl_label = "Show Drop Scene"
    bl_options = {"REGISTER", "UNDO"}

    scene_name: StringProperty(name="Scene", default="")

    @classmethod
    def poll(cls, context):
        if context.window is None:
            cls.poll_message_set("Showing a scene needs a Blender window")
            return False
        return True

    def execute(self, context):
        scene = bpy.data.scenes.get(self.scene_name)
        if scene is None:
            self.report({"ERROR"}, f"scene '{self.scene_name}' not found; run the drop test again")
            return {"CANCELLED"}
        context.window.scene = scene
        self.report({"INFO"}, f"showing scene '{scene.name}'")
        return {"FINISHED"}


classes = (MESHFLOW_OT_drop_test, MESHFLOW_OT_drop_test_show_scene)


def draw_panel(layout, context):
    """The drop-test section of the Mesh Flow sidebar panel, drawn into `layout` (a box)."""
    box = layout
    box.label(text="Drop Test (rubber soft body)", icon="PHYSICS")
    row = box.row(align=True)
    row.operator(MESHFLOW_OT_drop_test.bl_idname, text="Drop Test", icon="PLAY")
    budget = row.operator(MESHFLOW_OT_drop_test.bl_idname, text="At Vertex Budget")
    budget.resolution = "VERTEX_BUDGET"
    obj = context.active_object
    if obj is not None and obj.name in RUNNING:
        box.label(text=f"Running: {RUNNING[obj.name]}", icon="TIME")
    elif obj is not None and obj.type == "MESH":
        frames = droptest.DropTestSettings.frame_count
        box.label(text=f"{len(obj.data.vertices):,} vertices x {frames} frames: "
                  + cost.CALIBRATION.describe(len(obj.data.vertices), frames, True), icon="TIME")
    result = RESULTS.get(obj.name) if obj is not None else None
    if result is None:
        box.label(text="No result for the active object yet")
        return
    icons = {"PASS": "CHECKMARK", "FAIL": "ERROR", "INCONCLUSIVE": "QUESTION"}
    column = box.column(align=True)
    column.label(text=result["lines"][0], icon=icons[result["status"]])
    for line in result["lines"][1:]:
        column.label(text=line)
    column.label(text=f"Report: {bpy.path.basename(result['report'])}", icon="FILE")
    if result["scene"] and result["scene"] in bpy.data.scenes:
        show = box.operator(MESHFLOW_OT_drop_test_show_scene.bl_idname, text="Show Drop Scene", icon="SCENE_DATA")
        show.scene_name = result["scene"]
