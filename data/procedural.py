"""Procedural closed genus-0 shapes, each fully determined by its kind and integer seed.

Three families, all Y-up:
- superquadric: a superellipsoid (two shape exponents, three radii) as a radial map of an
  icosphere, so it is a closed genus-0 mesh by construction;
- blob: a star-convex shape, radius exp(sum of random low-frequency waves) over the sphere,
  then stretched per axis;
- swept: a superellipse cross-section swept along a gently bent spine with twist and taper,
  closed by a pole at each end (a tube with caps, genus 0).
"""

from __future__ import annotations

import numpy as np

from geometry import TriangleSoup

KINDS = ("superquadric", "blob", "swept")


def icosphere(level: int) -> TriangleSoup:
    """Unit icosphere by midpoint subdivision (outward winding)."""
    t = (1 + 5**0.5) / 2
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
             (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
             (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
             (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    v = [np.array(p, dtype=np.float64) / np.linalg.norm(p) for p in verts]
    f = faces
    for _ in range(level):
        midpoint = {}

        def mid(i, j):
            key = (min(i, j), max(i, j))
            if key not in midpoint:
                m = v[i] + v[j]
                v.append(m / np.linalg.norm(m))
                midpoint[key] = len(v) - 1
            return midpoint[key]

        new_faces = []
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new_faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = new_faces
    return TriangleSoup(np.array(v), np.array(f))


_SPHERE_CACHE: dict[int, TriangleSoup] = {}


def _sphere(level: int = 5) -> TriangleSoup:
    if level not in _SPHERE_CACHE:
        _SPHERE_CACHE[level] = icosphere(level)
    return _SPHERE_CACHE[level]


def _rotation_about_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def superquadric(rng: np.random.Generator) -> tuple[TriangleSoup, dict]:
    radii = rng.uniform(0.35, 1.0, size=3)
    e_vertical, e_horizontal = rng.uniform(0.3, 1.8, size=2)
    u = _sphere().vertices
    x, y, z = np.abs(u[:, 0]) / radii[0], np.abs(u[:, 1]) / radii[1], np.abs(u[:, 2]) / radii[2]
    # Inside-outside function of a superellipsoid with Y as its polar axis; it is homogeneous
    # of degree 2/e_vertical in the point, so the radius along u is F(u)^(-e_vertical/2).
    horizontal = (x ** (2 / e_horizontal) + z ** (2 / e_horizontal)) ** (e_horizontal / e_vertical)
    inside_outside = horizontal + y ** (2 / e_vertical)
    radius = inside_outside ** (-e_vertical / 2)
    soup = TriangleSoup(u * radius[:, None], _sphere().triangles)
    soup = soup.transformed(_rotation_about_y(rng.uniform(0, np.pi)))
    params = {"radii": radii.round(4).tolist(), "exponents": [round(e_vertical, 4), round(e_horizontal, 4)]}
    return soup, params


def blob(rng: np.random.Generator) -> tuple[TriangleSoup, dict]:
    u = _sphere().vertices
    waves = int(rng.integers(3, 9))
    log_radius = np.zeros(len(u))
    for _ in range(waves):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        frequency = rng.uniform(1.0, 4.0)
        amplitude = rng.uniform(0.05, 0.35) / frequency
        log_radius += amplitude * np.sin(frequency * np.pi * (u @ direction) + rng.uniform(0, 2 * np.pi))
    stretch = rng.uniform(0.5, 1.0, size=3)
    soup = TriangleSoup(u * np.exp(log_radius)[:, None] * stretch, _sphere().triangles)
    return soup, {"waves": waves, "stretch": stretch.round(4).tolist()}


def swept(rng: np.random.Generator, stations: int = 96, ring: int = 72) -> tuple[TriangleSoup, dict]:
    length = rng.uniform(1.2, 2.5)
    section_radii = rng.uniform(0.2, 0.6, size=2)
    exponent = rng.uniform(1.2, 6.0)  # <2 pinched (diamond), 2 ellipse, >2 boxy
    twist = rng.uniform(-1.5, 1.5) * np.pi
    taper = rng.uniform(0.3, 1.0)
    bend = rng.uniform(0.0, 0.6, size=2)
    bulge = rng.uniform(0.0, 0.4)

    t = (np.arange(stations) + 0.5) / stations
    spine = np.stack([bend[0] * np.sin(np.pi * t), length * (t - 0.5), bend[1] * np.sin(2 * np.pi * t) * 0.5], axis=1)
    tangent = np.gradient(spine, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    # Bend stays below 60 degrees from Y here, so projecting a fixed X axis gives a stable frame.
    normal = np.array([1.0, 0.0, 0.0]) - tangent[:, :1] * tangent
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)

    # The envelope goes to zero at both ends so the caps close smoothly onto the poles.
    envelope = np.sqrt(np.sin(np.pi * t)) * (1 - (1 - taper) * t) * (1 + bulge * np.sin(np.pi * t) ** 2)
    theta = np.linspace(0, 2 * np.pi, ring, endpoint=False)
    c, s = np.cos(theta), np.sin(theta)
    sx = section_radii[0] * np.sign(c) * np.abs(c) ** (2 / exponent)
    sy = section_radii[1] * np.sign(s) * np.abs(s) ** (2 / exponent)
    angle = twist * t[:, None]
    rx = np.cos(angle) * sx - np.sin(angle) * sy
    ry = np.sin(angle) * sx + np.cos(angle) * sy
    rings = (spine[:, None, :] + envelope[:, None, None]
             * (rx[..., None] * normal[:, None, :] + ry[..., None] * binormal[:, None, :]))
    bottom_pole = spine[0] - tangent[0] * (0.5 / stations) * length
    top_pole = spine[-1] + tangent[-1] * (0.5 / stations) * length
    vertices = np.concatenate([rings.reshape(-1, 3), bottom_pole[None], top_pole[None]])
    bottom, top = stations * ring, stations * ring + 1

    faces = []
    for i in range(stations - 1):
        for j in range(ring):
            a, b = i * ring + j, i * ring + (j + 1) % ring
            c_, d = a + ring, b + ring
            faces += [(a, b, d), (a, d, c_)]
    for j in range(ring):
        faces.append((bottom, (j + 1) % ring, j))
        last = (stations - 1) * ring
        faces.append((top, last + j, last + (j + 1) % ring))
    soup = TriangleSoup(vertices, np.array(faces))
    if _signed_volume(soup) < 0:
        soup = TriangleSoup(soup.vertices, soup.triangles[:, ::-1])
    soup = soup.transformed(_rotation_about_y(rng.uniform(0, 2 * np.pi)))
    params = {"length": round(length, 4), "section_exponent": round(exponent, 4), "twist": round(twist, 4),
              "taper": round(taper, 4), "bend": bend.round(4).tolist()}
    return soup, params


def _signed_volume(soup: TriangleSoup) -> float:
    a, b, c = (soup.vertices[soup.triangles[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6)


GENERATORS = {"superquadric": superquadric, "blob": blob, "swept": swept}


def generate(kind: str, seed: int) -> tuple[TriangleSoup, dict]:
    """The shape of `kind` for `seed`; the same arguments always give the same mesh."""
    rng = np.random.default_rng([0x4E4D46, KINDS.index(kind), seed])
    return GENERATORS[kind](rng)
