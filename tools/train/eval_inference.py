#!/usr/bin/env python3
"""Chamfer of a trained model through the real inference path, on shapes spread over a split.

    .venv/bin/python tools/train/eval_inference.py models/nmf-small.safetensors --split val -n 24

For each shape: `meshflow reconstruct` (level-4 template, dopri5 rtol = atol = 1e-5, the
certification loop) on the shape's 10,000 points; then 10,000 area-weighted samples of the
output mesh against those points: Chamfer-L2 (squared, mean each way, summed), ×10³ in the
table as the paper reports it. Also counts certified single closed shells. Needs numpy.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np


def read_obj(path):
    v, f = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                v.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                f.append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
    return np.array(v, np.float64), np.array(f, np.int64)


def sample_mesh(v, f, n, rng):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    face = rng.choice(len(f), size=n, p=area / area.sum())
    r, t = np.sqrt(rng.random(n))[:, None], rng.random(n)[:, None]
    return (1 - r) * a[face] + r * (1 - t) * b[face] + r * t * c[face]


def one_way(x, y):
    best = np.empty(len(x))
    yy = (y * y).sum(1)
    for s in range(0, len(x), 1000):
        xs = x[s:s + 1000]
        d = (xs * xs).sum(1)[:, None] + yy[None, :] - 2 * xs @ y.T
        best[s:s + 1000] = np.maximum(d.min(1), 0)
    return best.mean()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("--data", default=".cache/data")
    ap.add_argument("--split", default="val")
    ap.add_argument("-n", type=int, default=24)
    ap.add_argument("--meshflow", default="target/release/meshflow")
    ap.add_argument("--ellipsoid-baseline", action="store_true",
                    help="also score the box-fitted ellipsoid (centre and semi-axes from the points' bounding box), "
                         "a reference for what a shape-agnostic blob achieves")
    args = ap.parse_args()
    every = [l.strip() for l in open(f"{args.data}/splits/{args.split}.txt") if l.strip()]
    # Spread over the list (it is grouped by source), as the trainer's val subset.
    n = max(1, min(args.n, len(every)))
    ids = [every[i * len(every) // n] for i in range(n)]
    rng = np.random.default_rng(0)
    rows = []
    baseline = []
    with tempfile.TemporaryDirectory() as tmp:
        for shape_id in ids:
            pts = np.load(f"{args.data}/points/{shape_id}.npy").astype(np.float64)[:, :3]
            npy, obj = os.path.join(tmp, "in.npy"), os.path.join(tmp, "out.obj")
            np.save(npy, pts.astype(np.float32))
            out = subprocess.run([args.meshflow, "reconstruct", npy, "-o", obj, "--mode", "preview", "--model", args.model, "--json"],
                                 capture_output=True, text=True)
            if out.returncode != 0:
                print(f"{shape_id}: reconstruct failed: {out.stderr.strip()}", file=sys.stderr)
                rows.append((shape_id, float("nan"), False, 0, 0.0))
                continue
            rep = json.loads(out.stdout)
            if args.ellipsoid_baseline:
                lo, hi = pts.min(0), pts.max(0)
                d = rng.normal(size=(10000, 3))
                ell = (hi + lo) / 2 + (hi - lo) / 2 * d / np.linalg.norm(d, axis=1, keepdims=True)
                baseline.append(one_way(ell, pts) + one_way(pts, ell))
            v, f = read_obj(obj)
            samples = sample_mesh(v, f, 10000, rng)
            cd = one_way(samples, pts) + one_way(pts, samples)
            rows.append((shape_id, cd, rep["certified"], rep["report"]["shells"], rep["timings_ms"]["total"]))
            print(f"{shape_id:40s} CD×1e3 {cd * 1e3:8.3f} certified {rep['certified']} shells {rep['report']['shells']}")
    cds = np.array([r[1] for r in rows])
    ok = sum(1 for r in rows if r[2] and r[3] == 1)
    print(json.dumps({
        "split": args.split, "shapes": len(rows), "chamfer_l2_x1e3_mean": float(np.nanmean(cds) * 1e3),
        "chamfer_l2_x1e3_median": float(np.nanmedian(cds) * 1e3), "certified_single_shell": ok,
        "mean_total_ms": float(np.mean([r[4] for r in rows])),
        **({"ellipsoid_baseline_x1e3_mean": float(np.mean(baseline) * 1e3)} if baseline else {}),
    }))


if __name__ == "__main__":
    main()
