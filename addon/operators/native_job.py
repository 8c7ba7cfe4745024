"""How an operator runs one long native call (Reconstruct, Fit to Points, Reconstruct from
Image): headless, `execute()` does all of it with a progress bar; in the UI, `invoke()`
starts the call on a worker thread (the native module releases the GIL), a timer polls its
`Progress` into the progress bar, and Esc cancels it at the worker's next checkpoint.

A mixin, not a base operator: subclassing a *registered* operator breaks Blender's class
lookup for the parent, a plain mixin does not. The operator provides `_gather(context)`,
which reads the input and returns a job with `run()`, `progress` and the result, or raises
`lib.InputError`, and `_finish(context, job)`, which creates the result on the main thread."""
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


class NativeJobOperator:
    # Set per operator: the worker thread's name and what the status bar says meanwhile.
    _thread_name = "meshflow-job"
    _job = None
    _thread = None
    _timer = None

    def running_message(self):
        return "Working... (Esc cancels)"

    # --- headless: everything in execute() ----------------------------------------------
    def execute(self, context):
        try:
            job = self._gather(context)
        except lib.InputError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            job.run()
        finally:
            wm.progress_end()
        return self._finish(context, job)

    # --- UI: worker thread + timer, Esc cancels ------------------------------------------
    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            self._job = self._gather(context)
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
        return self._finish(context, self._job)
