"""The checks of the tools artists use, each reduced to counts we can compare.

Imported by crosscheck.py and speed.py in the bench venv (.cache/venv-bench: trimesh,
Open3D, PyMeshLab).  Blender's checks run in another process (blender_peer.py in the
dev venv with bpy); BlenderPeer below is the client side of that worker.

Every tool gets exactly the same vertex and face arrays, read by read_ply below, so
differences come from the tools' definitions and not from their file readers.  The one
exception is trimesh_paper_counts, which loads the file the way the NMF evaluation does
(trimesh.load, which merges vertices) to show what that changes.
"""
import json
import pathlib
import subprocess
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parent.parent
BLENDER_PYTHON = REPO / ".venv" / "bin" / "python"


def read_ply(path):
    """Binary little-endian PLY as written by make_meshes.py: float xyz, uchar/int lists."""
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").split("\n")
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"{path}: not a binary little-endian PLY")
    nv = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    nf = next(int(line.split()[2]) for line in header if line.startswith("element face"))
    v = np.frombuffer(data, dtype="<f4", count=3 * nv, offset=end).reshape(nv, 3)
    faces = np.frombuffer(data, dtype=[("n", "u1"), ("i", "<i4", (3,))], count=nf,
                          offset=end + 12 * nv)
    if nf and not (faces["n"] == 3).all():
        raise ValueError(f"{path}: only triangles are supported")
    return v.astype(np.float64), faces["i"].astype(np.int64)


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


# ----------------------------------------------------------------------------- trimesh

def trimesh_mesh(v, f):
    import trimesh
    return trimesh.Trimesh(vertices=v, faces=f, process=False, validate=False)


def trimesh_nm_faces(mesh):
    """The paper's NM-faces: face_adjacency pairs whose normals have a negative dot."""
    adj = mesh.face_adjacency
    n = mesh.face_normals
    return int((np.einsum("ij,ij->i", n[adj[:, 0]], n[adj[:, 1]]) < 0).sum())


def trimesh_counts(v, f):
    import trimesh
    m = trimesh_mesh(v, f)
    comps = trimesh.graph.connected_components(m.face_adjacency, nodes=np.arange(len(f)),
                                               min_len=1)
    unique_positions = len(trimesh.grouping.unique_rows(v)[0])
    return {
        "is_watertight": bool(m.is_watertight),
        "is_winding_consistent": bool(m.is_winding_consistent),
        "nm_faces": trimesh_nm_faces(m),
        "face_adjacency_components": len(comps),
        "body_count": int(m.body_count),
        "euler_number": int(m.euler_number),
        "volume": float(m.volume),
        "area": float(m.area),
        "zero_area_faces": int((m.area_faces == 0).sum()),
        "duplicate_faces": int(len(f) - m.unique_faces().sum()),
        "unwelded_extra_vertices": int(len(v) - unique_positions),
    }


def trimesh_paper_counts(path):
    """As the NMF evaluation does it: trimesh.load (process=True merges vertices)."""
    import trimesh
    m = trimesh.load(str(path), force="mesh")
    return {"nm_faces_paper_load": trimesh_nm_faces(m), "vertices_after_load": int(len(m.vertices)),
            "edges_3f": int(m.edges.shape[0])}


def trimesh_time_watertight(v, f):
    m = trimesh_mesh(v, f)  # fresh object: trimesh caches per mesh
    return timed(lambda: (m.is_watertight, m.is_winding_consistent))[0]


# ----------------------------------------------------------------------------- Open3D

def open3d_mesh(v, f):
    import open3d as o3d
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32)))


def open3d_counts(v, f, self_intersection=True):
    m = open3d_mesh(v, f)
    nm_e_allow = np.asarray(m.get_non_manifold_edges(allow_boundary_edges=True))
    nm_e_strict = np.asarray(m.get_non_manifold_edges(allow_boundary_edges=False))
    nm_v = np.asarray(m.get_non_manifold_vertices())
    clusters, _, _ = m.cluster_connected_triangles()
    out = {
        "non_manifold_edges_allow_boundary": int(len(nm_e_allow)),
        "non_manifold_edges_strict": int(len(nm_e_strict)),
        "non_manifold_vertices": int(len(nm_v)),
        "is_edge_manifold": bool(m.is_edge_manifold(allow_boundary_edges=True)),
        "is_vertex_manifold": bool(m.is_vertex_manifold()),
        "is_orientable": bool(m.is_orientable()),
        "is_watertight": bool(m.is_watertight()),
        "clusters": int(len(np.unique(np.asarray(clusters)))) if len(f) else 0,
    }
    if self_intersection:
        pairs = np.asarray(m.get_self_intersecting_triangles())
        out["self_intersecting_pairs"] = int(len(pairs))
        out["self_intersecting_faces"] = int(len(np.unique(pairs))) if len(pairs) else 0
    return out


def open3d_time_manifold(v, f):
    m = open3d_mesh(v, f)
    return timed(lambda: (m.get_non_manifold_edges(allow_boundary_edges=False),
                          m.get_non_manifold_vertices()))[0]


def open3d_time_self_intersection(v, f):
    m = open3d_mesh(v, f)
    return timed(lambda: m.get_self_intersecting_triangles())[0]


# ----------------------------------------------------------------------------- PyMeshLab

def pymeshlab_set(v, f):
    import pymeshlab
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    return ms


def _faces_removed_by(v, f, filter_name):
    ms = pymeshlab_set(v, f)
    getattr(ms, filter_name)()
    return int(len(f) - ms.current_mesh().face_number())


def pymeshlab_counts(v, f):
    ms = pymeshlab_set(v, f)
    topo = ms.get_topological_measures()
    out = {k: (int(val) if isinstance(val, (int, np.integer, bool)) else val)
           for k, val in topo.items()}
    ms.set_selection_none()
    ms.compute_selection_by_self_intersections_per_face()
    out["self_intersecting_faces"] = int(ms.current_mesh().selected_face_number())
    ms.set_selection_none()
    ms.compute_selection_by_non_manifold_edges_per_face()
    out["faces_on_non_manifold_edges"] = int(ms.current_mesh().selected_face_number())
    ms.set_selection_none()
    ms.compute_selection_by_non_manifold_per_vertex()
    out["selected_non_manifold_vertices"] = int(ms.current_mesh().selected_vertex_number())
    out["duplicate_faces_removed"] = _faces_removed_by(v, f, "meshing_remove_duplicate_faces")
    out["null_faces_removed"] = _faces_removed_by(v, f, "meshing_remove_null_faces")
    ms2 = pymeshlab_set(v, f)
    ms2.meshing_remove_duplicate_vertices()
    out["duplicate_vertices_removed"] = int(len(v) - ms2.current_mesh().vertex_number())
    return out


def pymeshlab_time_self_intersection(v, f):
    ms = pymeshlab_set(v, f)
    return timed(ms.compute_selection_by_self_intersections_per_face)[0]


def pymeshlab_time_topology(v, f):
    ms = pymeshlab_set(v, f)
    return timed(ms.get_topological_measures)[0]


# ----------------------------------------------------------------------------- Blender

class BlenderPeer:
    """Client of blender_peer.py, a long-lived bpy process (imports take seconds)."""

    def __init__(self):
        self.proc = subprocess.Popen(
            [str(BLENDER_PYTHON), str(HERE / "blender_peer.py")],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        self.version = self.call({"op": "version"})["version"]

    def call(self, request):
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        while True:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError("blender_peer.py exited")
            if line.startswith(blender_reply_prefix()):
                reply = json.loads(line[len(blender_reply_prefix()):])
                if "error" in reply:
                    raise RuntimeError(f"blender_peer.py: {reply['error']}")
                return reply

    def load(self, path):
        return self.call({"op": "load", "path": str(path)})

    def counts(self):
        return self.call({"op": "counts"})

    def time(self, what):
        return self.call({"op": "time", "what": what})["seconds"]

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)


def blender_reply_prefix():
    return "@@meshflow-bench@@"
