#!/usr/bin/env python3
"""Loss curve of a `meshflow train` run as a PNG, with only the Python standard library.

    python3 tools/train/plot_loss.py .cache/train/nmf-small -o models/nmf-small-loss.png

Reads RUN_DIR/train_log.csv (training loss, averaged over each log window) and
RUN_DIR/val_log.csv (validation Chamfer of M_p2 surface samples and of M_p0 vertices), and
draws them against the step on a log-scale y axis. Rows repeated by a resumed run (steps
after the checkpoint it resumed from) are taken from the later run.
"""
import argparse
import csv
import math
import struct
import zlib

# A 3×5 pixel font for the labels (each row is 3 bits, left pixel = 4).
FONT = {
    "0": [7, 5, 5, 5, 7], "1": [2, 6, 2, 2, 7], "2": [7, 1, 7, 4, 7], "3": [7, 1, 7, 1, 7],
    "4": [5, 5, 7, 1, 1], "5": [7, 4, 7, 1, 7], "6": [7, 4, 7, 5, 7], "7": [7, 1, 1, 2, 2],
    "8": [7, 5, 7, 5, 7], "9": [7, 5, 7, 1, 7], ".": [0, 0, 0, 0, 2], "-": [0, 0, 7, 0, 0],
    "e": [0, 7, 7, 4, 7], " ": [0, 0, 0, 0, 0], "_": [0, 0, 0, 0, 7], "=": [0, 7, 0, 7, 0],
    "a": [0, 6, 3, 5, 7], "c": [0, 7, 4, 4, 7], "d": [1, 7, 5, 5, 7], "h": [4, 4, 7, 5, 5],
    "i": [2, 0, 2, 2, 2], "l": [6, 2, 2, 2, 7], "m": [0, 7, 7, 5, 5], "n": [0, 6, 5, 5, 5],
    "o": [0, 7, 5, 5, 7], "p": [0, 7, 5, 7, 4], "r": [0, 7, 4, 4, 4], "s": [0, 7, 6, 1, 7],
    "t": [2, 7, 2, 2, 3], "v": [0, 5, 5, 5, 2], "x": [0, 5, 2, 2, 5], "y": [0, 5, 7, 1, 7],
    "f": [3, 4, 7, 4, 4], "w": [0, 5, 5, 7, 7], ":": [0, 2, 0, 2, 0], "D": [6, 5, 5, 5, 6],
    "C": [7, 4, 4, 4, 7], "M": [5, 7, 7, 5, 5], "L": [4, 4, 4, 4, 7], "V": [5, 5, 5, 5, 2],
}
WHITE, BLACK, GREY = (255, 255, 255), (0, 0, 0), (215, 215, 215)
BLUE, RED, ORANGE = (40, 90, 200), (210, 40, 40), (235, 150, 30)


class Canvas:
    def __init__(self, width, height):
        self.w, self.h = width, height
        self.px = [bytearray(WHITE * width) for _ in range(height)]

    def dot(self, x, y, colour, size=1):
        for dy in range(size):
            for dx in range(size):
                xx, yy = int(x) + dx, int(y) + dy
                if 0 <= xx < self.w and 0 <= yy < self.h:
                    self.px[yy][3 * xx:3 * xx + 3] = bytes(colour)

    def line(self, x0, y0, x1, y1, colour, size=1):
        steps = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
        for i in range(steps + 1):
            t = i / steps
            self.dot(x0 + (x1 - x0) * t, y0 + (y1 - y0) * t, colour, size)

    def text(self, x, y, s, colour=BLACK, scale=2):
        for ch in s:
            for row, bits in enumerate(FONT.get(ch, FONT[" "])):
                for col in range(3):
                    if bits & (4 >> col):
                        self.dot(x + col * scale, y + row * scale, colour, scale)
            x += 4 * scale

    def png(self, path):
        raw = b"".join(b"\x00" + bytes(row) for row in self.px)
        def chunk(tag, data):
            return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))
        with open(path, "wb") as f:
            f.write(b"\x89PNG\r\n\x1a\n")
            f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", self.w, self.h, 8, 2, 0, 0, 0)))
            f.write(chunk(b"IDAT", zlib.compress(raw, 9)))
            f.write(chunk(b"IEND", b""))


def read_rows(path, columns):
    """{step: (values...)}; a later row for the same step replaces an earlier one."""
    rows = {}
    try:
        with open(path, newline="") as f:
            for r in csv.DictReader(f):
                rows[int(r["step"])] = tuple(float(r[c]) for c in columns)
    except FileNotFoundError:
        pass
    return sorted(rows.items())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir")
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args()
    train = read_rows(f"{args.run_dir}/train_log.csv", ["loss"])
    val = read_rows(f"{args.run_dir}/val_log.csv", ["val_chamfer_p2", "val_chamfer_p0"])
    if not train and not val:
        raise SystemExit(f"{args.run_dir}: no train_log.csv or val_log.csv rows to plot")
    series = [
        ("train loss", BLUE, [(s, v[0]) for s, v in train]),
        ("val CD M_p2", RED, [(s, v[0]) for s, v in val]),
        ("val CD M_p0", ORANGE, [(s, v[1]) for s, v in val]),
    ]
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
    for d in range(lo, hi + 1):  # decades
        y = Y(10.0 ** d)
        c.line(left, y, left + pw, y, GREY)
        c.text(8, y - 5, f"1e{d}")
    for k in range(6):
        s = s_max * k / 5
        c.line(X(s), top, X(s), top + ph, GREY)
        c.text(X(s) - 12, top + ph + 10, f"{int(round(s))}")
    c.line(left, top, left, top + ph, BLACK)
    c.line(left, top + ph, left + pw, top + ph, BLACK)
    c.text(left + pw // 2 - 16, H - 22, "step")
    c.text(left, 14, "meshflow train: Chamfer L2 loss", scale=3)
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
