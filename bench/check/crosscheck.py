#!/usr/bin/env python3
"""Cross-check `meshflow check --json` against trimesh, Open3D, PyMeshLab and Blender.

Run in the bench venv (bench/check/run.sh sets it up):
    .cache/venv-bench/bin/python bench/check/crosscheck.py [--details FILE]

Every comparison is one of two kinds:
  same  the two definitions are the same, so the counts must be equal; a difference
        is a bug (ours or the peer's) and makes the script exit 1;
  info  the definitions differ in a known way (written next to the rule and in
        RESULTS.md); the values are shown, marked agree or differs, and never fail.
Where make_meshes.py planted a defect, its exact count is checked too ("planted").
"""
import argparse
import json
import os
import pathlib
import subprocess
import sys

import numpy as np

import peers

MESHES = pathlib.Path(__file__).resolve().parents[2] / ".cache" / "bench" / "meshes"
# run.sh passes a copy of the binary, so a rebuild by someone else mid-run changes nothing.
MESHFLOW = pathlib.Path(os.environ.get("MESHFLOW", peers.REPO / "target" / "release" / "meshflow"))
OPEN3D_SELF_INTERSECTION_MAX_FACES = 21000   # all-pairs: ~4 s at 20k, 65 s at 80k

# Meshes whose only contacts between faces are transversal crossings of faces that share
# no vertex: here every self-intersection test must find the same faces.
TRANSVERSAL_ONLY = ("clean", "holes", "fins", "flipped", "piercing")


def ours(path, weld=False):
    proc = subprocess.run([str(MESHFLOW), "check", str(path), "--json"] + (["--weld"] if weld else []),
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"meshflow check {path} exited {proc.returncode}: {proc.stderr.strip()}")
    return json.loads(proc.stdout)


def mesh_names(max_level):
    manifest = json.loads((MESHES / "manifest.json").read_text())
    names = [n for n in manifest if n.startswith("tiny_")]
    for level in range(5, max_level + 1):
        names += [n for n in manifest if n.startswith(f"ico{level}_")]
    return manifest, names


def planted_expectations(name, entry):
    """Exact counts that follow from what make_meshes.py planted (None: not implied)."""
    p = entry["planted"]
    if name.startswith("tiny_"):
        return {}
    parts = p if "holes" in p and isinstance(p["holes"], dict) else {name.split("_", 1)[1]: p}
    exp = {"boundary_edges": 0, "non_manifold_edges": 0, "inconsistent_edges": 0,
           "duplicate_faces": 0, "degenerate_faces": 0, "shells": 1,
           "non_manifold_vertices": 0, "unwelded_extra_vertices": 0}
    for defect, d in parts.items():
        exp["boundary_edges"] += d.get("boundary_edges_added", 0)
        exp["non_manifold_edges"] += d.get("non_manifold_edges_added", 0)
        exp["inconsistent_edges"] += d.get("inconsistent_edges_added", 0)
        exp["duplicate_faces"] += d.get("duplicate_faces_added", 0)
        exp["degenerate_faces"] += d.get("degenerate_faces_added", 0)
        exp["shells"] += d.get("extra_shells", 0)
        exp["unwelded_extra_vertices"] += d.get("seam_vertices", 0)
    if name.endswith("_clean"):
        exp["self_intersecting_faces"] = 0
    return exp


class Table:
    def __init__(self):
        self.rows = []      # (mesh, check, tool, kind, ours, theirs, ok, note)

    def add(self, mesh, check, tool, kind, ours_value, theirs, note=""):
        if theirs is None or ours_value is None:
            return
        if isinstance(ours_value, float) or isinstance(theirs, float):
            ok = abs(float(ours_value) - float(theirs)) <= 1e-6 * max(1.0, abs(float(theirs)))
        else:
            ok = ours_value == theirs
        self.rows.append((mesh, check, tool, kind, ours_value, theirs, ok, note))

    def failures(self):
        return [r for r in self.rows if r[3] in ("same", "planted") and not r[6]]


def compare(table, name, path, entry, blender, with_open3d_si):
    v, f = peers.read_ply(path)
    o = ours(path)
    tm = peers.trimesh_counts(v, f)
    tmp = peers.trimesh_paper_counts(path)
    o3 = peers.open3d_counts(v, f, self_intersection=with_open3d_si)
    pm = peers.pymeshlab_counts(v, f)
    blender.load(path)
    bl = blender.counts()
    add = lambda *a, **k: table.add(name, *a, **k)  # noqa: E731

    add("vertices", "trimesh", "same", o["vertices"], len(v))
    add("faces", "trimesh", "same", o["faces"], len(f))

    add("boundary_edges", "Open3D", "same", o["boundary_edges"],
        o3["non_manifold_edges_strict"] - o3["non_manifold_edges_allow_boundary"],
        "nm_edges(allow_boundary=False) - nm_edges(True)")
    add("boundary_edges", "PyMeshLab", "same", o["boundary_edges"], pm["boundary_edges"])
    add("boundary_edges", "Blender", "same", o["boundary_edges"], bl["is_boundary_edges"],
        "BMEdge.is_boundary")

    add("non_manifold_edges", "Open3D", "same", o["non_manifold_edges"],
        o3["non_manifold_edges_allow_boundary"], "allow_boundary_edges=True")
    add("non_manifold_edges", "Blender", "same", o["non_manifold_edges"],
        bl["edges_with_3plus_faces"], "len(e.link_faces) >= 3")
    add("non_manifold_edges", "PyMeshLab", "info", o["non_manifold_edges"],
        pm["non_two_manifold_edges"], "counts each edge once per incident face")
    add("non_manifold_edges", "Blender not is_manifold", "info", o["non_manifold_edges"],
        bl["not_is_manifold_edges"], "not is_manifold: boundary edges count too")

    add("nm_edges_open3d_strict", "Open3D", "same", ours_open3d_strict(o),
        o3["non_manifold_edges_strict"], "allow_boundary_edges=False (the paper's)")
    add("nm_edges_open3d_strict", "Blender", "same", ours_open3d_strict(o),
        bl["not_is_manifold_edges"], "not BMEdge.is_manifold (no wire edges here)")

    add("non_manifold_vertices", "Open3D", "same", o["non_manifold_vertices"],
        o3["non_manifold_vertices"], "faces around v not one edge-connected fan")
    add("non_manifold_vertices", "PyMeshLab", "info", o["non_manifold_vertices"],
        pm["non_two_manifold_vertices"], "VCG skips vertices on non-manifold edges")
    add("non_manifold_vertices", "Blender", "info", o["non_manifold_vertices"],
        bl["not_is_manifold_verts"], "also flags vertices of edges with 3+ faces")

    add("inconsistent_edges", "Blender", "same", o["inconsistent_edges"],
        bl["manifold_not_contiguous_edges"], "is_manifold and not is_contiguous")
    add("winding_consistent", "trimesh", "same", o["inconsistent_edges"] == 0,
        tm["is_winding_consistent"], "is_winding_consistent (edges with exactly 2 faces)")
    add("orientable", "Open3D", "info", o["inconsistent_edges"] == 0, o3["is_orientable"],
        "is_orientable: could it be oriented, not is it; False on non-manifold edges")

    add("nm_faces", "trimesh", "same", o["nm_faces"], tm["nm_faces"],
        "face_adjacency pairs with normal dot < 0 (process=False)")
    add("nm_faces", "trimesh paper load", "info", o["nm_faces"], tmp["nm_faces_paper_load"],
        "trimesh.load merges vertices first, as the NMF evaluation does")

    si_kind = "same" if name.split("_", 1)[1] in TRANSVERSAL_ONLY or name == "tiny_piercing" \
        else "info"
    if with_open3d_si:
        add("self_intersecting_faces", "Open3D", si_kind, o["self_intersecting_faces"],
            o3["self_intersecting_faces"], "skips pairs sharing a vertex index; counts faces that only touch")
        add("self_intersecting_pairs", "Open3D", si_kind, o["self_intersecting_pairs"],
            o3["self_intersecting_pairs"])
    add("self_intersecting_faces", "PyMeshLab", si_kind, o["self_intersecting_faces"],
        pm["self_intersecting_faces"], "misses coplanar overlaps of faces sharing < 3 vertices; counts faces that only touch")
    add("self_intersecting_faces", "Blender", si_kind, o["self_intersecting_faces"],
        bl["bvh_overlap_faces_toolbox_eps_1e-5"], "BVHTree.overlap, Toolbox epsilon 1e-5; skips pairs sharing 2+ vertices; misses coplanar")
    add("self_intersecting_pairs", "Blender", si_kind, o["self_intersecting_pairs"],
        bl["bvh_overlap_pairs_toolbox_eps_1e-5"])
    add("self_intersecting_faces", "Blender eps=0", "info", o["self_intersecting_faces"],
        bl["bvh_overlap_faces_eps_0"], "BVHTree.FromBMesh(bm, epsilon=0)")

    add("duplicate_faces", "trimesh", "same", o["duplicate_faces"], tm["duplicate_faces"],
        "faces - unique_faces() (same vertex set)")
    add("duplicate_faces", "PyMeshLab", "same", o["duplicate_faces"],
        pm["duplicate_faces_removed"], "meshing_remove_duplicate_faces")

    add("degenerate_faces", "trimesh", "same", o["degenerate_faces"], tm["zero_area_faces"],
        "area_faces == 0 (float64)")
    add("degenerate_faces", "PyMeshLab", "same", o["degenerate_faces"], pm["null_faces_removed"],
        "meshing_remove_null_faces")
    add("degenerate_faces", "Blender", "info", o["degenerate_faces"], bl["zero_calc_area_faces"],
        "BMFace.calc_area() == 0 (float32)")
    add("degenerate_faces", "Blender Toolbox", "info", o["degenerate_faces"],
        bl["toolbox_degenerate_faces"], "calc_area() <= 1e-4 (threshold, not exact)")

    add("unwelded_vertices", "trimesh", "same", ours_unwelded_extra(o),
        tm["unwelded_extra_vertices"], "vertices - unique positions")
    add("unwelded_vertices", "PyMeshLab", "same", ours_unwelded_extra(o),
        pm["duplicate_vertices_removed"], "meshing_remove_duplicate_vertices")

    add("shells", "Open3D", "same", o["shells"], o3["clusters"], "cluster_connected_triangles")
    add("shells", "PyMeshLab", "same", o["shells"], pm["connected_components_number"])
    add("shells", "Blender", "same", o["shells"], bl["shells"], "edge walk over link_faces")
    add("shells", "trimesh", "info", o["shells"], tm["face_adjacency_components"],
        "face_adjacency drops edges with 3+ faces")
    add("shells", "trimesh body_count", "info", o["shells"], tm["body_count"],
        "vertex-connected, not edge-connected")

    add("euler_characteristic", "trimesh", "same", o["euler_characteristic"],
        tm["euler_number"], "V - E + F")
    add("genus", "PyMeshLab", "info", o["genus"], pm["genus"], "-1 when not 2-manifold")
    add("watertight", "trimesh", "same", o["watertight"], tm["is_watertight"],
        "every edge exactly 2 faces (by index)")
    add("watertight", "Open3D", "info", o["watertight"], o3["is_watertight"],
        "also needs vertex-manifold and no self-intersection")
    add("volume", "numpy", "same", float(o["volume"]), tetra_volume(v, f),
        "sum of signed origin tetrahedra, float64")
    closed_consistent = tm["is_watertight"] and tm["is_winding_consistent"]
    add("volume", "trimesh", "same" if closed_consistent else "info", float(o["volume"]),
        tm["volume"], "Eberly's surface integral: equal only on closed, consistent meshes")

    paper = o.get("paper", {})
    e3 = 3 * len(f)
    add("paper NM-vertices ratio", "Open3D", "same", paper_value(paper, "vert"),
        o3["non_manifold_vertices"] / len(v) * 1e5 if len(v) else 0.0, "x1e5 of V")
    add("paper NM-edges ratio", "Open3D", "same", paper_value(paper, "edge"),
        o3["non_manifold_edges_strict"] / e3 * 1e5 if e3 else 0.0, "x1e5 of E = 3F")
    add("paper NM-faces ratio", "trimesh", "same", paper_value(paper, "face"),
        tm["nm_faces"] / e3 * 100 if e3 else 0.0, "% of E = 3F")

    derived = dict(o, unwelded_extra_vertices=ours_unwelded_extra(o))
    for check, value in planted_expectations(name, entry).items():
        add(check, "planted", "planted", derived[check], value)
    return o


def weld_arrays(v, f):
    """Merge vertices at identical positions (exact float equality), as --weld should."""
    unique, inverse = np.unique(v, axis=0, return_inverse=True)
    return unique, inverse.reshape(-1)[f]


def compare_welded(table, name, path):
    """`meshflow check --weld` against the peers run on arrays welded here in numpy."""
    o = ours(path, weld=True)
    v, f = weld_arrays(*peers.read_ply(path))
    tm = peers.trimesh_counts(v, f)
    o3 = peers.open3d_counts(v, f, self_intersection=False)
    pm = peers.pymeshlab_counts(v, f)
    add = lambda *a, **k: table.add(name + " --weld", *a, **k)  # noqa: E731
    add("vertices", "numpy weld", "same", o["vertices"], len(v))
    add("unwelded_vertices", "numpy weld", "same", o["unwelded_vertices"], 0)
    add("boundary_edges", "PyMeshLab", "same", o["boundary_edges"], pm["boundary_edges"])
    add("non_manifold_edges", "Open3D", "same", o["non_manifold_edges"],
        o3["non_manifold_edges_allow_boundary"])
    add("non_manifold_vertices", "Open3D", "same", o["non_manifold_vertices"],
        o3["non_manifold_vertices"])
    add("shells", "Open3D", "same", o["shells"], o3["clusters"])
    add("nm_faces", "trimesh", "same", o["nm_faces"], tm["nm_faces"])
    add("watertight", "trimesh", "same", o["watertight"], tm["is_watertight"])


def tetra_volume(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def ours_open3d_strict(o):
    for key in ("non_manifold_edges_open3d", "non_manifold_edges_strict",
                "non_manifold_edges_with_boundary", "nm_edges_open3d"):
        if key in o:
            return o[key]
    return o["boundary_edges"] + o["non_manifold_edges"]


def ours_unwelded_extra(o):
    """Ours counts every vertex that shares its position (both copies); the peers count
    the copies a merge would remove.  Positions with copies tell one from the other."""
    return o["unwelded_vertices"] - o["unwelded_positions"]


def paper_value(paper, word):
    for key, value in paper.items():
        if word in key.lower():
            return value
    return None


def summarise(table):
    tools = []
    checks = []
    for r in table.rows:
        if r[2] not in tools:
            tools.append(r[2])
        if r[1] not in checks:
            checks.append(r[1])
    cell = {}
    for mesh, check, tool, kind, a, b, ok, note in table.rows:
        c = cell.setdefault((check, tool), {"n": 0, "ok": 0, "bugs": 0, "strict": 0})
        c["n"] += 1
        c["ok"] += ok
        c["strict"] += kind in ("same", "planted")
        c["bugs"] += (not ok) and kind in ("same", "planted")
    lines = ["| check | " + " | ".join(tools) + " |",
             "|---|" + "---|" * len(tools)]
    for check in checks:
        row = [check]
        for tool in tools:
            c = cell.get((check, tool))
            if c is None:
                row.append("")
            elif c["ok"] == c["n"]:
                row.append(f"agree {c['n']}/{c['n']}" + ("" if c["strict"] else " (info)"))
            elif c["bugs"]:
                row.append(f"DIFFERS (bug) {c['bugs']}/{c['n']}")
            else:
                row.append(f"differs {c['n'] - c['ok']}/{c['n']} (definition)")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines), cell


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-level", type=int, default=6)
    ap.add_argument("--details", type=pathlib.Path, help="write every comparison here (markdown)")
    args = ap.parse_args()
    if not MESHFLOW.exists():
        sys.exit(f"{MESHFLOW} not built: cargo build --release -p meshflow-cli")
    manifest, names = mesh_names(args.max_level)
    table = Table()
    blender = peers.BlenderPeer()
    try:
        for name in names:
            path = MESHES / f"{name}.ply"
            si = manifest[name]["faces"] <= OPEN3D_SELF_INTERSECTION_MAX_FACES
            o = compare(table, name, path, manifest[name], blender, si)
            obj = MESHES / f"{name}.obj"
            if obj.exists():  # the same mesh through the OBJ reader must give the same report
                o_obj = ours(obj)
                for key in ("vertices", "faces", "boundary_edges", "non_manifold_edges",
                            "non_manifold_vertices", "inconsistent_edges", "nm_faces",
                            "self_intersecting_faces", "duplicate_faces", "degenerate_faces",
                            "unwelded_vertices", "shells"):
                    table.add(name, key, "ours .obj", "same", o[key], o_obj[key])
            if any(k in name for k in ("seam", "_all", "soup", "unwelded")):
                compare_welded(table, name, path)
            print(f"checked {name}", file=sys.stderr)
    finally:
        blender.close()

    summary, _ = summarise(table)
    print("## Cross-check summary (meshes agreeing / meshes compared)\n")
    print(summary)
    print("\n## Differences\n")
    print("| mesh | check | tool | kind | ours | theirs | definition |")
    print("|---|---|---|---|---|---|---|")
    for mesh, check, tool, kind, a, b, ok, note in table.rows:
        if not ok:
            print(f"| {mesh} | {check} | {tool} | {kind} | {a} | {b} | {note} |")
    if args.details:
        with open(args.details, "w") as out:
            out.write("| mesh | check | tool | kind | ours | theirs | agree |\n|---|---|---|---|---|---|---|\n")
            for mesh, check, tool, kind, a, b, ok, note in table.rows:
                out.write(f"| {mesh} | {check} | {tool} | {kind} | {a} | {b} | {'yes' if ok else 'NO'} |\n")
    failures = table.failures()
    versions = versions_line(blender.version)
    print(f"\n{versions}")
    if failures:
        print(f"\n{len(failures)} comparisons that must agree by definition differ.")
        sys.exit(1)
    print("\nEvery comparison that must agree by definition agrees.")


def versions_line(blender_version):
    from importlib.metadata import version
    import open3d
    import trimesh
    return (f"trimesh {trimesh.__version__}, Open3D {open3d.__version__}, "
            f"PyMeshLab {version('pymeshlab')}, numpy {np.__version__}, bpy {blender_version}")


if __name__ == "__main__":
    main()
