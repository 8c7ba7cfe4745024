"""How an operator runs one long native call (Reconstruct, Fit to Points, Reconstruct from
Image): headless, `execute()` does all of it with a progress bar; in the UI, `invoke()`
starts the call on a worker thread (the native module releases the GIL), a timer polls its
`Progress` into the progress bar, and Esc cancels it at the worker's next checkpoint.

A mixin, not a base operator: subclassing a *registered* operator breaks Blender's class
lookup for the parent, a plain mixin does not. The operator provides `_gather(context)`,
which reads the input and returns a job with `run()`, `progress` and the result, or raises
`lib.InputError`, and `_finish(context, job)`, which creates the result on the main thread.
With several suitable objects selected, one run gathers a job for each (`_input_object`
names the one being gathered), runs them one after another on the worker under one
progress bar, finishes each, and reports a summary."""
import os
import threading
import time

import bpy

from .. import lib


# Loaded models, one per kind (`Model`, `SvrModel`), keyed by (path, modification time), so a
# second run does not reload and an edited file is read again.
_MODELS = {}


def cached_model(kind, path):
    """The native `kind` (a class name of the native module) loaded from `path`."""
    key = (path, os.stat(path).st_mtime_ns)
    cached = _MODELS.get(kind)
    if cached is None or cached[0] != key:
        _MODELS[kind] = (key, getattr(lib.native(), kind)(path))
    return _MODELS[kind][1]


class NativeJob:
    """One native call: gathered on the main thread, `run()` safe off it (it touches no
    Blender data). Subclasses hold the inputs and implement `call()`, which returns the
    result; an error is kept and reported on the main thread, by type."""

    def __init__(self):
        self.progress = lib.native().Progress()
        self.result = None
        self.error = None
        self.seconds = 0.0

    def call(self):
        raise NotImplementedError

    def run(self):
        start = time.perf_counter()
        try:
            self.result = self.call()
        # BaseException: a native panic that escaped the module's guard would arrive as
        # pyo3's PanicException, which is not an Exception; on this worker thread it must
        # still become a report, never an uncaught error.
        except BaseException as error:  # reported on the main thread, by type
            self.error = error
        self.seconds = time.perf_counter() - start


def refuse_repeat(operator):
    """True (and says why) when Blender re-runs a long job from Adjust Last Operation
    (`is_repeat`) or Repeat Last (`is_repeat_last`): that re-run is synchronous, so it would freeze Blender for the whole job
    without progress or Esc. Pressing the button again runs it with progress."""
    if not (operator.options.is_repeat or operator.options.is_repeat_last):
        return False
    label = operator.bl_label
    operator.report({"WARNING"}, f"{label} does not re-run from Adjust Last Operation or Repeat Last (a long job would freeze "
                    f"Blender without progress or Esc): press {label} again with the new settings")
    return True


class BatchProgress:
    """One progress bar over jobs run one after another; cancelling stops the one running
    and skips the rest."""

    def __init__(self, jobs):
        self.jobs = jobs
        self.index = 0
        self.cancelled = False

    @property
    def fraction(self):
        count = len(self.jobs)
        if self.index >= count:
            return 1.0
        return (self.index + self.jobs[self.index].progress.fraction) / count

    def cancel(self):
        self.cancelled = True
        for job in self.jobs:
            job.progress.cancel()


class Batch:
    """Several jobs (one per selected object) run by one operator call, on one worker."""

    def __init__(self, jobs):
        self.jobs = jobs
        self.progress = BatchProgress(jobs)
        self.seconds = 0.0

    def run(self):
        start = time.perf_counter()
        for index, job in enumerate(self.jobs):
            self.progress.index = index
            if self.progress.cancelled:
                break
            job.run()
        self.progress.index = len(self.jobs)
        self.seconds = time.perf_counter() - start


class NativeJobOperator:
    # Set per operator: the worker thread's name and what the status bar says meanwhile.
    _thread_name = "meshflow-job"
    _job = None
    _thread = None
    _timer = None
    # While a batch is gathered: the object whose job is being gathered (see _input_object).
    _batch_object = None
    # Object types that, when several are selected, are each processed in one run.
    _batch_types = frozenset({"MESH", "POINTCLOUD"})
    # Whether Adjust Last Operation may re-run it (synchronously, without Esc): only for
    # jobs an artist tweaks interactively and that usually take milliseconds.
    _repeatable = False

    def _batch_objects(self, context):
        """The selected objects to process, when there are several and no file is given."""
        if getattr(self, "filepath", ""):
            return []
        selected = [obj for obj in context.selected_objects if obj.type in self._batch_types]
        return selected if len(selected) > 1 else []

    def _gather_all(self, context):
        """One job for the active object, or a Batch of one job per selected object."""
        objects = self._batch_objects(context)
        if not objects:
            return self._gather(context)
        jobs = []
        for obj in objects:
            self._batch_object = obj
            try:
                jobs.append(self._gather(context))
            except lib.InputError as error:
                raise lib.InputError(f'"{obj.name}": {error} (nothing was processed; deselect it to go on)') from error
            finally:
                self._batch_object = None
        return Batch(jobs)

    def _finish_all(self, context, job):
        if not isinstance(job, Batch):
            return self._finish(context, job)
        made, failed, skipped = [], [], 0
        for single in job.jobs:
            if single.result is None and single.error is None:
                skipped += 1  # cancelled before it started
                continue
            before = set(bpy.data.objects)
            status = self._finish(context, single)
            new = [obj for obj in bpy.data.objects if obj not in before]
            (made if "FINISHED" in status and new else failed).append(new[0].name if new else single.name)
        for obj in context.view_layer.objects.selected:
            obj.select_set(False)
        for name in made:
            bpy.data.objects[name].select_set(True)
        if made:
            context.view_layer.objects.active = bpy.data.objects[made[-1]]
        certified = sum(1 for name in made if bpy.data.objects[name].get("meshflow_certified"))
        summary = (f"{len(made)} of {len(job.jobs)} selected objects done in {job.seconds:.1f} s "
                   f"({certified} certified): {', '.join(made) or 'none'}")
        if failed:
            summary += f"; failed: {', '.join(failed)}"
        if skipped:
            summary += f"; {skipped} not started (cancelled)"
        self.report({"INFO"} if made and not failed else {"WARNING"}, summary)
        return {"FINISHED"} if made else {"CANCELLED"}

    def running_message(self):
        return "Working... (Esc cancels)"

    # --- headless: everything in execute() ----------------------------------------------
    def execute(self, context):
        if not self._repeatable and refuse_repeat(self):
            return {"CANCELLED"}
        try:
            job = self._gather_all(context)
        except lib.InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            job.run()
        finally:
            wm.progress_end()
        return self._finish_all(context, job)

    # --- UI: worker thread + timer, Esc cancels ------------------------------------------
    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._job = self._gather_all(context)
        except lib.InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self._thread = threading.Thread(target=self._job.run, name=self._thread_name, daemon=True)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        self._thread.start()
        self.report({"INFO"}, self.running_message())
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            # The worker stops at its next checkpoint; the timer below then finishes.
            self._job.progress.cancel()
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        context.window_manager.progress_update(100.0 * self._job.progress.fraction)
        if self._thread.is_alive():
            return {"PASS_THROUGH"}
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        return self._finish_all(context, self._job)
