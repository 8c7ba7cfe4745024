"""Triangle-soup geometry for the data set: OBJ parsing, topology, normalisation, sampling.

Everything works on a `TriangleSoup` (float64 vertices, int64 triangles) so that every source
(Sweet Home 3D OBJ, assimp-converted FlightGear OBJ, pybullet OBJ, procedural meshes) goes
through the same normalisation and sampling code.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

# Rotation taking a Z-up frame to the Y-up frame used everywhere in the data set:
# (x, y, z) -> (x, z, -y), a -90 degree turn about X (right-handed, det +1).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class GeometryError(ValueError):
    """A mesh that cannot be used (no faces, zero area, unparsable)."""


@dataclass
class TriangleSoup:
    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (F, 3) int64 indices into vertices

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.triangles = np.asarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        if len(self.triangles) and (self.triangles.min() < 0 or self.triangles.max() >= len(self.vertices)):
            raise GeometryError("triangle index out of range")

    def transformed(self, matrix: np.ndarray) -> "TriangleSoup":
        return TriangleSoup(self.vertices @ np.asarray(matrix, dtype=np.float64).T, self.triangles)

    def face_areas_and_normals(self):
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        cross = np.cross(b - a, c - a)
        double_area = np.linalg.norm(cross, axis=1)
        return 0.5 * double_area, cross / np.maximum(double_area, 1e-300)[:, None]


_FACE_INDEX = re.compile(r"/[^\s]*")


def parse_obj(text: str) -> TriangleSoup:
    """Vertices and faces of a Wavefront OBJ (all groups/objects together; polygons fanned).

    Handles `v/vt/vn` index forms and negative (relative) indices. Texture, normal and
    material records are ignored: we only need the surface.
    """
    vertex_lines = []
    face_lines = []
    for line in text.splitlines():
        if line.startswith("v "):
            vertex_lines.append(line[2:])
        elif line.startswith("f "):
            face_lines.append((line[2:], len(vertex_lines)))
    if not vertex_lines:
        raise GeometryError("OBJ has no vertices")
    try:
        coords = np.array(" ".join(vertex_lines).split(), dtype=np.float64)
    except ValueError as err:
        raise GeometryError(f"OBJ vertex line is not numeric: {err}") from None
    # `v x y z [w]`: a w or vertex colour column would break the reshape, so parse per line then.
    if coords.size != 3 * len(vertex_lines):
        coords = np.array([[float(t) for t in l.split()[:3]] for l in vertex_lines])
    vertices = coords.reshape(-1, 3)

    triangles = []
    # A negative index is relative to the vertices declared before that face line.
    for face, declared in face_lines:
        tokens = _FACE_INDEX.sub("", face).split()
        if len(tokens) < 3:
            continue
        try:
            idx = [int(t) for t in tokens]
        except ValueError:
            raise GeometryError(f"OBJ face index is not an integer: {face!r}") from None
        idx = [i - 1 if i > 0 else declared + i for i in idx]
        for k in range(1, len(idx) - 1):
            triangles.append((idx[0], idx[k], idx[k + 1]))
    if not triangles:
        raise GeometryError("OBJ has no faces")
    return TriangleSoup(vertices, np.array(triangles, dtype=np.int64))


@dataclass
class Topology:
    welded_vertices: int
    edges: int
    faces: int
    shells: int
    closed: bool  # every edge has exactly two faces, consistently oriented
    genus: int | None  # total genus over shells when closed, else None


def topology(soup: TriangleSoup, weld_tolerance: float = 1e-6) -> Topology:
    """Weld coincident vertices, then count shells and decide closedness and genus.

    Closed means a 2-manifold without boundary: each undirected edge has exactly two faces
    that traverse it in opposite directions, and each vertex's faces form a single fan. Genus comes from Euler's formula summed over
    shells, chi = V - E + F = 2 * (shells - genus), and is only given for closed meshes.
    """
    v = soup.vertices
    scale = max(float(np.ptp(v, axis=0).max()), 1e-300)
    keys = np.round(v / (scale * weld_tolerance)).astype(np.int64)
    _, remap = np.unique(keys, axis=0, return_inverse=True)
    tris = remap.reshape(-1)[soup.triangles]
    nondegenerate = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    tris = tris[nondegenerate]
    if len(tris) == 0:
        return Topology(0, 0, 0, 0, False, None)

    directed = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    edge_keys, edge_count = np.unique(undirected, axis=0, return_counts=True)
    _, directed_count = np.unique(directed, axis=0, return_counts=True)
    closed = bool(np.all(edge_count == 2) and np.all(directed_count == 1))
    used = np.unique(tris)
    if closed:
        closed = _vertices_are_manifold(tris, len(used))

    shells = _count_components(used, edge_keys)
    genus = None
    if closed:
        chi = len(used) - len(edge_keys) + len(tris)
        twice_genus = 2 * shells - chi
        genus = twice_genus // 2 if twice_genus % 2 == 0 else None
    return Topology(len(used), len(edge_keys), len(tris), shells, closed, genus)


def _vertices_are_manifold(tris: np.ndarray, used_vertices: int) -> bool:
    """Whether every vertex's faces form one fan (no pinch points), for closed oriented meshes.

    Nodes are face corners; the two corners at each end of an edge's two faces are joined.
    Each vertex then has one connected set of corners per fan, so the mesh is vertex-manifold
    exactly when there are as many corner sets as vertices.
    """
    faces = len(tris)
    start = tris.reshape(-1)
    end = tris[:, [1, 2, 0]].reshape(-1)
    corner = np.arange(3 * faces)
    corner_of_end = (corner // 3) * 3 + (corner % 3 + 1) % 3
    base = int(start.max()) + 1
    key = start * base + end
    twin_key = end * base + start
    order = np.argsort(key)
    twin = order[np.searchsorted(key[order], twin_key)]  # exists: the mesh is closed and oriented
    links = np.concatenate([np.stack([corner, corner_of_end[twin]], axis=1),
                            np.stack([corner_of_end, twin], axis=1)])
    return _count_components(corner, links) == used_vertices


def _count_components(vertices: np.ndarray, edges: np.ndarray) -> int:
    """Connected components of the graph (vertices, edges) by label propagation (vectorised)."""
    label = np.arange(int(vertices.max()) + 1)
    a, b = edges[:, 0], edges[:, 1]
    while True:
        low = np.minimum(label[a], label[b])
        new = label.copy()
        np.minimum.at(new, a, low)
        np.minimum.at(new, b, low)
        new = new[new]  # pointer jumping speeds convergence on long chains
        if np.array_equal(new, label):
            break
        label = new
    return int(len(np.unique(label[vertices])))


def normalise(soup: TriangleSoup) -> tuple[TriangleSoup, np.ndarray, float]:
    """Centre on the bounding-box centre of the used vertices and scale to max norm 1.

    Returns the normalised soup, the centre and the scale divided by, so that
    original = normalised * scale + centre.
    """
    used = np.unique(soup.triangles)
    if used.size == 0:
        raise GeometryError("mesh has no faces")
    pts = soup.vertices[used]
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    radius = float(np.linalg.norm(pts - centre, axis=1).max())
    if not np.isfinite(radius) or radius <= 0:
        raise GeometryError("mesh has zero extent")
    return TriangleSoup((soup.vertices - centre) / radius, soup.triangles), centre, radius


def sample_surface(
    soup: TriangleSoup, count: int, rng: np.random.Generator, keep=None, oversample: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted surface samples with their face normals.

    Faces are chosen with probability proportional to area and points placed with uniform
    barycentrics (the square-root trick). `keep`, if given, is a predicate on (points, face ids)
    that rejects samples (used to drop points buried inside other convex parts); then
    `oversample` times as many candidates are drawn and the first `count` survivors kept.
    """
    areas, normals = soup.face_areas_and_normals()
    total = float(areas.sum())
    if not np.isfinite(total) or total <= 0:
        raise GeometryError("mesh has zero surface area")
    cumulative = np.cumsum(areas) / total
    collected_points, collected_normals, have = [], [], 0
    for _attempt in range(8):
        want = count * oversample if keep is not None else count
        faces = np.searchsorted(cumulative, rng.random(want), side="right")
        faces = np.minimum(faces, len(areas) - 1)
        r1 = np.sqrt(rng.random(want))
        r2 = rng.random(want)
        a, b, c = (soup.vertices[soup.triangles[faces, k]] for k in range(3))
        points = (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c
        point_normals = normals[faces]
        if keep is not None:
            mask = keep(points, faces)
            points, point_normals = points[mask], point_normals[mask]
        collected_points.append(points)
        collected_normals.append(point_normals)
        have += len(points)
        if have >= count:
            break
    if have < count:
        raise GeometryError(f"only {have} of {count} samples survived rejection")
    return np.concatenate(collected_points)[:count], np.concatenate(collected_normals)[:count]


def convex_parts_keep_outer(parts: list[TriangleSoup], offsets: list[int], tolerance: float = 1e-6):
    """Predicate for `sample_surface`: keep samples not strictly inside another convex part.

    `parts` are closed convex meshes concatenated in the sampled soup; `offsets[i]` is the first
    face id of part i. Each part is represented by its face planes; a point is inside part j if
    it is below every plane of j by more than `tolerance`.
    """
    planes = []
    for part in parts:
        areas, normals = part.face_areas_and_normals()
        good = areas > 1e-12
        n = normals[good]
        d = np.einsum("ij,ij->i", n, part.vertices[part.triangles[good, 0]])
        planes.append((n, d, part.vertices.min(axis=0), part.vertices.max(axis=0)))
    bounds = np.asarray(offsets + [np.iinfo(np.int64).max])

    def keep(points, faces):
        owner = np.searchsorted(bounds, faces, side="right") - 1
        buried = np.zeros(len(points), dtype=bool)
        for j, (n, d, low, high) in enumerate(planes):
            # Only points in the part's bounding box can be inside it; testing those alone
            # gives the same answer several times faster.
            candidates = np.flatnonzero(np.all((points > low) & (points < high), axis=1) & (owner != j) & ~buried)
            signed = points[candidates] @ n.T - d  # (candidates, planes)
            buried[candidates[np.all(signed < -tolerance, axis=1)]] = True
        return ~buried

    return keep
