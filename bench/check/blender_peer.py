"""Blender's checks (bpy 5.0.1 from PyPI), as a worker that peers.BlenderPeer drives.

Run with the dev venv: .venv/bin/python bench/check/blender_peer.py (from the repository root)
Reads one JSON request per line on stdin and answers one line on stdout, prefixed so
that anything bpy itself prints is skipped.

The timed operations are the 3D-Print Toolbox's:
  solid          edges that are not manifold, and manifold edges that are not contiguous
                 (Toolbox "Solid": BMEdge.is_manifold / is_contiguous)
  intersections  BVHTree.FromBMesh(bm, epsilon=1e-5).overlap(itself) (Toolbox
                 "Intersections"), tree build included as the Toolbox rebuilds it each time
The BMesh itself is built once per mesh, outside the timings (the Toolbox also copies
the object into a BMesh on every check, so its real cost is higher than measured here).
"""
import json
import sys
import time

import numpy as np

import bpy  # noqa: F401  (bmesh and mathutils need bpy imported first)
import bmesh
from mathutils.bvhtree import BVHTree

from peers import blender_reply_prefix, read_ply

TOOLBOX_EPSILON = 1e-5      # print3d_toolbox: BVHTree.FromBMesh(bm, epsilon=0.00001)
TOOLBOX_THRESHOLD_ZERO = 1e-4  # print3d_toolbox: threshold_zero, Degenerate check


def build_bmesh(v, f):
    me = bpy.data.meshes.new("bench")
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.astype(np.float32).ravel())
    me.loops.add(3 * len(f))
    me.loops.foreach_set("vertex_index", f.astype(np.int32).ravel())
    me.polygons.add(len(f))
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * len(f), 3, dtype=np.int32))
    me.update(calc_edges=True)
    bm = bmesh.new()
    bm.from_mesh(me)
    bpy.data.meshes.remove(me)
    bm.verts.index_update()
    bm.edges.index_update()
    bm.faces.index_update()
    return bm


def toolbox_solid(bm):
    non_manifold = [e.index for e in bm.edges if not e.is_manifold]
    non_contiguous = [e.index for e in bm.edges if e.is_manifold and not e.is_contiguous]
    return non_manifold, non_contiguous


def toolbox_intersections(bm, epsilon=TOOLBOX_EPSILON):
    tree = BVHTree.FromBMesh(bm, epsilon=epsilon)
    return tree.overlap(tree)


def edge_connected_shells(bm):
    seen = bytearray(len(bm.faces))
    shells = 0
    for start in bm.faces:
        if seen[start.index]:
            continue
        shells += 1
        seen[start.index] = 1
        stack = [start]
        while stack:
            face = stack.pop()
            for e in face.edges:
                for other in e.link_faces:
                    if not seen[other.index]:
                        seen[other.index] = 1
                        stack.append(other)
    return shells


def counts(bm):
    edges = bm.edges
    non_manifold, non_contiguous = toolbox_solid(bm)
    out = {
        "edges": len(edges),
        "not_is_manifold_edges": len(non_manifold),
        "is_boundary_edges": sum(1 for e in edges if e.is_boundary),
        "wire_edges": sum(1 for e in edges if e.is_wire),
        "edges_with_3plus_faces": sum(1 for e in edges if len(e.link_faces) >= 3),
        "manifold_not_contiguous_edges": len(non_contiguous),
        "not_is_manifold_verts": sum(1 for v in bm.verts if not v.is_manifold),
        "zero_calc_area_faces": sum(1 for fc in bm.faces if fc.calc_area() == 0.0),
        "toolbox_degenerate_faces": sum(1 for fc in bm.faces
                                        if fc.calc_area() <= TOOLBOX_THRESHOLD_ZERO),
        "shells": edge_connected_shells(bm),
    }
    for name, eps in (("toolbox_eps_1e-5", TOOLBOX_EPSILON), ("eps_0", 0.0)):
        pairs = toolbox_intersections(bm, eps)
        unordered = {(min(a, b), max(a, b)) for a, b in pairs}
        out[f"bvh_overlap_pairs_{name}"] = len(unordered)
        out[f"bvh_overlap_faces_{name}"] = len({i for p in unordered for i in p})
    return out


def main():
    bm = None
    prefix = blender_reply_prefix()
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            req = json.loads(line)
            op = req["op"]
            if op == "version":
                reply = {"version": bpy.app.version_string}
            elif op == "load":
                if bm is not None:
                    bm.free()
                v, f = read_ply(req["path"])
                bm = build_bmesh(v, f)
                reply = {"vertices": len(bm.verts), "faces": len(bm.faces)}
            elif op == "counts":
                reply = counts(bm)
            elif op == "time":
                fn = {"solid": lambda: toolbox_solid(bm),
                      "intersections": lambda: toolbox_intersections(bm)}[req["what"]]
                t = time.perf_counter()
                fn()
                reply = {"seconds": time.perf_counter() - t}
            else:
                reply = {"error": f"unknown op {op!r}"}
        except Exception as exc:  # reported to the driver, which stops with it
            reply = {"error": f"{type(exc).__name__}: {exc}"}
        sys.stdout.write(prefix + json.dumps(reply) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
