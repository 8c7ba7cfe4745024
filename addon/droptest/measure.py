"""Per-frame measurements of a dropped soft body, and their summary. Pure numpy, no bpy.

Coordinates are world space with the floor plane at z = 0. Lengths in the results are
fractions of the body's size (its largest rest extent), so bodies of any scale compare.
"""
from dataclasses import dataclass

import numpy as np


def signed_volume(positions, triangles):
    """Enclosed volume of a triangle mesh (divergence theorem); negative if wound inward.

    Each triangle's (a, b, c) rows form a 3x3 matrix whose determinant is a . (b x c); one
    batched determinant is several times faster per frame than np.cross.
    """
    corners = positions.astype(np.float64, copy=False)[triangles]
    return float(np.linalg.det(corners).sum() / 6.0)


def edge_lengths(positions, edges):
    delta = positions[edges[:, 1]] - positions[edges[:, 0]]
    return np.sqrt(np.einsum("ij,ij->i", delta, delta))


@dataclass
class RestShape:
    """What every frame is compared with: the body as it hangs before the drop."""

    positions: np.ndarray  # (V, 3) float32, world space
    triangles: np.ndarray  # (T, 3) int32
    edges: np.ndarray  # (E, 2) int32
    size: float  # largest bounding-box extent
    height: float  # bounding-box extent along z
    drop_height: float  # lowest point above the floor, world units
    volume: float
    edge_lengths: np.ndarray

    @classmethod
    def from_mesh(cls, positions, triangles, edges):
        positions = np.ascontiguousarray(positions, dtype=np.float32)
        if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) == 0:
            raise ValueError("the body has no vertices")
        if len(triangles) == 0:
            raise ValueError("the body has no faces")
        if not np.isfinite(positions).all():
            raise ValueError("the body has non-finite vertex coordinates")
        extent = positions.max(axis=0) - positions.min(axis=0)
        size = float(extent.max())
        if not size > 0.0:
            raise ValueError("the body has zero size: all vertices coincide")
        lengths = edge_lengths(positions, edges)
        return cls(
            positions=positions,
            triangles=np.ascontiguousarray(triangles, dtype=np.int32),
            edges=np.ascontiguousarray(edges, dtype=np.int32),
            size=size,
            height=float(extent[2]),
            drop_height=float(positions[:, 2].min()),
            volume=signed_volume(positions, triangles),
            edge_lengths=lengths,
        )


# Names of the per-frame series, in the order `FrameMeasurer.measure` returns them.
SERIES = (
    "bottom",  # lowest vertex height / size (negative: below the floor)
    "top",  # highest vertex height / size
    "centroid_height",  # mean vertex height / size
    "penetration",  # depth of the lowest vertex below the floor / size (0 when above)
    "squash_ratio",  # height extent / rest height extent
    "volume_ratio",  # signed volume / rest volume
    "max_edge_stretch",  # longest edge / its rest length
    "max_speed",  # fastest vertex since the previous frame, sizes per second
    "extent_ratio",  # largest bounding-box extent / rest size
    "finite",  # 1 when every coordinate is finite
)


class FrameMeasurer:
    """Turns each frame's positions into one row of `SERIES`, frame by frame."""

    def __init__(self, rest, fps):
        self.rest = rest
        self.dt = 1.0 / fps
        # Degenerate rest edges (length 0) would give inf stretch for no physical reason.
        self._rest_lengths = np.where(rest.edge_lengths > 0.0, rest.edge_lengths, np.inf)
        self._previous = None
        self.rows = []

    def measure(self, positions):
        rest = self.rest
        size = rest.size
        finite = bool(np.isfinite(positions).all())
        if not finite:
            nan = float("nan")
            row = (nan, nan, nan, nan, nan, nan, nan, nan, nan, 0.0)
            self.rows.append(row)
            self._previous = None
            return row
        z = positions[:, 2]
        bottom = float(z.min())
        top = float(z.max())
        extent = positions.max(axis=0) - positions.min(axis=0)
        volume_ratio = signed_volume(positions, rest.triangles) / rest.volume if rest.volume != 0.0 else float("nan")
        stretch = float((edge_lengths(positions, rest.edges) / self._rest_lengths).max()) if len(rest.edges) else 1.0
        if self._previous is None:
            speed = 0.0
        else:
            speed = float(np.sqrt(((positions - self._previous) ** 2).sum(axis=1).max())) / self.dt / size
        self._previous = positions.copy()
        row = (
            bottom / size,
            top / size,
            float(z.mean()) / size,
            max(0.0, -bottom) / size,
            (top - bottom) / rest.height if rest.height > 0.0 else float("nan"),
            volume_ratio,
            stretch,
            speed,
            float(extent.max()) / size,
            1.0,
        )
        self.rows.append(row)
        return row

    def series(self):
        table = np.array(self.rows, dtype=np.float64).reshape(-1, len(SERIES))
        return {name: table[:, i] for i, name in enumerate(SERIES)}


def find_bounces(bottom, contact_height, min_bounce_height):
    """Airborne phases of the lowest point after its first floor contact.

    Returns a list of (peak_frame_index, peak_height) with heights in sizes. A phase counts
    when the lowest point rises at least `min_bounce_height` above `contact_height`.
    """
    touching = bottom <= contact_height
    if not touching.any():
        return []
    bounces = []
    index = int(np.argmax(touching))
    count = len(bottom)
    while index < count:
        while index < count and touching[index]:
            index += 1
        start = index
        while index < count and not touching[index]:
            index += 1
        if index > start:
            peak = start + int(np.argmax(bottom[start:index]))
            if bottom[peak] >= contact_height + min_bounce_height:
                bounces.append((peak, float(bottom[peak])))
    return bounces


def _finite_or_none(value):
    value = float(value)
    return value if np.isfinite(value) else None


def settle_index(bottom, first_contact, contact_height, min_bounce_height, window):
    """Index of the frame from which the lowest point stays on the floor to the end of the
    run (never rising `min_bounce_height` above `contact_height` again), or None when the
    body is still airborne or bouncing, or has been down for fewer than `window` frames."""
    if first_contact is None:
        return None
    airborne = np.flatnonzero(bottom[first_contact:] > contact_height + min_bounce_height)
    start = first_contact if len(airborne) == 0 else first_contact + int(airborne[-1]) + 1
    return start if len(bottom) - start >= window else None


def summarize(series, rest, thresholds):
    """Scalar results of one run, in sizes and ratios; None where a value is undefined.

    Contract: every number returned is finite (None otherwise). Only the frames before the
    solver blew up (the first NaN, or a bounding box past `explosion_extent_factor`) are
    measured: after a blow-up positions mean nothing, and a bounce "height" of 1e11 sizes is
    the blow-up, not a bounce.
    """
    finite = series["finite"] > 0.5
    runaway = np.nan_to_num(series["extent_ratio"], nan=np.inf) > thresholds.explosion_extent_factor
    bad = (~finite) | runaway
    exploded = bool(bad.any())
    first_bad = int(np.argmax(bad)) if exploded else None
    count = len(finite)
    measured = count if first_bad is None else first_bad
    valid = np.zeros(count, dtype=bool)
    valid[:measured] = True
    drop = rest.drop_height / rest.size
    bottom = series["bottom"][:measured]
    t = thresholds
    bounces = find_bounces(bottom, t.contact_height, t.min_bounce_height)
    contact = np.flatnonzero(bottom <= t.contact_height)
    first_contact = int(contact[0]) if len(contact) else None
    settle = None if exploded else settle_index(bottom, first_contact, t.contact_height, t.min_bounce_height,
                                                t.rest_window_frames)
    # Comes to rest (motion stopped, not only on the floor): every vertex slower than
    # `rest_speed` over the last window, after the settling frame.
    at_rest = False
    rest_frame = None
    if settle is not None:
        speed = series["max_speed"][settle:]
        moving = ~(speed < t.rest_speed)
        tail = moving[-t.rest_window_frames:]
        at_rest = bool(len(tail) == t.rest_window_frames and not tail.any())
        if at_rest:
            rest_frame = settle + (int(len(moving) - np.argmax(moving[::-1])) if moving.any() else 0)

    def over_valid(fn, name):
        values = series[name][valid]
        return _finite_or_none(fn(values)) if len(values) else None

    def last_valid(name):
        return _finite_or_none(series[name][measured - 1]) if measured else None

    def frame(index):  # scene frame of a series index (the first measured frame is frame 1)
        return None if index is None else index + 1

    return {
        "frames": int(count),
        "frames_measured": int(measured),
        "exploded": exploded,
        "first_invalid_frame_index": first_bad,
        "first_invalid_frame": frame(first_bad),
        "max_penetration": over_valid(np.max, "penetration"),
        "lowest_bottom": over_valid(np.min, "bottom"),
        "lowest_top": over_valid(np.min, "top"),
        "lowest_centroid_height": over_valid(np.min, "centroid_height"),
        "final_bottom": last_valid("bottom"),
        "min_squash_ratio": over_valid(np.min, "squash_ratio"),
        "final_squash_ratio": None if exploded else last_valid("squash_ratio"),
        "min_volume_ratio": over_valid(np.min, "volume_ratio"),
        "max_volume_ratio": over_valid(np.max, "volume_ratio"),
        "final_volume_ratio": None if exploded else last_valid("volume_ratio"),
        "max_edge_stretch": over_valid(np.max, "max_edge_stretch"),
        "first_contact_frame_index": first_contact,
        "contact_frame": frame(first_contact),
        "settle_frame_index": settle,
        "settle_frame": frame(settle),
        "settled": settle is not None,
        "bounce_count": len(bounces),
        "bounce_heights": [height for _, height in bounces],
        "bounce_frame_indices": [index for index, _ in bounces],
        "bounce_frames": [index + 1 for index, _ in bounces],
        "max_bounce_ratio": (max(h for _, h in bounces) / drop) if bounces and drop > 0 else 0.0,
        "comes_to_rest": at_rest,
        "rest_frame_index": rest_frame,
        "final_max_speed": None if exploded else last_valid("max_speed"),
        "drop_height": drop,
    }


def compare_trajectories(series, reference):
    """How far two runs' trajectories differ, frame by frame over their common frames."""
    count = min(len(series["centroid_height"]), len(reference["centroid_height"]))

    def rms(name):
        diff = series[name][:count] - reference[name][:count]
        diff = diff[np.isfinite(diff)]
        return float(np.sqrt(np.mean(diff**2))) if len(diff) else None

    def max_abs(name):
        diff = np.abs(series[name][:count] - reference[name][:count])
        diff = diff[np.isfinite(diff)]
        return float(diff.max()) if len(diff) else None

    return {
        "frames_compared": int(count),
        "rms_centroid_height": rms("centroid_height"),
        "max_centroid_height": max_abs("centroid_height"),
        "rms_bottom": rms("bottom"),
        "rms_volume_ratio": rms("volume_ratio"),
        "max_volume_ratio": max_abs("volume_ratio"),
        "rms_squash_ratio": rms("squash_ratio"),
    }
