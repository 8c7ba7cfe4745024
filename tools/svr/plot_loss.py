#!/usr/bin/env python3
"""Loss curve of a `meshflow train-svr` run as a PNG (standard library only; the drawing is
tools/train/plot_loss.py's).

    python3 tools/svr/plot_loss.py .cache/train/svr-small -o models/svr-small-loss.png
"""
import argparse
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "train"))
from plot_loss import BLACK, BLUE, GREY, RED, Canvas, read_rows  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args()
    train = read_rows(f"{args.run_dir}/train_log.csv", ["loss"])
    val = read_rows(f"{args.run_dir}/val_log.csv", ["val_chamfer"])
    if not train and not val:
        raise SystemExit(f"{args.run_dir}: no train_log.csv or val_log.csv rows to plot")
    series = [("train loss", BLUE, [(s, v[0]) for s, v in train]), ("val Chamfer", RED, [(s, v[0]) for s, v in val])]
    values = [v for _, _, pts in series for _, v in pts if v > 0]
    steps = [s for _, _, pts in series for s, _ in pts]
    lo, hi = math.floor(math.log10(min(values))), math.ceil(math.log10(max(values)))
    if hi == lo:
        hi += 1
    s_max = max(max(steps), 1)
    W, H, left, right, top, bottom = 900, 560, 90, 20, 50, 60
    c = Canvas(W, H)
    pw, ph = W - left - right, H - top - bottom
    X = lambda s: left + pw * s / s_max
    Y = lambda v: top + ph * (hi - math.log10(v)) / (hi - lo)
    for d in range(lo, hi + 1):
        c.line(left, Y(10.0 ** d), left + pw, Y(10.0 ** d), GREY)
        c.text(8, Y(10.0 ** d) - 5, f"1e{d}")
    for k in range(6):
        s = s_max * k / 5
        c.line(X(s), top, X(s), top + ph, GREY)
        c.text(X(s) - 12, top + ph + 10, f"{int(round(s))}")
    c.line(left, top, left, top + ph, BLACK)
    c.line(left, top + ph, left + pw, top + ph, BLACK)
    c.text(left + pw // 2 - 16, H - 22, "step")
    c.text(left, 14, "meshflow train-svr: Chamfer L2", scale=3)
    for i, (name, colour, pts) in enumerate(series):
        pts = [(s, v) for s, v in pts if v > 0]
        for (s0, v0), (s1, v1) in zip(pts, pts[1:]):
            c.line(X(s0), Y(v0), X(s1), Y(v1), colour, 2)
        for s, v in pts if len(pts) < 60 else []:
            c.dot(X(s) - 2, Y(v) - 2, colour, 5)
        lx, ly = left + pw - 190, top + 12 + 18 * i
        c.line(lx, ly + 5, lx + 24, ly + 5, colour, 3)
        c.text(lx + 32, ly, name, colour)
    c.png(args.output)
    print(f"wrote {args.output}: {len(train)} train rows, {len(val)} val rows")


if __name__ == "__main__":
    main()
