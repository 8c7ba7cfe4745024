"""Tangential relaxation of a remeshed body, so its springs have even rest lengths. Pure numpy.

Why: Blender's voxel remesher (OpenVDB) places a vertex where the surface crosses each
voxel edge, so wherever the surface passes near a voxel corner it leaves edges a thousand
times shorter than the voxel (a 400-vertex remesh of a UV sphere: shortest edge 0.00017 m
against a median of 0.17 m). A soft-body spring's stiffness grows as its rest length falls,
and the solver's adaptive step cannot follow such a spring: the body turns to NaN within
1-3 frames. Moving every vertex toward the mean of its neighbours, within its tangent plane
only, spreads those vertices out to about the voxel size without shrinking the body (the
normal component, which is what shrinks a plain Laplacian smooth, is removed).
"""
import numpy as np


def vertex_normals(positions, triangles):
    """Area-weighted unit vertex normals [V,3] (float64)."""
    p = positions.astype(np.float64, copy=False)
    a, b, c = p[triangles[:, 0]], p[triangles[:, 1]], p[triangles[:, 2]]
    face = np.cross(b - a, c - a)  # length = 2 x area: area weighting for free
    normals = np.zeros_like(p)
    for corner in range(3):
        np.add.at(normals, triangles[:, corner], face)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0.0, length, 1.0)


def edge_length_ratio(positions, edges):
    """Shortest edge over the median edge: 1 for a perfectly even mesh, near 0 for slivers."""
    delta = positions[edges[:, 1]].astype(np.float64) - positions[edges[:, 0]]
    lengths = np.sqrt(np.einsum("ij,ij->i", delta, delta))
    median = float(np.median(lengths)) if len(lengths) else 0.0
    return float(lengths.min() / median) if median > 0.0 else 0.0


def shell_count(vertex_count, edges):
    """Connected pieces of a mesh (vertices joined by edges; a vertex without edges is a
    piece of its own): label propagation along the edges with pointer jumping."""
    labels = np.arange(vertex_count, dtype=np.int64)
    if len(edges) == 0:
        return int(vertex_count)
    i, j = edges[:, 0].astype(np.int64), edges[:, 1].astype(np.int64)
    while True:
        low = np.minimum(labels[i], labels[j])
        before = labels.copy()
        np.minimum.at(labels, i, low)
        np.minimum.at(labels, j, low)
        labels = labels[labels]
        if np.array_equal(labels, before):
            return int(len(np.unique(labels)))


def relax(positions, triangles, edges, iterations=20, step=0.5):
    """Positions [V,3] float32 after `iterations` tangential umbrella steps of size `step`.

    Contract: topology is unchanged; every vertex moves only within its current tangent
    plane, so the enclosed volume changes by second-order amounts only. Vertices without
    edges stay where they are.
    """
    p = positions.astype(np.float64, copy=True)
    if len(edges) == 0:
        return p.astype(np.float32)
    i, j = edges[:, 0], edges[:, 1]
    degree = np.bincount(np.concatenate([i, j]), minlength=len(p)).astype(np.float64)
    has_neighbours = degree > 0
    for _ in range(iterations):
        total = np.zeros_like(p)
        np.add.at(total, i, p[j])
        np.add.at(total, j, p[i])
        mean = total[has_neighbours] / degree[has_neighbours, None]
        move = mean - p[has_neighbours]
        normal = vertex_normals(p, triangles)[has_neighbours]
        move -= np.einsum("ij,ij->i", move, normal)[:, None] * normal
        p[has_neighbours] += step * move
    return p.astype(np.float32)
