"""Procedural closed shapes of known genus 1-5, each fully determined by its kind and seed.

The shapes that test whether a reconstruction keeps a shape's holes. Six families, Y-up:
- torus: a superellipse section swept around an elliptical ring, with an R/r ratio from
  1.3 (fat, small hole) to 6 (thin ring) and an optional half or full twist of the section
  (a twisted ring); genus 1; a parametric grid, periodic in both directions;
- knot: a round or elliptical tube around a (2,3), (2,5) or (3,2) torus knot (trefoil,
  cinquefoil), its radius a fraction of the closest approach of two strands; genus 1;
- plate: a rounded slab pierced by 2-5 round holes of mixed sizes; genus = holes;
- mug: a cup with one or two handles, thin or thick; genus = handles;
- frame: a rounded picture or window frame of 1x1, 1x2, 1x3 or 2x2 panes; genus = panes;
- pretzel: 2 or 3 rings fused side by side; genus = rings.

The last four are implicit solids (a signed distance built from rounded boxes, cylinders and
tori) turned into a mesh here without any meshing library: the voxels inside the solid are
made well-composed (no two voxels, inside or outside, meet at only an edge or a corner), so
the boundary between inside and outside voxels is a closed 2-manifold with the solid's genus;
its vertices are then moved onto the zero level set by Newton steps. The data build checks each
mesh (closed, one shell, the stated genus; with `meshflow check` also no self-intersection)
and `generate` draws new parameters (attempt 1, 2, ...) until one passes.

Only the points sampled from these meshes are stored, so the meshes' triangle shapes do not
matter; their surfaces do.
"""

from __future__ import annotations

import numpy as np

from geometry import TriangleSoup

KINDS = ("torus", "knot", "plate", "mug", "frame", "pretzel")


def _rotation(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def _orient_outward(soup: TriangleSoup) -> TriangleSoup:
    a, b, c = (soup.vertices[soup.triangles[:, k]] for k in range(3))
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        return TriangleSoup(soup.vertices, soup.triangles[:, ::-1])
    return soup


def _superellipse(theta: np.ndarray, radii, exponent: float) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(theta), np.sin(theta)
    return radii[0] * np.sign(c) * np.abs(c) ** (2 / exponent), radii[1] * np.sign(s) * np.abs(s) ** (2 / exponent)


def _periodic_tube(rings: np.ndarray, shift: int = 0) -> TriangleSoup:
    """Quads between consecutive rings (n, m, 3) of a closed tube, the last ring joined to
    the first with its vertex j meeting the first ring's vertex j + shift."""
    n, m, _ = rings.shape
    faces = []
    for i in range(n):
        nxt = (i + 1) % n
        for j in range(m):
            j2 = (j + 1) % m
            a, b = i * m + j, i * m + j2
            if nxt == 0:
                c_, d = (j + shift) % m, (j2 + shift) % m
            else:
                c_, d = nxt * m + j, nxt * m + j2
            faces += [(a, b, d), (a, d, c_)]
    return _orient_outward(TriangleSoup(rings.reshape(-1, 3), np.array(faces)))


def torus(rng: np.random.Generator) -> tuple[TriangleSoup, dict]:
    ratio = float(rng.choice([rng.uniform(1.3, 2.0), rng.uniform(2.0, 3.5), rng.uniform(3.5, 6.0)]))
    minor = 1.0 / ratio
    # The ring's aspect in its plane; its tightest bend (radius aspect^2) stays wider than the
    # section, so the tube does not cross itself there.
    ellipse = rng.uniform(min(1.0, max(0.6, np.sqrt(minor / 0.85))), 1.0)
    section = np.array([1.0, rng.uniform(0.4, 1.0)]) * minor
    exponent = float(rng.choice([2.0, rng.uniform(1.3, 5.0)]))
    half_twists = int(rng.choice([0, 0, 1, 2]))
    n, m = 160, 48
    u = np.arange(n) / n * 2 * np.pi
    v = np.arange(m) / m * 2 * np.pi
    # The section turns by half_twists * pi over the ring; it is symmetric under a half turn,
    # so the last ring meets the first with its vertices shifted by half_twists * m / 2.
    sx, sy = _superellipse(v[None, :] + 0.0 * u[:, None], section, exponent)
    angle = half_twists * 0.5 * u[:, None]
    rx = np.cos(angle) * sx - np.sin(angle) * sy
    ry = np.sin(angle) * sx + np.cos(angle) * sy
    centre = np.stack([np.cos(u), np.zeros(n), ellipse * np.sin(u)], axis=1)
    tangent = np.stack([-np.sin(u), np.zeros(n), ellipse * np.cos(u)], axis=1)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    up = np.array([0.0, 1.0, 0.0])
    outward = np.cross(tangent, up)
    rings = centre[:, None, :] + rx[..., None] * outward[:, None, :] + ry[..., None] * up
    soup = _periodic_tube(rings, shift=(half_twists * m // 2) % m)
    soup = soup.transformed(_rotation(0, rng.uniform(-0.6, 0.6)) @ _rotation(1, rng.uniform(0, np.pi)))
    params = {"genus": 1, "major_over_minor": round(ratio, 4), "section_exponent": round(exponent, 4),
              "section_aspect": round(float(section[1] / section[0]), 4), "ring_aspect": round(float(ellipse), 4),
              "half_twists": half_twists}
    return soup, params


def knot(rng: np.random.Generator) -> tuple[TriangleSoup, dict]:
    p, q = [(2, 3), (2, 5), (3, 2)][int(rng.integers(3))]
    a = rng.uniform(0.3, 0.5)
    n, m = 600, 24
    t = np.arange(n) / n * 2 * np.pi
    r = 1.0 + a * np.cos(q * t)
    curve = np.stack([r * np.cos(p * t), a * np.sin(q * t), r * np.sin(p * t)], axis=1)
    # Closest approach of two strands (points more than 1/20 of the curve apart along it).
    d = np.linalg.norm(curve[:, None, :] - curve[None, :, :], axis=2)
    gap = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :])
    gap = np.minimum(gap, n - gap)
    closest = float(d[gap > n // 20].min())
    tangent = np.roll(curve, -1, axis=0) - np.roll(curve, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    curvature = np.linalg.norm(np.roll(tangent, -1, axis=0) - np.roll(tangent, 1, axis=0), axis=1) / (
        np.linalg.norm(np.roll(curve, -1, axis=0) - np.roll(curve, 1, axis=0), axis=1))
    fraction = rng.uniform(0.35, 0.8)
    radius = min(fraction * closest / 2, 0.6 / curvature.max())
    aspect = float(rng.choice([1.0, rng.uniform(0.6, 1.0)]))
    # A parallel-transported frame, its closing twist spread evenly over the curve.
    normals = np.zeros_like(curve)
    seed_axis = np.array([0.0, 1.0, 0.0]) if abs(tangent[0, 1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normals[0] = np.cross(tangent[0], seed_axis)
    normals[0] /= np.linalg.norm(normals[0])
    for i in range(1, n):
        v = normals[i - 1] - tangent[i] * (normals[i - 1] @ tangent[i])
        normals[i] = v / np.linalg.norm(v)
    end = normals[-1] - tangent[0] * (normals[-1] @ tangent[0])
    end /= np.linalg.norm(end)
    twist = np.arctan2(np.cross(end, normals[0]) @ tangent[0], end @ normals[0])
    binormals = np.cross(tangent, normals)
    spread = twist * np.arange(n) / n
    normals, binormals = (np.cos(spread)[:, None] * normals + np.sin(spread)[:, None] * binormals,
                          -np.sin(spread)[:, None] * normals + np.cos(spread)[:, None] * binormals)
    theta = np.arange(m) / m * 2 * np.pi
    rings = (curve[:, None, :] + radius * np.cos(theta)[None, :, None] * normals[:, None, :]
             + radius * aspect * np.sin(theta)[None, :, None] * binormals[:, None, :])
    soup = _periodic_tube(rings)
    soup = soup.transformed(_rotation(0, rng.uniform(-0.5, 0.5)) @ _rotation(1, rng.uniform(0, 2 * np.pi)))
    params = {"genus": 1, "knot": [p, q], "tube_radius": round(radius, 4), "tube_aspect": round(aspect, 4),
              "strand_gap_fraction": round(fraction, 4)}
    return soup, params


# --- implicit solids -----------------------------------------------------------------------

def _sd_round_box(p, half, r):
    q = np.abs(p) - (np.asarray(half) - r)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(q.max(axis=-1), 0.0) - r


def _sd_cylinder(p, axis: int, radius: float, half_length: float):
    others = [k for k in range(3) if k != axis]
    radial = np.linalg.norm(p[..., others], axis=-1) - radius
    along = np.abs(p[..., axis]) - half_length
    outside = np.linalg.norm(np.stack([np.maximum(radial, 0), np.maximum(along, 0)], axis=-1), axis=-1)
    return outside + np.minimum(np.maximum(radial, along), 0.0)


def _sd_torus(p, axis: int, major: float, minor: float):
    others = [k for k in range(3) if k != axis]
    ring = np.linalg.norm(p[..., others], axis=-1) - major
    return np.sqrt(ring**2 + p[..., axis] ** 2) - minor


def _smooth_union(a, b, k):
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _smooth_subtract(a, b, k):
    """a minus b, with a fillet of size k."""
    return -_smooth_union(-a, b, k)


def plate(rng: np.random.Generator):
    holes = int(rng.integers(2, 6))
    length, width = 1.0, rng.uniform(0.35, 0.7)
    thickness = rng.uniform(0.06, 0.2)
    rows = 1 if holes <= 3 or rng.random() < 0.4 else 2
    per_row = int(np.ceil(holes / rows))
    cell_x, cell_z = 2 * length / per_row, 2 * width / rows
    centres, radii = [], []
    for h in range(holes):
        row, col = divmod(h, per_row)
        cx = -length + cell_x * (col + 0.5)
        cz = -width + cell_z * (row + 0.5)
        limit = 0.5 * min(cell_x, cell_z) - 0.05
        radii.append(float(rng.uniform(0.25, 0.8) * limit))
        centres.append((cx, cz))

    def sdf(p):
        d = _sd_round_box(p, (length, thickness, width), min(0.5 * thickness, 0.08))
        for (cx, cz), r in zip(centres, radii):
            d = _smooth_subtract(d, _sd_cylinder(p - np.array([cx, 0.0, cz]), 1, r, 1.0), 0.02)
        return d

    params = {"genus": holes, "hole_radii": [round(r, 4) for r in radii], "thickness": round(thickness, 4),
              "rows": rows}
    bound = np.array([length, thickness, width]) + 0.05
    return sdf, -bound, bound, params


def mug(rng: np.random.Generator):
    handles = int(rng.choice([1, 1, 2]))
    radius, height = rng.uniform(0.4, 0.7), 1.0
    wall = rng.uniform(0.04, 0.1)
    thick = rng.random() < 0.5
    handle_minor = rng.uniform(0.08, 0.13) if thick else rng.uniform(0.035, 0.055)
    handle_major = rng.uniform(0.22, 0.35)
    handle_offset = radius + handle_major * rng.uniform(0.25, 0.55)

    def sdf(p):
        body = _sd_cylinder(p, 1, radius, height / 2)
        for side in range(handles):
            sign = 1.0 if side == 0 else -1.0
            ring = _sd_torus(p - np.array([sign * handle_offset, 0.0, 0.0]), 2, handle_major, handle_minor)
            body = _smooth_union(body, ring, 0.03)
        cavity = _sd_cylinder(p - np.array([0.0, wall + 0.5, 0.0]), 1, radius - wall, height / 2 + 0.5)
        return _smooth_subtract(body, cavity, 0.015)

    params = {"genus": handles, "handle": "thick" if thick else "thin", "handle_minor": round(handle_minor, 4),
              "wall": round(wall, 4), "radius": round(radius, 4)}
    reach = handle_offset + handle_major + handle_minor + 0.05
    bound = np.array([reach, height / 2 + 0.05, radius + 0.05])
    if handles == 1:
        lo = np.array([-radius - 0.05, -bound[1], -bound[2]])
    else:
        lo = -bound
    return sdf, lo, bound, params


def frame(rng: np.random.Generator):
    cols, rows = [(1, 1), (2, 1), (3, 1), (2, 2)][int(rng.integers(4))]
    half_w, half_h = 1.0, rng.uniform(0.5, 1.0)
    depth = rng.uniform(0.05, 0.25)
    border = rng.uniform(0.06, 0.2)
    bar = rng.uniform(0.04, 0.12)
    pane_w = (2 * half_w - 2 * border - (cols - 1) * bar) / cols
    pane_h = (2 * half_h - 2 * border - (rows - 1) * bar) / rows
    corner = rng.uniform(0.0, 0.4) * min(pane_w, pane_h) / 2

    def sdf(p):
        d = _sd_round_box(p, (half_w, half_h, depth), min(depth, 0.04))
        for i in range(cols):
            for j in range(rows):
                cx = -half_w + border + pane_w / 2 + i * (pane_w + bar)
                cy = -half_h + border + pane_h / 2 + j * (pane_h + bar)
                pane = _sd_round_box(p - np.array([cx, cy, 0.0]), (pane_w / 2, pane_h / 2, 1.0), max(corner, 1e-3))
                d = _smooth_subtract(d, pane, 0.015)  # a small fillet: no knife edges to project onto
        return d

    params = {"genus": cols * rows, "panes": [cols, rows], "border": round(border, 4), "bar": round(bar, 4),
              "depth": round(depth, 4)}
    bound = np.array([half_w, half_h, depth]) + 0.05
    return sdf, -bound, bound, params


def pretzel(rng: np.random.Generator):
    rings = int(rng.integers(2, 4))
    major = 1.0 / rings
    minor = major * rng.uniform(0.18, 0.4)
    spacing = 2 * major - 0.8 * minor
    lift = rng.uniform(0.0, 0.3) * minor

    def sdf(p):
        d = None
        for i in range(rings):
            x = (i - (rings - 1) / 2) * spacing
            y = lift * (1 if i % 2 else -1)
            ring = _sd_torus(p - np.array([x, y, 0.0]), 1, major, minor)
            d = ring if d is None else _smooth_union(d, ring, 0.3 * minor)
        return d

    params = {"genus": rings, "minor_over_major": round(minor / major, 4)}
    reach = (rings - 1) / 2 * spacing + major + minor + 0.05
    bound = np.array([reach, minor + lift + 0.05, major + minor + 0.05])
    return sdf, -bound, bound, params


IMPLICIT = {"plate": plate, "mug": mug, "frame": frame, "pretzel": pretzel}
PARAMETRIC = {"torus": torus, "knot": knot}


def _well_composed(inside: np.ndarray) -> np.ndarray:
    """`inside` with voxels added until no two voxels of the same value meet only at an edge
    or a corner (in any 2x2 square or 2x2x2 cube, inside or outside), which makes the boundary
    between inside and outside voxels a 2-manifold. Adds at most a few voxels on smooth shapes."""
    a = inside.copy()
    for _ in range(50):
        changed = False
        for u, v in [(0, 1), (0, 2), (1, 2)]:
            # 2x2 squares in the (u, v) plane with a diagonal pair of one value and the other
            # pair of the other value: fill the two empty voxels.
            s00 = [slice(None)] * 3
            def sl(du, dv):
                idx = [slice(None)] * 3
                idx[u] = slice(du, a.shape[u] - 1 + du)
                idx[v] = slice(dv, a.shape[v] - 1 + dv)
                return tuple(idx)
            p00, p11, p10, p01 = a[sl(0, 0)], a[sl(1, 1)], a[sl(1, 0)], a[sl(0, 1)]
            bad = (p00 & p11 & ~p10 & ~p01) | (p10 & p01 & ~p00 & ~p11)
            if bad.any():
                changed = True
                for du, dv in [(0, 0), (1, 1), (1, 0), (0, 1)]:
                    a[sl(du, dv)] |= bad
            del s00
        # 2x2x2 cubes with exactly two antipodal voxels of one value.
        corners = [(i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1)]
        def cube(i, j, k):
            return a[i:a.shape[0] - 1 + i, j:a.shape[1] - 1 + j, k:a.shape[2] - 1 + k]
        views = {c: cube(*c) for c in corners}
        count = sum(views[c].astype(np.int8) for c in corners)
        for c in corners[:4]:
            anti = tuple(1 - x for x in c)
            pair_in = views[c] & views[anti]
            pair_out = ~views[c] & ~views[anti]
            bad = (pair_in & (count == 2)) | (pair_out & (count == 6))
            if bad.any():
                changed = True
                for c2 in corners:
                    i, j, k = c2
                    a[i:a.shape[0] - 1 + i, j:a.shape[1] - 1 + j, k:a.shape[2] - 1 + k] |= bad
                views = {c3: cube(*c3) for c3 in corners}
                count = sum(views[c3].astype(np.int8) for c3 in corners)
        if not changed:
            return a
    raise ValueError("voxels did not become well-composed")


def _voxel_surface(sdf, lo, hi, voxel: float) -> TriangleSoup:
    """The boundary of the voxels where sdf < 0 (voxel centres), as a closed mesh whose
    vertices are then moved onto the zero level set."""
    lo = np.asarray(lo) - 2 * voxel
    hi = np.asarray(hi) + 2 * voxel
    shape = np.ceil((hi - lo) / voxel).astype(int)
    axes = [lo[k] + (np.arange(shape[k]) + 0.5) * voxel for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    inside = sdf(grid.reshape(-1, 3)).reshape(tuple(shape)) < 0
    inside[[0, -1], :, :] = inside[:, [0, -1], :] = False
    inside[:, :, [0, -1]] = False
    inside = _well_composed(inside)
    corner_shape = shape + 1
    corner_id = lambda i, j, k: (i * corner_shape[1] + j) * corner_shape[2] + k
    quads = []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3  # (u, v, axis) is right-handed
        lo_side = [slice(None)] * 3
        hi_side = [slice(None)] * 3
        lo_side[axis] = slice(0, shape[axis] - 1)
        hi_side[axis] = slice(1, shape[axis])
        a, b = inside[tuple(lo_side)], inside[tuple(hi_side)]
        for positive, mask in [(True, a & ~b), (False, ~a & b)]:
            idx = np.argwhere(mask)
            if len(idx) == 0:
                continue
            base = idx.copy()
            base[:, axis] += 1  # the face lies on the far side of the lower voxel
            offsets = [(0, 0), (1, 0), (1, 1), (0, 1)]
            if not positive:
                offsets = offsets[::-1]
            corners = []
            for du, dv in offsets:
                c = base.copy()
                c[:, u] += du
                c[:, v] += dv
                corners.append(corner_id(c[:, 0], c[:, 1], c[:, 2]))
            quads.append(np.stack(corners, axis=1))
    quads = np.concatenate(quads)
    used, remap = np.unique(quads, return_inverse=True)
    quads = remap.reshape(-1, 4)
    i = used // (corner_shape[1] * corner_shape[2])
    j = (used // corner_shape[2]) % corner_shape[1]
    k = used % corner_shape[2]
    points = lo + np.stack([i, j, k], axis=1) * voxel
    points = _project(sdf, points, voxel)
    # Split each quad along its shorter diagonal.
    p = points[quads]
    d02 = np.linalg.norm(p[:, 0] - p[:, 2], axis=1)
    d13 = np.linalg.norm(p[:, 1] - p[:, 3], axis=1)
    split02 = d02 <= d13
    tris = np.concatenate([
        quads[split02][:, [0, 1, 2]], quads[split02][:, [0, 2, 3]],
        quads[~split02][:, [0, 1, 3]], quads[~split02][:, [1, 2, 3]],
    ])
    return TriangleSoup(points, tris)


def _project(sdf, points, voxel, steps: int = 6):
    """Newton steps onto sdf = 0, each at most half a voxel, at most 1.5 voxels in all."""
    start = points.copy()
    h = 0.25 * voxel
    for _ in range(steps):
        f = sdf(points)
        grad = np.stack([(sdf(points + h * e) - sdf(points - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
        step = -(f / np.maximum((grad**2).sum(axis=1), 1e-12))[:, None] * grad
        length = np.linalg.norm(step, axis=1, keepdims=True)
        step *= np.minimum(1.0, 0.5 * voxel / np.maximum(length, 1e-300))
        points = points + step
        moved = points - start
        total = np.linalg.norm(moved, axis=1, keepdims=True)
        points = start + moved * np.minimum(1.0, 1.5 * voxel / np.maximum(total, 1e-300))
    return points


VOXEL = 0.018  # of the shape's largest half-extent (about 1): ~110 voxels across


def generate_attempt(kind: str, seed: int, attempt: int) -> tuple[TriangleSoup, dict]:
    """The shape of `kind` for (`seed`, `attempt`); the same arguments always give the same mesh."""
    rng = np.random.default_rng([0x47454E, KINDS.index(kind), seed, attempt])
    if kind in PARAMETRIC:
        soup, params = PARAMETRIC[kind](rng)
    else:
        sdf, lo, hi, params = IMPLICIT[kind](rng)
        soup = _voxel_surface(sdf, lo, hi, VOXEL)
        soup = _orient_outward(soup)
        soup = soup.transformed(_rotation(0, rng.uniform(-0.7, 0.7)) @ _rotation(1, rng.uniform(0, 2 * np.pi)))
    params = dict(params, attempt=attempt)
    return soup, params
