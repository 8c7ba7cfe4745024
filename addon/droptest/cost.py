"""What a drop test costs on this machine: seconds of Blender's soft-body solver per frame,
measured, not assumed. No bpy.

Why measured: the solver's cost depends on the machine, its load, self collision and the
body (its adaptive step takes more sub-steps as the body speeds up and touches the floor),
so a fixed constant was 10x off (0.18 ms per vertex-frame assumed; 2.0 ms measured on a
2,562-vertex body with self collision).

How it grows with the vertex count depends on self collision (EXPONENT):
- With self collision, with the square of the count: Blender tests every pair of vertices
  per force evaluation. 72-frame drops of icospheres took 17 ms, 0.32 s and 5.1 s per frame
  at 162, 642 and 2,562 vertices (6.5e-7, 7.8e-7 and 7.8e-7 s per vertex squared; bpy 5.0.1,
  2-core AMD EPYC).
- Without it (the default, settings.py), as vertices^1.65: springs per edge and floor
  collision per vertex, times the solver's adaptive steps, which grow as the points get
  lighter (the body's mass is spread over its points: 0.04 kg each at 10,000 vertices) and the
  edges shorter. At Blender's 1 kg per point it had been vertices^1.25 (48-frame budget drops,
  2026-12-22). With the body mass, fitted on the UV sphere's 72-frame budget drops (400 to
  2,000 vertices, 2026-12-22, bench/droptest/replay_estimate.py --fit-exponent uv): 1.65; the
  vase bodies it was not fitted on came out at 0.69-1.87 of the measured time, the body itself
  being the difference (at 1,000 vertices the reference mesh's body costs 0.29 CPU s per frame,
  the reconstruction's 0.38 and the UV sphere's 0.58). The estimate from the body's own frames
  (warmup_estimate) takes over from frame 11.
So the figure kept is CPU seconds per frame per vertex^EXPONENT. Every finished run records
its measured figure here, per self-collision setting, and the next estimate before a run
uses it; before the first run of a process a short warm-up (a 162-vertex sphere through its
landing) measures it. During a run the estimate is the recent frames' cost times the frames
left.

What keeps the figure robust:
- A frame also costs a fixed part that does not grow with the body (depsgraph evaluation,
  the floor's collision data): at 162 vertices it is a noticeable share of the frame, and
  counted as vertex-squared cost it would be multiplied by (V / 162)^2 at a large body (V / 162
  without self collision). The
  warm-up measures it on the scene without the body, and the figure is what remains.
- A run too short to reach the landing (fewer than WARMUP_DROP_FRAMES frames) measured only
  the cheap falling frames, and is not recorded.
- The figure pools the last RECORDED_RUNS recorded runs (their seconds over their frames x
  vertices^2), so one run disturbed by a load spike on a shared machine does not decide it.
- The figure is CPU seconds (every thread of the process), not wall seconds, and the estimate
  divides it by the share of the CPU the solver had in the latest measured frames (CPU over
  wall seconds): the solver's work per vertex squared is a property of Blender and the
  machine, while the share is what a shared machine's load moves. Measured 2026-12-22 on a
  2-core AMD EPYC VM (bench/droptest/RESULTS.md): 0.9-1.5e-6 CPU s per vertex squared for
  icospheres and budget bodies from 162 to 5,003 vertices in one process (no trend with the
  size), while the same frames' wall figure moved with the share (0.13-0.39 of a core at
  load 8-29). A 5,048-vertex estimate 1.44x the measured wall time per frame came from a
  warm-up at 30% of a core before a drop at 60-75%: a wall figure carried that over; the
  CPU figure does not, and the share is measured afresh by every run.
"""
from dataclasses import dataclass, field

# The power of the vertex count that a frame's cost grows with, by self-collision setting.
EXPONENT = {True: 2, False: 1.65}

# Before anything was measured in this Blender process: the figure above (self collision on,
# per vertex squared) and, without it, the 980-vertex budget body of the UV sphere (0.581 CPU s
# per frame, 2026-12-22, 0.41 kg per point: 0.581 / 980^1.65 = 6.7e-6), taken as CPU seconds at
# a whole core (share 1.0). Used only until a run on this machine replaces them.
DEFAULT_CPU_SECONDS_PER_FRAME = {True: 7.8e-7, False: 6.7e-6}

# The warm-up before a process's first estimate (run.DropTest.warm_up): a small body dropped
# this many frames, through its landing at frame ~22 (the dearest frames).
WARMUP_DROP_FRAMES = 26
# The warm-up body, by self-collision setting: 0 drops a 162-vertex icosphere as it is (1-3 s
# with self collision); a budget drops the budget path's body of a UV sphere at that many
# vertices. Without self collision the icosphere is no guide to the bodies the drop test
# drops: 6.8e-5 CPU s per vertex-frame at 162 vertices and 1.2e-4 at 642, against 2.2-2.9e-4
# for the budget bodies of the UV sphere and both vases at 400 vertices (2026-12-22,
# bench/droptest/RESULTS.md), so its figure put the first estimate of a process at 0.14-0.30 of
# the measured time. The 408-vertex UV-sphere body costs about 3 CPU s over its 26 frames.
WARMUP_BUDGET = {True: 0, False: 400}
# Frames of the warm-up scene without its body, to measure the fixed part of a frame.
OVERHEAD_FRAMES = 5
# Recorded runs pooled into the figure, newest first.
RECORDED_RUNS = 3

# Frames measured before a running estimate is given, and how many recent frames it averages:
# the solver's cost per frame climbs as the body falls faster, then settles after contact.
# Neither counts the first frame: it is the point cache's start frame, which Blender does not
# integrate (0.1 s against 1.6-2.0 s for each later frame of a 642-vertex body), so counting
# it halved the first running estimate ("~4 min left" 2 frames into a 35-minute drop).
WARMUP_FRAMES = 2
RECENT_FRAMES = 4

# The estimate from the body's own first frames (warmup_estimate), shown from frame
# BODY_WARMUP_SKIP + BODY_WARMUP_FRAMES + 1 until the body lands: the mean seconds of
# BODY_WARMUP_FRAMES integrated frames after the first BODY_WARMUP_SKIP, times LANDING_FACTOR.
# Why skip: Blender's auto step sizes its steps by the points' velocities, so the first frames
# of the fall, started at rest, are cheap: the 442-vertex vase body at 1 kg per point took
# 0.006-0.03 CPU s for frames 2-7, then 0.085-0.098 for every later falling frame; the
# 1,985-vertex body at 0.2 kg 0.11 and 0.02 for frames 2 and 3, then 0.78-1.0. Why a factor:
# the landing and the rebound cost more steps than the fall. The factor is the median, over the
# UV sphere's budget drops only, of the whole drop's mean CPU seconds per integrated frame over
# the window's; the vase bodies judge it (bench/droptest/replay_warmup.py, RESULTS.md,
# 2026-12-22).
BODY_WARMUP_SKIP = 6
BODY_WARMUP_FRAMES = 4
LANDING_FACTOR = 1.08


@dataclass
class Calibration:
    """CPU seconds per frame: a fixed part plus a part per vertex^EXPONENT (squared with self
    collision, linear without), by self-collision setting, and whether each was measured on this machine; and the share of the CPU (CPU
    over wall seconds) the solver had in the latest measured frames, which turns them into
    the wall seconds the estimate shows."""

    # CPU seconds per frame per vertex^EXPONENT[setting].
    figure: dict = field(default_factory=lambda: dict(DEFAULT_CPU_SECONDS_PER_FRAME))
    measured: dict = field(default_factory=lambda: {True: False, False: False})
    # CPU seconds of a frame that do not depend on the body (measured by the warm-up).
    overhead_s: float = 0.0
    # The recorded runs pooled into figure: (CPU seconds net of overhead, frames x vertices^EXPONENT).
    runs: dict = field(default_factory=lambda: {True: [], False: []})
    # CPU seconds per wall second of the latest measured frames (1.0 until measured, which the
    # default figures assume).
    share: float = 1.0
    # The last warm-up's frames (wall and CPU seconds), by self-collision setting, for reports.
    warm_up: dict = field(default_factory=dict)

    def cpu_seconds_per_frame(self, vertices, self_collision):
        return self.overhead_s + self.figure[bool(self_collision)] * size(vertices, self_collision)

    def seconds_per_frame(self, vertices, self_collision):
        """Wall seconds per frame at the latest measured share of the CPU."""
        return self.cpu_seconds_per_frame(vertices, self_collision) / self.share

    def estimate_s(self, vertices, frames, self_collision):
        return self.seconds_per_frame(vertices, self_collision) * frames

    def record(self, vertices, frame_seconds, self_collision, frame_cpu_seconds=None):
        """Take a run's measured frames into this machine's figure: `frame_seconds` wall,
        `frame_cpu_seconds` CPU seconds (None: the wall seconds stand for both). Returns
        whether the figure took it: runs shorter than the landing, or with no vertices, are
        not; the share is taken from any run of two frames or more."""
        cpu = list(frame_seconds if frame_cpu_seconds is None else frame_cpu_seconds)
        wall = sum(frame_seconds[1:])
        if len(cpu) > 2 and wall > 0.0 and sum(cpu[1:]) > 0.0:
            # Frame 1 (the cache's start frame, not integrated) left out, as in running_estimate.
            self.share = sum(cpu[1:]) / wall
        if vertices <= 0 or len(cpu) < WARMUP_DROP_FRAMES:
            return False
        net = max(sum(cpu) - self.overhead_s * len(cpu), 0.1 * sum(cpu))
        runs = self.runs[bool(self_collision)]
        runs.insert(0, (net, len(cpu) * size(vertices, self_collision)))
        del runs[RECORDED_RUNS:]
        self.figure[bool(self_collision)] = sum(r[0] for r in runs) / sum(r[1] for r in runs)
        self.measured[bool(self_collision)] = True
        return True

    def describe(self, vertices, frames, self_collision):
        """One line for the panel: the estimate and where its figure comes from."""
        seconds = self.estimate_s(vertices, frames, self_collision)
        per_frame = seconds / frames if frames else 0.0
        source = "measured on this machine" if self.measured[bool(self_collision)] else "not yet measured here"
        return f"~{format_duration(seconds)} ({per_frame:.2g} s/frame, {source})"


def size(vertices, self_collision):
    """What a frame's cost is proportional to: vertices^EXPONENT[self_collision]."""
    return float(vertices) ** EXPONENT[bool(self_collision)]


CALIBRATION = Calibration()


def running_estimate(frame_seconds, frames_left):
    """(seconds per frame, seconds left) from the frames measured so far (frame_seconds[0] is
    the start frame, not integrated, and left out), or None during warm-up."""
    integrated = frame_seconds[1:]
    if len(integrated) < WARMUP_FRAMES:
        return None
    recent = integrated[-RECENT_FRAMES:]
    per_frame = sum(recent) / len(recent)
    return per_frame, per_frame * frames_left


def warmup_estimate(frame_seconds):
    """Seconds per frame for the whole drop from its own first frames (frame_seconds[0] is the
    start frame, not integrated), or None before BODY_WARMUP_SKIP + BODY_WARMUP_FRAMES
    integrated frames were measured."""
    window = frame_seconds[1 + BODY_WARMUP_SKIP:1 + BODY_WARMUP_SKIP + BODY_WARMUP_FRAMES]
    if len(window) < BODY_WARMUP_FRAMES:
        return None
    return LANDING_FACTOR * sum(window) / len(window)


def format_duration(seconds):
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
