#!/usr/bin/env python3
"""The SVR table from tools/svr/eval.sh's output folder (numpy needed for the raw Chamfer).

    python tools/svr/table.py .cache/eval/svr

Rows: image → svr points → NMF, and ground-truth points → NMF, on the same shapes, with the
paper's columns (Chamfer-L2 ×10³ on 10k samples in the unit sphere, normal consistency,
F-score @1 %, NM-V, NM-E, NM-F, SI, time), plus the network's own points against the
ground truth (Chamfer of the raw 1024 points, before NMF).
"""
import json
import os
import sys

import numpy as np

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", ".cache", "data")


def chamfer(a, b):
    d = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    return float(d.min(1).mean() + d.min(0).mean())


def main():
    out = sys.argv[1]
    with open(os.path.join(out, "predicted", "times.json")) as f:
        net_times = json.load(f)
    ids = [l.strip() for l in open(os.path.join(out, "ids.txt")) if l.strip()]
    raw = []
    for i in ids:
        p = np.load(os.path.join(out, "predicted", f"{i}.npy")).astype(np.float64)
        g = np.load(os.path.join(DATA, "points", f"{i}.npy"))[:, :3].astype(np.float64)
        g = g[np.random.default_rng(0).choice(len(g), 2048, replace=False)]
        raw.append(chamfer(p, g - 0.0))
    print(f"network points vs GT (Chamfer-L2 x1e3, 1024 predicted vs 2048 GT, {len(ids)} shapes): "
          f"{1e3 * np.mean(raw):.2f} (median {1e3 * np.median(raw):.2f})")
    header = "| input → NMF | shapes | CD-L2 ×10³ ↓ | NC ↑ | F@1% ↑ | NM-V ↓ | NM-E ↓ | NM-F % ↓ | SI % ↓ | certified % | time s ↓ |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    for label, name in (("svr", "one test render → svr-small points"), ("points", "ground-truth points (10k)")):
        with open(os.path.join(out, f"{label}.summary.json")) as f:
            s = json.load(f)["groups"]["all"]
        seconds = s["seconds"]
        if label == "svr":
            seconds += float(np.mean([net_times[i] for i in ids]))
        print(f"| {name} | {s['shapes']} | {s['chamfer_x1e3']:.2f} | {s['normal_consistency']:.3f} | "
              f"{s['fscore']:.4f} | {s['nm_vertices_1e5']:.1f} | {s['nm_edges_1e5']:.1f} | {s['nm_faces_percent']:.2f} | "
              f"{s['self_intersection_percent']:.2f} | {s['certified_percent']:.0f} | {seconds:.2f} |")


if __name__ == "__main__":
    main()
