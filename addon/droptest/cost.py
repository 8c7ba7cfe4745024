"""What a drop test costs on this machine: seconds of Blender's soft-body solver per vertex
and frame, measured, not assumed. No bpy.

Why measured: the solver's cost depends on the machine, its load, self collision and the
body (its adaptive step takes more sub-steps as the body speeds up and touches the floor),
so a fixed constant was 10x off (0.18 ms per vertex-frame assumed; 2.0 ms measured on a
2,562-vertex body with self collision, 2-core AMD EPYC, bpy 5.0.1). Every finished run
records its measured cost here, per self-collision setting, and the next estimate before a
run uses it; during a run the estimate is the recent frames' cost times the frames left.
"""
from dataclasses import dataclass, field

# Before anything was measured in this Blender process: the 2,562-vertex figure above (self
# collision on) and a 980-vertex voxel remesh without it (about 2.5 s per frame once falling,
# 2.6 ms per vertex-frame; same machine). Used only until a run on this machine replaces it.
DEFAULT_SECONDS_PER_VERTEX_FRAME = {True: 2.0e-3, False: 2.6e-3}

# Frames measured before a running estimate is given, and how many recent frames it averages:
# the solver's cost per frame climbs as the body falls faster, then settles after contact.
WARMUP_FRAMES = 2
RECENT_FRAMES = 4


@dataclass
class Calibration:
    """Seconds per vertex-frame by self-collision setting, and whether each was measured."""

    seconds_per_vertex_frame: dict = field(default_factory=lambda: dict(DEFAULT_SECONDS_PER_VERTEX_FRAME))
    measured: dict = field(default_factory=lambda: {True: False, False: False})

    def estimate_s(self, vertices, frames, self_collision):
        return self.seconds_per_vertex_frame[bool(self_collision)] * vertices * frames

    def record(self, vertices, frame_seconds, self_collision):
        """Take a finished run's measured cost as this machine's figure."""
        if vertices <= 0 or not frame_seconds:
            return
        self.seconds_per_vertex_frame[bool(self_collision)] = sum(frame_seconds) / (len(frame_seconds) * vertices)
        self.measured[bool(self_collision)] = True

    def describe(self, vertices, frames, self_collision):
        """One line for the panel: the estimate and where its figure comes from."""
        seconds = self.estimate_s(vertices, frames, self_collision)
        per_frame = seconds / frames if frames else 0.0
        source = "measured on this machine" if self.measured[bool(self_collision)] else "not yet measured here"
        return f"~{format_duration(seconds)} ({per_frame:.2g} s/frame, {source})"


CALIBRATION = Calibration()


def running_estimate(frame_seconds, frames_left):
    """(seconds per frame, seconds left) from the frames measured so far, or None during warm-up."""
    if len(frame_seconds) < WARMUP_FRAMES:
        return None
    recent = frame_seconds[-RECENT_FRAMES:]
    per_frame = sum(recent) / len(recent)
    return per_frame, per_frame * frames_left


def format_duration(seconds):
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
