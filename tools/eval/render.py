"""Input clouds beside the meshes each method made of them, one row per shape, for looking at
the evaluation's outputs (matplotlib, shaded faces; runs in .cache/venv-bench):

    .cache/venv-bench/bin/python tools/eval/render.py --out docs/images/x.png \
        --ids proc-torus-0003 proc-mug-0011 --cond clean \
        --method "Alpha Wrap=.cache/eval/clean/alpha-wrap-meshes" --method "Poisson d5=.cache/eval/clean/poisson-d5-meshes"

The default path's failure pictures (docs/images/eval-default-path-failures-<cond>.png) are
made from an eval root's surface.jsonl and meshes by `STAGES=failure-pictures tools/eval/run.sh`:

    .cache/venv-bench/bin/python tools/eval/render.py --out docs/images/eval-default-path-failures-noisy.png \
        --failures .cache/eval/noisy/surface.jsonl --inputs .cache/eval/inputs/noisy \
        --method "default path=.cache/eval/noisy/surface-meshes" --rows "default path=.cache/eval/noisy/surface.jsonl"

(--failures: the ids of that JSONL's judged rows, ground truth one closed shell of known genus,
without the right topology or without an output, in the file's order.)

The cloud is the method's input (the data set's points, or --inputs for the noisy set); each
mesh is drawn with its faces lit from one direction, so holes, bridges and blobs show. The
title of each panel gives the shape id, the faces, and (with --rows) the row's genus and Chamfer.
"""
import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

LIGHT = np.array([0.4, 0.8, 0.45]) / np.linalg.norm([0.4, 0.8, 0.45])


def read_mesh(path):
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(path))
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def find_mesh(folder, sid):
    for ext in ("obj", "ply", "stl"):
        p = Path(folder) / f"{sid}.{ext}"
        if p.is_file():
            return p
    return None


def view(xyz):
    """Y-up data to matplotlib's Z-up axes (x, z, y)."""
    return xyz[..., [0, 2, 1]]


def draw_mesh(ax, vertices, faces):
    tri = view(vertices)[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    shade = 0.25 + 0.75 * np.clip(np.abs(normals @ LIGHT[[0, 2, 1]]), 0, 1)
    colours = np.stack([shade * 0.75, shade * 0.8, shade * 0.9, np.ones_like(shade)], axis=1)
    ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, edgecolors="none"))


def setup(ax, pts, title):
    lo, hi = pts.min(0), pts.max(0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2
    for set_lim, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), view(centre)):
        set_lim(c - half, c + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=25, azim=-55)
    ax.set_axis_off()
    ax.set_title(title, fontsize=7)


def failed_ids(path):
    """Ids of the judged rows (the ground truth one closed shell of known genus, as eval.py's
    tables judge them) that have the wrong topology or no output (an error row)."""
    out = []
    for line in open(path):
        if not line.strip():
            continue
        r = json.loads(line)
        judged = r.get("gt_closed") and r.get("gt_shells") == 1 and r.get("gt_genus") is not None
        if judged and not r.get("right_topology"):
            out.append(r["id"])
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--ids", nargs="+", default=[])
    p.add_argument("--failures", help="JSONL of meshflow eval rows: add the ids of its judged rows with the wrong "
                   "topology or no output")
    p.add_argument("--data", default=".cache/data")
    p.add_argument("--inputs", help="folder of <id>.npy input clouds (default: the data set's points)")
    p.add_argument("--method", action="append", default=[], help="LABEL=FOLDER of <id>.obj/.ply meshes")
    p.add_argument("--rows", action="append", default=[], help="LABEL=JSONL of meshflow eval rows, for the titles")
    args = p.parse_args()
    if args.failures:
        args.ids += [sid for sid in failed_ids(args.failures) if sid not in args.ids]
    if not args.ids:
        p.error("no shapes to draw (give --ids, or --failures with a failed row)")
    methods = [m.rsplit("=", 1) for m in args.method]
    rows = {}
    for spec in args.rows:
        label, path = spec.rsplit("=", 1)
        rows[label] = {json.loads(l)["id"]: json.loads(l) for l in open(path) if l.strip()}
    fig = plt.figure(figsize=(2.6 * (1 + len(methods)), 2.6 * len(args.ids)))
    for i, sid in enumerate(args.ids):
        if args.inputs:
            cloud = np.load(Path(args.inputs) / f"{sid}.npy")[:, :3]
        else:
            cloud = np.load(Path(args.data) / "points" / f"{sid}.npy").astype(np.float32)[:, :3]
        ax = fig.add_subplot(len(args.ids), 1 + len(methods), i * (1 + len(methods)) + 1, projection="3d")
        v = view(cloud)
        ax.scatter(v[:, 0], v[:, 1], v[:, 2], s=0.2, c=v[:, 2], cmap="viridis")
        setup(ax, cloud, f"{sid}\ninput, {len(cloud)} points")
        for j, (label, folder) in enumerate(methods):
            ax = fig.add_subplot(len(args.ids), 1 + len(methods), i * (1 + len(methods)) + 2 + j, projection="3d")
            path = find_mesh(folder, sid)
            if path is None:
                setup(ax, cloud, f"{label}: no mesh")
                continue
            vertices, faces = read_mesh(path)
            draw_mesh(ax, vertices, faces)
            r = rows.get(label, {}).get(sid)
            extra = f", genus {r.get('genus')} (truth {r.get('gt_genus')}), CD {r.get('chamfer_x1e3', float('nan')):.2f}" if r else ""
            setup(ax, cloud, f"{label}\n{len(faces)} faces{extra}")
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)


if __name__ == "__main__":
    main()
