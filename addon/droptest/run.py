"""One drop test, frame by frame, so a modal operator and a headless loop share it.

`DropTest.setup()` builds the scene, `step()` simulates and measures one frame, `finish()`
returns the report. Blender's solver runs inside `frame_set`; everything else here is the
test's own overhead, timed separately so `bench/droptest` can compare the two.
"""
import time

import bmesh
import bpy
import numpy as np

from . import cost, measure, precheck, relax, scene as drop_scene
from .settings import BODY_SIZE_M, DropTestSettings, Resolution
from .verdict import judge

REPORT_FORMAT = "meshflow-drop-test/1"
# Custom property marking a scene as a drop-test scene, holding the tested object's name.
SCENE_TAG = "meshflow_drop_test"


def finite_only(value):
    """`value` with every non-finite float replaced by None (the report's contract: JSON
    without NaN or Infinity, which strict parsers reject)."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {key: finite_only(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_only(item) for item in value]
    if isinstance(value, np.generic):
        return finite_only(value.item())
    return value


class Body:
    """One dropped copy (the tested mesh, or the reference) and its measurements."""

    def __init__(self, role, source, obj, scale, resolution, settings):
        self.role = role
        self.source_name = source.name
        self.obj = obj
        self.scale = scale
        self.resolution = resolution
        mesh = obj.data
        positions, triangles, edges = drop_scene.mesh_arrays(mesh)
        self.vertex_count = len(positions)
        self._buffer = np.empty(self.vertex_count * 3, dtype=np.float32)
        self.rest = measure.RestShape.from_mesh(positions, triangles, edges)
        self.precheck = precheck.run_precheck(positions, triangles)
        # Sliver springs are what blows the solver up (relax.py); the verdict names them.
        self.precheck["shortest_edge_over_median"] = relax.edge_length_ratio(positions, edges) if len(edges) else None
        self.measurer = measure.FrameMeasurer(self.rest, settings.fps)

    def read_world_positions(self, depsgraph):
        evaluated = self.obj.evaluated_get(depsgraph)
        vertices = evaluated.data.vertices
        if len(vertices) != self.vertex_count:
            raise RuntimeError(f"the soft body changed its vertex count ({len(vertices)} != {self.vertex_count})")
        vertices.foreach_get("co", self._buffer)
        local = self._buffer.reshape(-1, 3)
        matrix = np.array(evaluated.matrix_world, dtype=np.float32)
        return local @ matrix[:3, :3].T + matrix[:3, 3]

    def result(self, settings):
        series = self.measurer.series()
        summary = measure.summarize(series, self.rest, settings.thresholds)
        rest_volume_ok = self.rest.volume > 0.0
        verdict = judge(summary, settings.thresholds, rest_volume_ok, self.precheck)
        return {
            "role": self.role,
            "source": self.source_name,
            "body_object": self.obj.name,
            "scale_to_body_size": self.scale,
            "resolution": self.resolution,
            "vertex_count": self.vertex_count,
            "point_mass_kg": float(self.obj.soft_body.mass),
            "triangle_count": int(len(self.rest.triangles)),
            "edge_count": int(len(self.rest.edges)),
            "rest_volume_in_size_units": self.rest.volume / BODY_SIZE_M**3,
            "precheck": self.precheck,
            "summary": summary,
            "verdict": verdict,
            "series": {name: [None if not np.isfinite(v) else float(v) for v in values] for name, values in series.items()},
        }, series


class DropTest:
    def __init__(self, context, source, settings, reference=None):
        settings.validate()
        drop_scene.validate_source(source)
        if reference is not None:
            drop_scene.validate_source(reference)
            if reference == source:
                raise ValueError("the reference mesh must be a different object from the tested one")
        self.context = context
        self.source = source
        self.reference = reference
        self.settings = settings
        self.scene = None
        self.bodies = []
        self.frame = 0
        # Frame after which every body was NaN and stepping stopped; None if it ran through.
        self.stopped_at_frame = None
        self.timing = {"setup_s": 0.0, "solver_s": 0.0, "read_s": 0.0, "measure_s": 0.0, "report_s": 0.0}
        # Solver seconds of every simulated frame, for the running estimate and calibration.
        self.frame_seconds = []
        # CPU seconds of this process (every thread) in the same frames: with the wall
        # seconds they say what share of the CPU the solver had, which a shared machine's
        # load moves while the solver's work stays the same.
        self.frame_cpu_seconds = []
        # The estimate shown before the first frame (from this machine's calibration).
        self.estimate_before_s = None
        self.estimate_figure = self.estimate_share = self.estimate_measured = None
        self._window = None
        self._previous_scene = None

    @property
    def frame_count(self):
        return self.settings.frame_count

    @property
    def done(self):
        return self.frame >= self.settings.frame_count

    def setup(self):
        """Build the scene and show it. Raises ValueError for unusable input."""
        start = time.perf_counter()
        context = self.context
        # Copies come from the artist's scene, where their modifiers evaluate.
        sources = [("tested", self.source)] + ([("reference", self.reference)] if self.reference else [])
        meshes = []
        try:
            for role, source in sources:
                meshes.append(drop_scene.world_mesh_copy(context, source, f"{source.name} drop"))
            if self.settings.resolution.mode == "ORIGINAL":
                for (_, source), mesh in zip(sources, meshes):
                    self._refuse_too_large(source, len(mesh.vertices))
        except ValueError:
            for mesh in meshes:
                bpy.data.meshes.remove(mesh)
            raise
        self.warm_up()
        # A new run replaces the previous run's scene for the same object.
        for stale in [s for s in bpy.data.scenes if s.get(SCENE_TAG) == self.source.name and s != context.scene]:
            drop_scene.remove_drop_scene(stale)
        self.scene = drop_scene.new_drop_scene(f"Drop test: {self.source.name}", self.settings)
        self.scene[SCENE_TAG] = self.source.name
        try:
            self._show()
            drop_scene.add_floor(self.scene, self.settings, f"{self.source.name} drop floor")
            drop_scene.add_camera_and_light(self.scene, f"{self.source.name} drop")
            # Side by side, 1.5 sizes apart, so both bodies fall on one floor in one view.
            offsets = [0.0] if len(meshes) == 1 else [-0.75 * BODY_SIZE_M, 0.75 * BODY_SIZE_M]
            for index, ((role, source), mesh, offset) in enumerate(zip(sources, meshes, offsets)):
                label = f"{source.name} drop" if role == "tested" else f"{source.name} reference drop"
                meshes[index] = None
                color = drop_scene.TESTED_COLOR if role == "tested" else drop_scene.REFERENCE_COLOR
                obj, scale, resolution = drop_scene.build_body(context, self.scene, mesh, self.settings, label, offset, color)
                self.bodies.append(Body(role, source, obj, scale, resolution, self.settings))
        except Exception:
            for mesh in meshes:
                if mesh is not None:
                    bpy.data.meshes.remove(mesh)
            self.discard()
            raise
        self.estimate_before_s = cost.CALIBRATION.estimate_s(
            self.vertex_count, self.settings.frame_count, self.settings.material.use_self_collision)
        self_collision = bool(self.settings.material.use_self_collision)
        self.estimate_figure = cost.CALIBRATION.figure[self_collision]
        self.estimate_share = cost.CALIBRATION.share
        self.estimate_measured = cost.CALIBRATION.measured[self_collision]
        # The warm-up is the solver's time, not the test's own overhead.
        self.timing["setup_s"] += time.perf_counter() - start - self.timing.get("warm_up_s", 0.0)

    def warm_up(self):
        """Measure this machine's solver once per Blender process and self-collision setting,
        before the first estimate: a small body (`cost.WARMUP_BUDGET`: the 162-vertex icosphere
        with self collision, the UV sphere's 400-vertex budget body without) dropped for
        `cost.WARMUP_DROP_FRAMES` frames (through its landing, the dearest frames) in a scratch
        scene, then removed.
        Returns the seconds it took (0 when already measured)."""
        self_collision = self.settings.material.use_self_collision
        if cost.CALIBRATION.measured[self_collision]:
            return 0.0
        window = self.context.window or (self.context.window_manager.windows[0] if self.context.window_manager.windows else None)
        if window is None:
            return 0.0
        start = time.perf_counter()
        # The warm-up body (cost.py says which, and why not the icosphere without self collision).
        budget = cost.WARMUP_BUDGET[self_collision]
        resolution = Resolution(mode="VERTEX_BUDGET", vertex_budget=budget) if budget else Resolution()
        settings = DropTestSettings(frame_count=cost.WARMUP_DROP_FRAMES, material=self.settings.material,
                                    resolution=resolution)
        scratch = drop_scene.new_drop_scene("meshflow solver warm-up", settings)
        previous = window.scene
        try:
            window.scene = scratch
            drop_scene.add_floor(scratch, settings, "meshflow warm-up floor")
            # The fixed part of a frame: the same scene without the body (median of a few).
            empty = []
            for frame in range(1, cost.OVERHEAD_FRAMES + 1):
                tick = time.process_time()
                scratch.frame_set(frame)
                self.context.evaluated_depsgraph_get()
                empty.append(time.process_time() - tick)
            cost.CALIBRATION.overhead_s = sorted(empty)[len(empty) // 2]
            scratch.frame_set(1)
            mesh = bpy.data.meshes.new("meshflow warm-up")
            bm = bmesh.new()
            if budget:
                # The budget path's body of a UV sphere.
                bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=1.0)
            else:
                bmesh.ops.create_icosphere(bm, subdivisions=3, radius=1.0)
            bm.to_mesh(mesh)
            bm.free()
            body, _, _ = drop_scene.build_body(self.context, scratch, mesh, settings, "meshflow warm-up")
            frame_seconds, frame_cpu_seconds = [], []
            for frame in range(1, settings.frame_count + 1):
                tick, cpu_tick = time.perf_counter(), time.process_time()
                scratch.frame_set(frame)
                self.context.evaluated_depsgraph_get()
                frame_seconds.append(time.perf_counter() - tick)
                frame_cpu_seconds.append(time.process_time() - cpu_tick)
            cost.CALIBRATION.record(len(body.data.vertices), frame_seconds, self_collision, frame_cpu_seconds)
            cost.CALIBRATION.warm_up[self_collision] = {
                "vertices": len(body.data.vertices), "frame_seconds": frame_seconds,
                "frame_cpu_seconds": frame_cpu_seconds, "overhead_s": cost.CALIBRATION.overhead_s}
        finally:
            window.scene = previous
            drop_scene.remove_drop_scene(scratch)
        self.timing["warm_up_s"] = time.perf_counter() - start
        return self.timing["warm_up_s"]

    def precheck_warning(self):
        """One line when the checker already rejects the tested body before its first frame
        (its verdict will be FAIL whatever the solver does), else None. For a remeshed body
        the line says what broke it: a voxel remesh loses walls thinner than its voxel, and
        the islands and slivers it leaves also make the solver crawl, so the artist can stop
        a run of hours at once."""
        body = self.bodies[0] if self.bodies else None
        if body is None or not body.precheck.get("available") or \
                (body.precheck["soft_body_ready"] and body.precheck["self_intersecting_faces"] == 0):
            return None
        reasons = "; ".join(body.precheck["reasons"]) or "not soft-body ready"
        line = f"the body to drop is not soft-body ready ({reasons}): the verdict will be FAIL"
        resolution = body.resolution
        if resolution.get("mode") == "VERTEX_BUDGET" and resolution.get("method", "").startswith("voxel"):
            line += (f". The voxel remesh at {resolution['vertex_budget']:,} vertices (voxel {resolution['voxel_size']:.2g} "
                     "of the size) broke it, as it does walls thinner than a voxel")
            if resolution.get("surface_remesh_error"):
                line += f", and the certified surface remesh could not be used ({resolution['surface_remesh_error']})"
            line += ": drop it at Original resolution"
        return line

    @property
    def vertex_count(self):
        """Vertices the solver moves: every dropped body's."""
        return sum(body.vertex_count for body in self.bodies)

    def landed(self):
        """Whether the tested body's lowest point has come within contact height of the floor."""
        body = self.bodies[0] if self.bodies else None
        if body is None or not body.measurer.rows:
            return False
        limit = self.settings.thresholds.contact_height
        return any(row[0] <= limit for row in body.measurer.rows)

    def estimate(self):
        """(seconds per frame, seconds left): until the body lands, from its own first frames
        times the landing's extra cost (cost.warmup_estimate) once they ran; after that, from
        the recent frames; before either, from this machine's calibration."""
        frames_left = self.settings.frame_count - self.frame
        if not self.landed():
            warm = cost.warmup_estimate(self.frame_seconds)
            if warm is not None:
                return warm, warm * frames_left
        running = cost.running_estimate(self.frame_seconds, frames_left)
        if running is not None:
            return running
        per_frame = cost.CALIBRATION.seconds_per_frame(self.vertex_count, self.settings.material.use_self_collision)
        return per_frame, per_frame * (self.settings.frame_count - self.frame)

    def progress_line(self):
        per_frame, left = self.estimate()
        return (f"frame {self.frame}/{self.settings.frame_count}, {per_frame:.2g} s/frame, "
                f"~{cost.format_duration(left)} left")

    def _refuse_too_large(self, source, vertex_count):
        limit = self.settings.max_body_vertices
        if vertex_count > limit:
            seconds = cost.CALIBRATION.estimate_s(vertex_count, self.settings.frame_count,
                                                  self.settings.material.use_self_collision)
            raise ValueError(f"'{source.name}' has {vertex_count:,} vertices (limit {limit:,}): its soft body would take "
                             f"about {cost.format_duration(seconds)}; drop it at a vertex budget instead")

    def _show(self):
        window = self.context.window or (self.context.window_manager.windows[0] if self.context.window_manager.windows else None)
        if window is None:
            raise RuntimeError("the drop test needs a Blender window to evaluate its scene in")
        self._window = window
        self._previous_scene = window.scene
        # Blender evaluates, and so simulates, only a scene that a window shows: stepping
        # the frames of a scene no window shows leaves the soft body at rest.
        window.scene = self.scene

    def restore(self):
        """Give the window its scene back (the drop-test scene stays, its cache in memory)."""
        if self._window is not None and self._previous_scene is not None:
            try:
                self._window.scene = self._previous_scene
            except ReferenceError:
                pass
        self._window = None

    def step(self, context=None):
        """Simulate and measure the next frame; returns the fraction of frames done.

        A modal operator passes the context of its current call: Blender's context must not
        be kept across operator calls.
        """
        context = context or self.context
        self.frame += 1
        start = time.perf_counter()
        cpu_start = time.process_time()
        # Frames must be stepped in order: the soft body integrates from the previous one.
        self.scene.frame_set(self.frame)
        depsgraph = context.evaluated_depsgraph_get()
        solved = time.perf_counter()
        self.frame_cpu_seconds.append(time.process_time() - cpu_start)
        self.timing["solver_s"] += solved - start
        self.frame_seconds.append(solved - start)
        for body in self.bodies:
            positions = body.read_world_positions(depsgraph)
            read = time.perf_counter()
            body.measurer.measure(positions)
            measured = time.perf_counter()
            self.timing["read_s"] += read - solved
            self.timing["measure_s"] += measured - read
            solved = measured
        if all(body.measurer.rows[-1][-1] == 0.0 for body in self.bodies):
            # NaN never recovers: the remaining frames are NaN too, without the solver's cost.
            self.stopped_at_frame = self.frame
            nan_positions = np.full((1, 3), np.nan, dtype=np.float32)
            while self.frame < self.settings.frame_count:
                self.frame += 1
                for body in self.bodies:
                    body.measurer.measure(nan_positions)
        return self.frame / self.settings.frame_count

    def run(self, progress=None):
        """All frames; `progress(test)` is called after every frame and may return False to
        cancel (run returns False then)."""
        while not self.done:
            self.step()
            if progress is not None and progress(self) is False:
                return False
        return True

    def finish(self):
        """The report as a dict (JSON-ready)."""
        start = time.perf_counter()
        results = []
        series = []
        for body in self.bodies:
            result, body_series = body.result(self.settings)
            results.append(result)
            series.append(body_series)
        report = {
            "format": REPORT_FORMAT,
            "object": self.source.name,
            "scene": self.scene.name,
            "blender_version": bpy.app.version_string,
            "settings": self.settings.to_dict(),
            "body_size_m": BODY_SIZE_M,
            "frame_times_s": [f / self.settings.fps for f in range(self.settings.frame_count)],
            "stopped_at_frame": self.stopped_at_frame,
            "tested": results[0],
            "passed": results[0]["verdict"]["passed"],
            "status": results[0]["verdict"]["status"],
            "reason": results[0]["verdict"]["reason"],
            "cost": self._cost(),
        }
        if len(results) > 1:
            comparison = measure.compare_trajectories(series[0], series[1])
            comparison["bounce_count_difference"] = results[0]["summary"]["bounce_count"] - results[1]["summary"]["bounce_count"]
            report["reference"] = results[1]
            report["comparison"] = comparison
        self.timing["report_s"] += time.perf_counter() - start
        report["timing"] = dict(self.timing)
        return finite_only(report)

    def _cost(self):
        """Estimated against measured solver time, and this run recorded as the calibration."""
        simulated = len(self.frame_seconds)
        measured_per_frame = sum(self.frame_seconds) / simulated if simulated else None
        warm = cost.warmup_estimate(self.frame_seconds)
        self_collision = self.settings.material.use_self_collision
        result = {
            "vertices": self.vertex_count,
            "frames_simulated": simulated,
            "estimated_before_s": self.estimate_before_s,
            # From the body's own first frames (cost.warmup_estimate), wall and CPU seconds.
            "estimated_after_warmup_s_per_frame": warm,
            "estimated_after_warmup_cpu_s_per_frame": cost.warmup_estimate(self.frame_cpu_seconds),
            "measured_s_per_frame": measured_per_frame,
            "measured_s": sum(self.frame_seconds),
            # Per frame: the solver's cost climbs as the body speeds up and lands, then falls as
            # it settles, so the mean alone hides where a long run spends its time.
            "frame_seconds": list(self.frame_seconds),
            "frame_cpu_seconds": list(self.frame_cpu_seconds),
            "cpu_share": (sum(self.frame_cpu_seconds) / sum(self.frame_seconds) if sum(self.frame_seconds) > 0 else None),
            "estimated_before_s_per_frame": (self.estimate_before_s / self.settings.frame_count
                                             if self.estimate_before_s is not None else None),
            "measured_s_per_frame_per_vertex2": (measured_per_frame / self.vertex_count ** 2
                                                 if simulated and self.vertex_count else None),
            # What the estimate before the run was made of: the figure per vertex^exponent (CPU
            # seconds), the fixed part, the share of the CPU and this process's warm-up, so a
            # run's estimate can be replayed (bench/droptest/replay_estimate.py).
            "model": {"exponent": cost.EXPONENT[bool(self_collision)], "figure": self.estimate_figure,
                      "overhead_s": cost.CALIBRATION.overhead_s, "share": self.estimate_share,
                      "figure_measured": self.estimate_measured,
                      "warm_up": cost.CALIBRATION.warm_up.get(bool(self_collision))},
        }
        # A run cut short by a blow-up costs nothing per frame: it would calibrate nothing.
        if self.stopped_at_frame is None:
            cost.CALIBRATION.record(self.vertex_count, self.frame_seconds, self_collision, self.frame_cpu_seconds)
        return result

    def discard(self):
        """Remove the drop-test scene (after a cancel or a failure)."""
        self.restore()
        if self.scene is not None:
            try:
                drop_scene.remove_drop_scene(self.scene)
            except ReferenceError:  # already deleted by the artist
                pass
            self.scene = None
        self.bodies = []
