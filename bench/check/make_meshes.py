#!/usr/bin/env python3
"""Benchmark and cross-check meshes: icospheres, clean and with planted defects.

Everything here is plain numpy, written independently of meshflow's own icosphere
and writers, so the meshes do not share bugs with the code under test.

Written to OUT (default .cache/bench/meshes/ in the repository, not committed):
  ico{K}_clean.ply                K = 5, 6, 7, 8 -> 20480, 81920, 327680, 1310720 faces
  ico{K}_{defect}.ply             one planted defect each (K = 5, 6)
  ico{K}_all.ply                  every defect at once, in separate regions (K = 5..8)
  ico5_all.obj                    the same mesh as OBJ, to cross-check the OBJ reader
  tiny_*.ply                      hand-made cases of a few faces
and manifest.json with the exact planted counts, which crosscheck.py compares to.

The planted defects (each in its own region of the sphere, so they do not interact):
  holes       isolated faces removed                     -> 3 boundary edges each
  fins        an extra face hinged on an existing edge   -> 1 edge with 3 faces each
  flipped     a cap of faces with reversed winding       -> inconsistent edges on its rim
  piercing    a small second icosphere through the surface -> 2 shells, self-intersections
  duplicates  existing faces repeated (same vertex set)  -> duplicate faces
  slivers     an edge split whose third face is exactly collinear (zero area)
  seam        a cap whose rim vertices are duplicated at identical positions
"""
import argparse
import json
import pathlib

import numpy as np

DEFAULT_OUT = pathlib.Path(__file__).resolve().parents[2] / ".cache" / "bench" / "meshes"


# ----------------------------------------------------------------------------- geometry

def icosahedron():
    t = (1.0 + 5.0 ** 0.5) / 2.0
    v = np.array([
        [-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
        [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
        [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1],
    ], dtype=np.float64)
    f = np.array([
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
        [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
        [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
        [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ], dtype=np.int64)
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def icosphere(level, radius=1.0, center=(0.0, 0.0, 0.0)):
    """Unit icosphere subdivided `level` times (20 * 4**level faces), wound outward."""
    v, f = icosahedron()
    for _ in range(level):
        # Each edge gets one midpoint, shared by its two faces (found with np.unique).
        edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        edges.sort(axis=1)
        unique_edges, edge_of = np.unique(edges, axis=0, return_inverse=True)
        mid = v[unique_edges].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = edge_of.reshape(3, -1) + len(v)  # midpoint index of edge 01, 12, 20 per face
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ab, bc, ca = m[0], m[1], m[2]
        f = np.concatenate([
            np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1),
            np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)])
        v = np.concatenate([v, mid])
    v = v * radius + np.asarray(center)
    return v, f


def signed_volume(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def face_directions(v, f):
    c = v[f].mean(axis=1)
    return c / np.linalg.norm(c, axis=1, keepdims=True)


def unit(x):
    x = np.asarray(x, dtype=np.float64)
    return x / np.linalg.norm(x)


def pick_separated_faces(f, candidates, count):
    """Greedy: up to `count` faces from `candidates` that share no vertex with each other
    or with any vertex used before (so every planted defect stays a local, countable one)."""
    used = set()
    chosen = []
    for fi in candidates:
        vs = set(int(x) for x in f[fi])
        if vs & used:
            continue
        chosen.append(int(fi))
        used |= vs
        if len(chosen) == count:
            break
    if len(chosen) < count:
        raise RuntimeError(f"could only find {len(chosen)} of {count} separated faces")
    return chosen


def faces_near(v, f, direction, cos_min):
    """Faces whose centroid direction lies within the cone around `direction`,
    nearest first."""
    d = face_directions(v, f) @ unit(direction)
    idx = np.nonzero(d >= cos_min)[0]
    return idx[np.argsort(-d[idx])]


def edge_face_map(f):
    """sorted edge (a, b) -> list of face indices."""
    m = {}
    for fi, tri in enumerate(f.tolist()):
        for k in range(3):
            a, b = tri[k], tri[(k + 1) % 3]
            m.setdefault((min(a, b), max(a, b)), []).append(fi)
    return m


def count_boundary_edges(f):
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum())


# ----------------------------------------------------------------------------- defects
# Each takes (v, f) and returns (v, f, expected) where expected holds exact planted counts
# for the checks that the defect changes.  Face and vertex arrays are float64 / int64.

REGION = {  # one direction per defect so that defects never touch
    "holes": (0, 0, -1), "fins": (0, 0, 1), "flipped": (0, 1, 0), "piercing": (1, 0, 0),
    "duplicates": (0, -1, 0), "slivers": (-1, 0, 0), "seam": (1, 1, 1),
}
REGION_COS = np.cos(np.radians(14.0))


def plant_holes(v, f, count=8):
    cand = faces_near(v, f, REGION["holes"], REGION_COS)
    # Every other candidate, so holes are apart; the separation test does the rest.
    drop = pick_separated_faces(f, cand[::7], count)
    keep = np.ones(len(f), bool)
    keep[drop] = False
    return v, f[keep], {"holes": count, "boundary_edges_added": 3 * count}


def plant_fins(v, f, count=6):
    cand = faces_near(v, f, REGION["fins"], REGION_COS)
    hosts = pick_separated_faces(f, cand[::7], count)
    new_v, new_f = [], []
    for fi in hosts:
        a, b, _ = f[fi]
        apex = (v[a] + v[b]) / 2.0 * 1.3  # radially outward: the fin pierces nothing
        new_v.append(apex)
        new_f.append([b, a, len(v) + len(new_v) - 1])
    v = np.concatenate([v, np.array(new_v)])
    f = np.concatenate([f, np.array(new_f, dtype=np.int64)])
    return v, f, {"fins": count, "non_manifold_edges_added": count,
                  "boundary_edges_added": 2 * count}


def plant_flipped(v, f):
    patch = faces_near(v, f, REGION["flipped"], np.cos(np.radians(10.0)))
    f = f.copy()
    f[patch] = f[patch][:, ::-1]
    # Rim = edges with exactly one face inside the patch.
    inside = np.zeros(len(f), bool)
    inside[patch] = True
    rim = sum(1 for faces in edge_face_map(f).values()
              if len(faces) == 2 and inside[faces[0]] != inside[faces[1]])
    return v, f, {"flipped_faces": int(len(patch)), "inconsistent_edges_added": rim,
                  "nm_faces_pairs_added": rim}


def plant_piercing(v, f, level):
    # A small sphere centred on the surface: half of it inside, half outside.
    small_v, small_f = icosphere(max(level - 3, 1), radius=0.25, center=unit(REGION["piercing"]))
    f = np.concatenate([f, small_f + len(v)])
    v = np.concatenate([v, small_v])
    return v, f, {"extra_shells": 1, "piercing_faces": int(len(small_f))}


def plant_duplicates(v, f, count=6):
    cand = faces_near(v, f, REGION["duplicates"], REGION_COS)
    src = pick_separated_faces(f, cand[::7], count)
    dup = f[src].copy()
    # Same vertex set, but not the same row: rotate most, reverse one.
    dup[:-1] = np.roll(dup[:-1], 1, axis=1)
    dup[-1] = dup[-1][::-1]
    return v, np.concatenate([f, dup]), {"duplicate_faces_added": count,
                                          "non_manifold_edges_added": 3 * count}


def plant_slivers(v, f, count=5):
    """Edge split (a, b) -> (a, m, b) where m is the exact midpoint, filled with the
    zero-area face (a, b, m).  a and b are first snapped to a 2**-12 grid so that
    m = (a + b) / 2 is exact in float32 and the three points are exactly collinear.
    The mesh stays closed and manifold."""
    cand = faces_near(v, f, REGION["slivers"], REGION_COS)
    hosts = pick_separated_faces(f, cand[::9], count)
    v = v.copy()
    grid = 2.0 ** -12
    f = f.copy()
    new_v, new_f = [], []
    for fi in hosts:
        a, b, c = (int(x) for x in f[fi])
        v[a] = np.round(v[a] / grid) * grid
        v[b] = np.round(v[b] / grid) * grid
        m = len(v) + len(new_v)
        new_v.append((v[a] + v[b]) / 2.0)
        f[fi] = [a, m, c]
        new_f += [[m, b, c], [a, b, m]]
    v = np.concatenate([v, np.array(new_v)])
    f = np.concatenate([f, np.array(new_f, dtype=np.int64)])
    return v, f, {"degenerate_faces_added": count}


def plant_seam(v, f):
    """Cut a cap loose along its rim: the cap's faces use fresh copies of the rim vertices
    at identical positions.  No face changes shape; connectivity breaks along the rim."""
    boundary_before = count_boundary_edges(f)
    cap = faces_near(v, f, REGION["seam"], np.cos(np.radians(8.0)))
    inside = np.zeros(len(f), bool)
    inside[cap] = True
    outside_verts = set(np.unique(f[~inside]).tolist())
    cap_verts = np.unique(f[cap])
    rim = [x for x in cap_verts.tolist() if x in outside_verts]
    remap = {old: len(v) + k for k, old in enumerate(rim)}
    f = f.copy()
    for fi in cap:
        f[fi] = [remap.get(int(x), int(x)) for x in f[fi]]
    v = np.concatenate([v, v[rim]])
    return v, f, {"seam_vertices": len(rim), "extra_shells": 1,
                  "boundary_edges_added": count_boundary_edges(f) - boundary_before}


def plant(v, f, name, level):
    if name == "holes":
        return plant_holes(v, f)
    if name == "fins":
        return plant_fins(v, f)
    if name == "flipped":
        return plant_flipped(v, f)
    if name == "piercing":
        return plant_piercing(v, f, level)
    if name == "duplicates":
        return plant_duplicates(v, f)
    if name == "slivers":
        return plant_slivers(v, f)
    if name == "seam":
        return plant_seam(v, f)
    raise ValueError(name)


DEFECTS = ["holes", "fins", "flipped", "piercing", "duplicates", "slivers", "seam"]


# ----------------------------------------------------------------------------- tiny cases

def tetra():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    return v, f


def tiny_cases():
    """Hand-made meshes of a few faces, each isolating one definitional question."""
    cases = {}
    v, f = tetra()
    cases["tiny_tetra"] = (v, f)
    # Bowtie: two tetrahedra that share only vertex 0 -> 1 non-manifold vertex.
    v2 = -v[1:]
    # The point reflection turns the copy inside out, so its faces are reversed too.
    cases["tiny_bowtie"] = (np.concatenate([v, v2]),
                            np.concatenate([f, np.where(f == 0, 0, f + 3)[:, ::-1]]))
    # Open bowtie: two triangles sharing one vertex (boundary everywhere).
    cases["tiny_open_bowtie"] = (np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], float),
                                 np.array([[0, 1, 2], [0, 3, 4]]))
    # Fin on a tetrahedron's edge.
    cases["tiny_fin"] = (np.concatenate([v, [[1.0, 1.0, -0.5]]]),
                         np.concatenate([f, [[2, 1, 4]]]))
    # One face flipped.
    ff = f.copy()
    ff[3] = ff[3][::-1]
    cases["tiny_flipped_face"] = (v, ff)
    # Triangle soup of the tetrahedron (as STL import gives).
    cases["tiny_soup"] = (v[f.reshape(-1)], np.arange(12).reshape(4, 3))
    # Duplicate face.
    cases["tiny_duplicate"] = (v, np.concatenate([f, [[2, 3, 1]]]))
    # Coplanar overlap: two triangles in z=0 overlapping, sharing no vertex.
    cases["tiny_coplanar_overlap"] = (
        np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, 0], [2.5, 0.5, 0], [0.5, 2.5, 0]], float),
        np.array([[0, 1, 2], [3, 4, 5]]))
    # Piercing: two triangles crossing transversally, sharing no vertex.
    cases["tiny_piercing"] = (
        np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, 1.5, 0.5]], float),
        np.array([[0, 1, 2], [3, 4, 5]]))
    # Adjacent faces (shared edge) folded onto each other: they overlap beyond the edge.
    cases["tiny_folded_adjacent"] = (
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.8, 0]], float),
        np.array([[0, 1, 2], [1, 0, 3]]))
    # Two faces sharing only a vertex, the second piercing the first.
    cases["tiny_vertex_shared_piercing"] = (
        np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1]], float),
        np.array([[0, 1, 2], [0, 3, 4]]))
    # Exactly collinear sliver far from the origin: a, a + w, a + 2w on a 2**-10 grid (exact
    # in float32 at |x| < 4096).  Its area is exactly zero, but Blender's calc_area (Newell's
    # formula on absolute coordinates, float32) gives ~1.4e-4, above the Toolbox threshold.
    grid = 2.0 ** -10
    a = np.round(np.array([1000.3, 2000.7, 3000.1]) / grid) * grid
    w = np.round(np.array([0.37, 0.61, 0.23]) / grid) * grid
    far = np.array([a, a + 2 * w, a + w, a + [0.0, 1.0, 0.0]])
    assert (far.astype(np.float32).astype(np.float64) == far).all()
    cases["tiny_far_collinear"] = (far, np.array([[0, 1, 2], [1, 0, 3]]))
    # Distinct vertices at the same position, faces otherwise a closed tetrahedron.
    vs = np.concatenate([v, v[[1]]])
    fs = f.copy()
    fs[3] = [4, 2, 3]
    cases["tiny_unwelded_vertex"] = (vs, fs)
    return cases


# ----------------------------------------------------------------------------- writers

def write_ply(path, v, f):
    v32 = np.ascontiguousarray(v, dtype="<f4")
    faces = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = f
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment meshflow bench/check/make_meshes.py\n"
        f"element vertex {len(v32)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as out:
        out.write(header.encode("ascii"))
        out.write(v32.tobytes())
        out.write(faces.tobytes())


def write_obj(path, v, f):
    # float32 values printed with 9 significant digits round-trip exactly.
    v32 = np.asarray(v, dtype=np.float32).astype(np.float64)
    with open(path, "w") as out:
        out.write("# meshflow bench/check/make_meshes.py\n")
        np.savetxt(out, v32, fmt="v %.9g %.9g %.9g")
        np.savetxt(out, f + 1, fmt="f %d %d %d")


# ----------------------------------------------------------------------------- main

def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=pathlib.Path, default=DEFAULT_OUT)
    ap.add_argument("--levels", type=int, nargs="+", default=[5, 6, 7, 8])
    ap.add_argument("--single-defect-levels", type=int, nargs="+", default=[5, 6])
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    manifest = {}

    def emit(name, v, f, planted, obj=False):
        vol = signed_volume(v, f)
        write_ply(args.out / f"{name}.ply", v, f)
        if obj:
            write_obj(args.out / f"{name}.obj", v, f)
        manifest[name] = {"vertices": int(len(v)), "faces": int(len(f)), "planted": planted,
                          "signed_volume_f64": vol}
        print(f"{name:32s} {len(v):9d} v {len(f):9d} f  volume {vol:+.5f}  {planted}")

    for level in args.levels:
        v, f = icosphere(level)
        assert len(f) == 20 * 4 ** level
        assert signed_volume(v, f) > 0, "icosphere must be wound outward"
        emit(f"ico{level}_clean", v, f, {})
        all_v, all_f, all_planted = v, f, {}
        for d in DEFECTS:
            if level in args.single_defect_levels:
                dv, df, planted = plant(v, f, d, level)
                emit(f"ico{level}_{d}", dv, df, planted)
            all_v, all_f, planted = plant(all_v, all_f, d, level)
            all_planted[d] = planted
        emit(f"ico{level}_all", all_v, all_f, all_planted, obj=(level == 5))

    for name, (v, f) in tiny_cases().items():
        emit(name, np.asarray(v, float), np.asarray(f, np.int64), {})

    (args.out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    print(f"wrote {len(manifest)} meshes to {args.out}")


if __name__ == "__main__":
    main()
