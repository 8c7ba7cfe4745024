"""Helpers of tools/eval/run.sh (the issue-4 evaluation). Subcommands:

  noisy    write the noisy sparse inputs: per test shape 2,500 of its points (without
           replacement) plus Gaussian noise of sigma = 0.5% of its radius, seeded by the id
  poisson  screened Poisson (Open3D) per shape, resumable, with the seconds per shape
  fit      `meshflow reconstruct --mode fit` per shape of a stratified subset, resumable
  tables   the Markdown tables and goal verdicts from the JSONL results

Every method sees the same inputs: the data set's 10,000 points (clean) or the noisy set;
the ground truth is always the clean 10,000 points with normals (meshflow eval).
"""
import argparse
import collections
import csv
import json
import os
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np

NOISE_POINTS = 2500
NOISE_SIGMA = 0.005  # of the radius


def split_ids(data, split):
    return [l.strip() for l in open(Path(data) / "splits" / f"{split}.txt") if l.strip()]


def manifest(data):
    with open(Path(data) / "manifest.csv") as f:
        return {r["id"]: r for r in csv.DictReader(f)}


def load_points(data, sid):
    a = np.load(Path(data) / "points" / f"{sid}.npy").astype(np.float32)
    return a[:, :3], a[:, 3:6]


def cmd_noisy(args):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for sid in split_ids(args.data, args.split):
        path = out / f"{sid}.npy"
        if path.is_file():
            continue
        xyz, _ = load_points(args.data, sid)
        rng = np.random.default_rng(zlib.crc32(sid.encode()) ^ args.seed)
        radius = np.linalg.norm(xyz - xyz.mean(0), axis=1).max()
        pick = rng.choice(len(xyz), size=min(NOISE_POINTS, len(xyz)), replace=False)
        noisy = xyz[pick] + rng.normal(0.0, NOISE_SIGMA * radius, size=(len(pick), 3))
        tmp = out / f"{sid}.tmp.npy"
        np.save(tmp, noisy.astype(np.float32))
        os.replace(tmp, path)


def poisson_mesh(xyz, normals, depth):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    if normals is None:
        # Estimated normals, oriented consistently over a k-NN graph (no GT for noisy scans).
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.05, max_nn=30))
        pcd.orient_normals_consistent_tangent_plane(15)
    else:
        pcd.normals = o3d.utility.Vector3dVector(normals.astype(np.float64))
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth)
    return mesh


def cmd_poisson(args):
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    times_path = out / "times.json"
    times = json.loads(times_path.read_text()) if times_path.is_file() else {}
    ids = split_ids(args.data, args.split)[: args.limit] if args.limit else split_ids(args.data, args.split)
    for k, sid in enumerate(ids):
        if (out / f"{sid}.ply").is_file() and sid in times:
            continue
        if args.inputs:
            xyz, normals = np.load(Path(args.inputs) / f"{sid}.npy")[:, :3], None
        else:
            xyz, normals = load_points(args.data, sid)
        start = time.perf_counter()
        mesh = poisson_mesh(xyz, normals, args.depth)
        seconds = time.perf_counter() - start
        o3d.io.write_triangle_mesh(str(out / f"{sid}.ply"), mesh)
        times[sid] = seconds
        tmp = out / "times.json.tmp"
        tmp.write_text(json.dumps(times))
        os.replace(tmp, times_path)
        print(f"poisson [{k + 1}/{len(ids)}] {sid}: {len(mesh.triangles)} faces {seconds:.2f}s", file=sys.stderr)


def cmd_calibrate(args):
    """Face counts of Poisson at each depth on the first shapes (to match NMF's 5120)."""
    for depth in args.depths:
        faces = []
        for sid in split_ids(args.data, args.split)[: args.limit]:
            xyz, normals = load_points(args.data, sid)
            faces.append(len(poisson_mesh(xyz, normals, depth).triangles))
        print(json.dumps({"depth": depth, "median_faces": float(np.median(faces)), "mean_faces": float(np.mean(faces))}))


def stratified_subset(data, split, per_category, total):
    """Up to `per_category` shapes of each category (in split order), then capped at `total`."""
    info = manifest(data)
    taken = collections.Counter()
    picked = []
    for sid in split_ids(data, split):
        c = info.get(sid, {}).get("category", "")
        if taken[c] < per_category:
            taken[c] += 1
            picked.append(sid)
    return picked[:total]


def cmd_subset(args):
    Path(args.out).write_text("\n".join(stratified_subset(args.data, args.split, args.per_category, args.total)) + "\n")


def cmd_fit(args):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    times_path = out / "times.json"
    times = json.loads(times_path.read_text()) if times_path.is_file() else {}
    ids = [l.strip() for l in open(args.ids) if l.strip()]
    for k, sid in enumerate(ids):
        if (out / f"{sid}.obj").is_file() and sid in times:
            continue
        source = Path(args.inputs) / f"{sid}.npy" if args.inputs else Path(args.data) / "points" / f"{sid}.npy"
        if not args.inputs:
            # The data set stores float16 (N, 6); the CLI reads float32 .npy.
            tmp_in = out / f"{sid}.input.npy"
            np.save(tmp_in, load_points(args.data, sid)[0])
            source = tmp_in
        start = time.perf_counter()
        cmd = [args.meshflow, "reconstruct", str(source), "-o", str(out / f"{sid}.obj"), "--mode", "fit"] + args.extra
        r = subprocess.run(cmd, capture_output=True, text=True)
        seconds = time.perf_counter() - start
        if not args.inputs:
            tmp_in.unlink(missing_ok=True)
        if r.returncode != 0:
            print(f"fit {sid}: exit {r.returncode}: {r.stderr.strip()[-300:]}", file=sys.stderr)
            continue
        times[sid] = seconds
        tmp = out / "times.json.tmp"
        tmp.write_text(json.dumps(times))
        os.replace(tmp, times_path)
        print(f"fit [{k + 1}/{len(ids)}] {sid}: {seconds:.1f}s", file=sys.stderr)


# ---------------------------------------------------------------- tables

COLUMNS = [
    ("CD×10³", "chamfer_x1e3", "{:.2f}"),
    ("NC", "normal_consistency", "{:.3f}"),
    ("F@1%", "fscore", "{:.3f}"),
    ("NM-V ×10⁵", "nm_vertices_1e5", "{:.1f}"),
    ("NM-E ×10⁵", "nm_edges_1e5", "{:.1f}"),
    ("NM-F %", "nm_faces_percent", "{:.3f}"),
    ("SI %", "self_intersection_percent", "{:.3f}"),
]


def read_rows(path):
    if not Path(path).is_file():
        return []
    return [json.loads(l) for l in open(path) if l.strip()]


def mean(rows, key):
    v = [r[key] for r in rows if isinstance(r.get(key), (int, float)) and np.isfinite(r[key])]
    return float(np.mean(v)) if v else None


def row_cells(rows, expected):
    ok = [r for r in rows if "error" not in r]
    cells = [f"{len(ok)}/{expected}" + ("" if len(rows) >= expected else " (partial)")]
    for _, key, fmt in COLUMNS:
        m = mean(ok, key)
        cells.append(fmt.format(m) if m is not None else "–")
    closed = sum(1 for r in ok if r.get("single_closed_shell"))
    cells.append(f"{100 * closed / len(rows):.1f}" if rows else "–")
    faces = mean(ok, "faces")
    cells.append(f"{faces:.0f}" if faces is not None else "–")
    t = mean(ok, "seconds")
    cells.append(f"{t:.2f}" if t is not None else "–")
    return cells


HEADER = ["method", "input", "shapes", *[c[0] for c in COLUMNS], "single closed shell %", "faces", "s/shape"]


def table(lines, entries, expected_of, group=None):
    lines.append("| " + " | ".join(HEADER) + " |")
    lines.append("|" + "---|" * len(HEADER))
    for label, condition, rows in entries:
        if group:
            rows = [r for r in rows if r.get("genus_class") == group]
        lines.append("| " + " | ".join([label, condition, *row_cells(rows, expected_of(label, condition, group))]) + " |")


def cmd_tables(args):
    root = Path(args.root)
    methods = [
        ("NMF pretrained", "nmf"),
        ("NMF + 3 Laplace", "nmf-laplace3"),
        ("MLP baseline (not certified)", "mlp"),
        ("Poisson depth 5 (NMF's face budget)", "poisson-d5"),
        ("Poisson depth 6", "poisson-d6"),
        ("NMF fit (subset)", "nmf-fit"),
        ("NMF pretrained (fit subset)", "nmf-fitsubset"),
    ]
    all_ids = split_ids(args.data, args.split)
    info = manifest(args.data)
    subset = [l.strip() for l in open(root / "fit_subset.txt")] if (root / "fit_subset.txt").is_file() else []
    classes = collections.Counter(
        ("genus 0" if info[s]["genus"] == "0" else "genus > 0" if info[s]["genus"] else "genus unknown") for s in all_ids
    )
    sub_classes = collections.Counter(
        ("genus 0" if info[s]["genus"] == "0" else "genus > 0" if info[s]["genus"] else "genus unknown") for s in subset
    )

    def expected(label, condition, group):
        sub = "subset" in label
        if group is None:
            return len(subset) if sub else len(all_ids)
        return (sub_classes if sub else classes)[group]

    entries = []
    for condition in ["clean", "noisy"]:
        for label, name in methods:
            rows = read_rows(root / condition / f"{name}.jsonl")
            if name == "nmf-fitsubset":
                rows = [r for r in read_rows(root / condition / "nmf.jsonl") if r["id"] in set(subset)]
            entries.append((label, condition, rows))
    lines = [
        f"Test split: {len(all_ids)} shapes ({classes['genus 0']} genus 0, {classes['genus > 0']} genus > 0, "
        f"{classes['genus unknown']} of unknown genus: the source mesh is not a closed manifold). "
        "Rows marked (partial) did not finish; their means are over the shapes done.",
        "",
        "### All test shapes",
        "",
    ]
    table(lines, entries, expected)
    for group in ["genus 0", "genus > 0", "genus unknown"]:
        lines += ["", f"### {group} (ground truth {group})", ""]
        table(lines, entries, expected, group)
    lines += ["", "### Goals (issue 4, held-out shapes)", ""]
    lines += goals(entries)
    text = "\n".join(lines) + "\n"
    if args.notes and Path(args.notes).is_file():
        text = Path(args.notes).read_text().replace("{{TABLES}}", text)
    Path(args.out).write_text(text)
    print(text)


def goals(entries):
    by = {(l, c): rows for l, c, rows in entries}
    out = []

    def ok_rows(label, cond):
        return [r for r in by.get((label, cond), []) if "error" not in r]

    for cond in ["clean", "noisy"]:
        nmf = ok_rows("NMF pretrained", cond)
        if not nmf:
            out.append(f"- {cond}: NMF pretrained has no results yet.")
            continue
        nmv = sum(r["nm_vertices"] for r in nmf)
        nme = sum(r["nm_edges_open3d"] for r in nmf)
        si = mean(nmf, "self_intersection_percent")
        nmfp = mean(nmf, "nm_faces_percent")
        closed = 100 * sum(1 for r in nmf if r["single_closed_shell"]) / len(nmf)
        cert = 100 * sum(1 for r in nmf if r.get("certified")) / len(nmf)
        verdict = lambda b: "**met**" if b else "**missed**"
        out.append(f"- {cond}, NMF pretrained ({len(nmf)} shapes, {cert:.1f}% certified):")
        out.append(f"  - 0 NM-vertices and 0 NM-edges: {nmv} / {nme} in total → {verdict(nmv == 0 and nme == 0)}")
        out.append(f"  - 0.00% self-intersections after certification: {si:.3f}% → {verdict(si == 0)}")
        out.append(f"  - NM-Faces below 0.71%: {nmfp:.3f}% → {verdict(nmfp < 0.71)}")
        out.append(f"  - 100% single closed shells: {closed:.1f}% → {verdict(closed == 100)}")
        fit = ok_rows("NMF fit (subset)", cond)
        base = {r["id"]: r for r in ok_rows("NMF pretrained (fit subset)", cond)}
        pairs = [(r["chamfer_x1e3"], base[r["id"]]["chamfer_x1e3"]) for r in fit if r["id"] in base]
        if pairs:
            f, p = np.mean([a for a, _ in pairs]), np.mean([b for _, b in pairs])
            better = sum(1 for a, b in pairs if a < b)
            out.append(
                f"  - fitting beats pretrained on Chamfer: {f:.2f} vs {p:.2f} on the same {len(pairs)} shapes "
                f"({better} of them improved) → {verdict(f < p)}"
            )
        else:
            out.append("  - fitting beats pretrained on Chamfer: **not measured** (no fitting results)")
        poisson = {r["id"]: r for r in ok_rows("Poisson depth 5 (NMF's face budget)", cond)}
        pairs = [(r["chamfer_x1e3"], poisson[r["id"]]["chamfer_x1e3"]) for r in nmf if r["id"] in poisson]
        if pairs:
            a, b = np.mean([x for x, _ in pairs]), np.mean([y for _, y in pairs])
            out.append(
                f"  - pretrained within 1.5× of Poisson's Chamfer: {a:.2f} vs {b:.2f} = {a / b:.2f}× "
                f"on {len(pairs)} shapes, Poisson at depth 5 (mean faces in the table) → {verdict(a <= 1.5 * b)}"
            )
        else:
            out.append("  - pretrained within 1.5× of Poisson's Chamfer: **not measured** (no Poisson results)")
    return out


BEGIN, END = "<!-- evaluation:begin (tools/eval/eval.py card) -->", "<!-- evaluation:end -->"


def cmd_card(args):
    """Put RESULTS.md's tables and goals into the model card's "Evaluation" section."""
    results = Path(args.results).read_text()
    body = results.split("## Results", 1)[1].strip()
    section = (
        f"{BEGIN}\n## Evaluation\n\n"
        "Issue 4's table on the held-out test split, clean and noisy sparse inputs "
        "(method details and metric definitions: `tools/eval/RESULTS.md`; rerun: `tools/eval/run.sh`).\n\n"
        + (Path(args.preface).read_text().strip() + "\n\n" if args.preface and Path(args.preface).is_file() else "")
        + body.replace("\n### ", "\n#### ").replace("\n## ", "\n### ")
        + f"\n{END}\n"
    )
    card = Path(args.card).read_text()
    if BEGIN in card and END in card:
        a = card.index(BEGIN)
        b = card.index(END) + len(END) + 1
        card = card[:a] + section + card[b:]
    else:
        card = card.rstrip("\n") + "\n\n" + section
    Path(args.card).write_text(card)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=".cache/data")
    p.add_argument("--split", default="test")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("noisy")
    s.add_argument("--out", required=True)
    s.add_argument("--seed", type=int, default=0)
    s = sub.add_parser("poisson")
    s.add_argument("--out", required=True)
    s.add_argument("--inputs")
    s.add_argument("--depth", type=int, default=6)
    s.add_argument("--limit", type=int)
    s = sub.add_parser("calibrate")
    s.add_argument("--depths", type=int, nargs="+", default=[5, 6, 7])
    s.add_argument("--limit", type=int, default=12)
    s = sub.add_parser("subset")
    s.add_argument("--out", required=True)
    s.add_argument("--per-category", type=int, default=2)
    s.add_argument("--total", type=int, default=40)
    s = sub.add_parser("fit")
    s.add_argument("--out", required=True)
    s.add_argument("--ids", required=True)
    s.add_argument("--inputs")
    s.add_argument("--meshflow", default="target/release/meshflow")
    s.add_argument("extra", nargs="*", help="extra `meshflow reconstruct` arguments (after --)")
    s = sub.add_parser("tables")
    s.add_argument("--root", default=".cache/eval")
    s.add_argument("--out", required=True)
    s.add_argument("--notes", help="Markdown with a {{TABLES}} line: the tables are put there")
    s = sub.add_parser("card")
    s.add_argument("--results", default="tools/eval/RESULTS.md")
    s.add_argument("--card", default="models/MODEL_CARD.md")
    s.add_argument("--preface", help="Markdown put before the tables (notes on this run)")
    args = p.parse_args()
    {"noisy": cmd_noisy, "poisson": cmd_poisson, "calibrate": cmd_calibrate, "subset": cmd_subset, "fit": cmd_fit, "tables": cmd_tables, "card": cmd_card}[
        args.cmd
    ](args)


if __name__ == "__main__":
    main()
