"""A dependency-free PNG plot of height and volume over time (numpy raster + zlib).

Blender's Python has numpy but not matplotlib, so the add-on draws its own: two stacked
panels (centroid and lowest-point height; volume ratio), the reference run dashed when
there is one, and a small built-in bitmap font for titles and axis limits.
"""
import struct
import zlib

import numpy as np

# 5x7 glyphs, one string of 7 rows of 5 bits per character.
_GLYPHS = {
    "0": "01110 10001 10011 10101 11001 10001 01110", "1": "00100 01100 00100 00100 00100 00100 01110",
    "2": "01110 10001 00001 00010 00100 01000 11111", "3": "11110 00001 00001 01110 00001 00001 11110",
    "4": "00010 00110 01010 10010 11111 00010 00010", "5": "11111 10000 11110 00001 00001 10001 01110",
    "6": "00110 01000 10000 11110 10001 10001 01110", "7": "11111 00001 00010 00100 01000 01000 01000",
    "8": "01110 10001 10001 01110 10001 10001 01110", "9": "01110 10001 10001 01111 00001 00010 01100",
    ".": "00000 00000 00000 00000 00000 01100 01100", "-": "00000 00000 00000 11111 00000 00000 00000",
    " ": "00000 00000 00000 00000 00000 00000 00000", "/": "00001 00010 00010 00100 01000 01000 10000",
    "(": "00010 00100 01000 01000 01000 00100 00010", ")": "01000 00100 00010 00010 00010 00100 01000",
    ":": "00000 01100 01100 00000 01100 01100 00000", ",": "00000 00000 00000 00000 01100 00100 01000", "=": "00000 00000 11111 00000 11111 00000 00000",
    "A": "01110 10001 10001 11111 10001 10001 10001", "B": "11110 10001 10001 11110 10001 10001 11110",
    "C": "01110 10001 10000 10000 10000 10001 01110", "D": "11100 10010 10001 10001 10001 10010 11100",
    "E": "11111 10000 10000 11110 10000 10000 11111", "F": "11111 10000 10000 11110 10000 10000 10000",
    "G": "01110 10001 10000 10111 10001 10001 01111", "H": "10001 10001 10001 11111 10001 10001 10001",
    "I": "01110 00100 00100 00100 00100 00100 01110", "J": "00111 00010 00010 00010 00010 10010 01100",
    "K": "10001 10010 10100 11000 10100 10010 10001", "L": "10000 10000 10000 10000 10000 10000 11111",
    "M": "10001 11011 10101 10101 10001 10001 10001", "N": "10001 10001 11001 10101 10011 10001 10001",
    "O": "01110 10001 10001 10001 10001 10001 01110", "P": "11110 10001 10001 11110 10000 10000 10000",
    "Q": "01110 10001 10001 10001 10101 10010 01101", "R": "11110 10001 10001 11110 10100 10010 10001",
    "S": "01111 10000 10000 01110 00001 00001 11110", "T": "11111 00100 00100 00100 00100 00100 00100",
    "U": "10001 10001 10001 10001 10001 10001 01110", "V": "10001 10001 10001 10001 10001 01010 00100",
    "W": "10001 10001 10001 10101 10101 10101 01010", "X": "10001 10001 01010 00100 01010 10001 10001",
    "Y": "10001 10001 01010 00100 00100 00100 00100", "Z": "11111 00001 00010 00100 01000 10000 11111",
}

WHITE = (255, 255, 255)
GREY = (200, 200, 200)
BLACK = (0, 0, 0)
BLUE = (31, 119, 180)
ORANGE = (255, 127, 14)
GREEN = (44, 160, 44)
RED = (214, 39, 40)
GREY_TEXT = (110, 110, 110)
# Event lines: floor contact, bounce peaks, settling.
CONTACT = (148, 103, 189)
BOUNCE = (188, 189, 34)
SETTLED = (23, 190, 207)


def encode_png(rgb):
    """Bytes of an 8-bit RGB PNG of an (H, W, 3) uint8 array."""
    height, width, _ = rgb.shape
    rows = np.concatenate([np.zeros((height, 1), dtype=np.uint8), rgb.reshape(height, width * 3)], axis=1)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows.tobytes(), 1)) + chunk(b"IEND", b"")


class Canvas:
    def __init__(self, width, height):
        self.pixels = np.full((height, width, 3), 255, dtype=np.uint8)

    def rect(self, x0, y0, x1, y1, color):
        h, w, _ = self.pixels.shape
        self.pixels[max(0, y0):min(h, y1), max(0, x0):min(w, x1)] = color

    def text(self, x, y, string, color=BLACK, scale=2):
        for char in string.upper():
            glyph = _GLYPHS.get(char, _GLYPHS[" "])
            for row, bits in enumerate(glyph.split()):
                for col, bit in enumerate(bits):
                    if bit == "1":
                        self.rect(x + col * scale, y + row * scale, x + (col + 1) * scale, y + (row + 1) * scale, color)
            x += 6 * scale

    def polyline(self, xs, ys, color, width=2, dash=0):
        """Connect consecutive finite points (pixel coordinates); `dash` > 0 dashes it."""
        h, w, _ = self.pixels.shape
        xs = np.asarray(xs, dtype=np.float64)
        ys = np.asarray(ys, dtype=np.float64)
        finite = np.isfinite(xs) & np.isfinite(ys)
        xs, ys = xs[finite], ys[finite]
        if len(xs) < 2:
            return
        # Every segment sampled at about one point per pixel, all segments at once.
        dx, dy = np.diff(xs), np.diff(ys)
        lengths = np.maximum(np.maximum(np.abs(dx), np.abs(dy)), 1.0)
        samples = np.ceil(lengths).astype(int) + 1
        segment = np.repeat(np.arange(len(dx)), samples)
        first = np.repeat(np.cumsum(samples) - samples, samples)
        t = (np.arange(len(segment)) - first) / (samples[segment] - 1)
        px = np.round(xs[segment] + dx[segment] * t).astype(int)
        py = np.round(ys[segment] + dy[segment] * t).astype(int)
        if dash:
            travelled = (np.cumsum(lengths) - lengths)[segment] + t * lengths[segment]
            keep = (travelled // dash) % 2 == 0
            px, py = px[keep], py[keep]
        for ox in range(width):
            for oy in range(width):
                qx, qy = px + ox - width // 2, py + oy - width // 2
                inside = (qx >= 0) & (qx < w) & (qy >= 0) & (qy < h)
                self.pixels[qy[inside], qx[inside]] = color


def _format(value):
    return f"{value:.2f}"


def _panel(canvas, box, times, curves, title, guides=(), min_span=0.2, events=()):
    """Axes in `box` = (x0, y0, x1, y1) with `curves` = [(values, color, dash)] and `events`
    = [(time, color, label)] drawn as labelled vertical lines."""
    x0, y0, x1, y1 = box
    finite = [v for values, _, _ in curves for v in values if v is not None and np.isfinite(v)]
    finite += [g for g, _ in guides]
    low, high = (min(finite), max(finite)) if finite else (0.0, 1.0)
    if high - low < min_span:  # a steady curve stays a flat line, not magnified noise
        middle = (low + high) / 2.0
        low, high = middle - min_span / 2.0, middle + min_span / 2.0
    pad = 0.05 * (high - low)
    low, high = low - pad, high + pad
    t_end = times[-1] if len(times) and times[-1] > 0 else 1.0

    def to_px(t, v):
        t, v = np.asarray(t, dtype=np.float64), np.asarray(v, dtype=np.float64)
        return x0 + (x1 - x0) * (t / t_end), y1 - (y1 - y0) * ((v - low) / (high - low))

    canvas.rect(x0, y0, x1, y1, (250, 250, 250))
    for value, color in guides:
        _, gy = to_px(0.0, value)
        canvas.polyline([x0, x1], [gy, gy], color, width=1, dash=6)
    for index, (time, color, label) in enumerate(events):
        gx, _ = to_px(time, 0.0)
        canvas.polyline([gx, gx], [y0, y1], color, width=2, dash=4)
        if label:
            canvas.text(int(gx) + 4, y0 + 4 + 16 * index, label, color)
    for values, color, dash in curves:
        px, py = to_px(times, [float("nan") if v is None else v for v in values])
        canvas.polyline(px, py, color, width=2, dash=dash)
    for edge in ((x0, y0, x1, y0 + 1), (x0, y1 - 1, x1, y1), (x0, y0, x0 + 1, y1), (x1 - 1, y0, x1, y1)):
        canvas.rect(*edge, BLACK)
    canvas.text(x0, y0 - 20, title)
    canvas.text(x0 - 70, y0 - 4, _format(high))
    canvas.text(x0 - 70, y1 - 10, _format(low))
    canvas.text(x0 - 6, y1 + 8, "0")
    canvas.text(x1 - 60, y1 + 8, f"{t_end:.1f} S")


def _events(report):
    """The tested body's contact, bounce peaks, settling and blow-up, as (time, color, label)."""
    summary = report["tested"]["summary"]
    fps = report["settings"]["fps"]
    events = []

    def at(index, color, label):
        if index is not None:
            events.append((index / fps, color, label))

    at(summary.get("first_contact_frame_index"), CONTACT, f"CONTACT {summary.get('contact_frame')}")
    for index in summary.get("bounce_frame_indices", [])[:3]:
        at(index, BOUNCE, "")
    at(summary.get("settle_frame_index"), SETTLED, f"SETTLED {summary.get('settle_frame')}")
    at(summary.get("first_invalid_frame_index"), RED, f"BLOW-UP {summary.get('first_invalid_frame')}")
    return events


def plot_report(report, path, width=800, height=600):
    """Write the report's height and volume curves as a PNG at `path`."""
    canvas = Canvas(width, height)
    times = report["frame_times_s"]
    tested = report["tested"]["series"]
    reference = report.get("reference", {}).get("series")
    status = report.get("status", "PASS" if report["passed"] else "FAIL")
    words = {"PASS": "PASS", "FAIL": "FAIL", "INCONCLUSIVE": "TOO SHORT"}[status]
    color = {"PASS": GREEN, "FAIL": RED, "INCONCLUSIVE": GREY_TEXT}[status]
    canvas.text(20, 12, f"DROP TEST {report['object'][:20]}: {words}", color, scale=3)
    label_y = 50
    canvas.rect(20, label_y + 5, 40, label_y + 8, BLUE)
    canvas.text(46, label_y, "CENTROID, VOLUME", scale=2)
    canvas.rect(270, label_y + 5, 290, label_y + 8, ORANGE)
    canvas.text(296, label_y, "LOWEST POINT", scale=2)
    if reference is not None:
        canvas.polyline([470, 500], [label_y + 6, label_y + 6], BLACK, dash=5)
        canvas.text(506, label_y, "REFERENCE", scale=2)
    heights = [(tested["centroid_height"], BLUE, 0), (tested["bottom"], ORANGE, 0)]
    volumes = [(tested["volume_ratio"], BLUE, 0)]
    if reference is not None:
        heights += [(reference["centroid_height"], BLUE, 8), (reference["bottom"], ORANGE, 8)]
        volumes += [(reference["volume_ratio"], BLUE, 8)]
    events = _events(report)
    _panel(canvas, (90, 100, width - 20, 320), times, heights, "HEIGHT / SIZE", guides=[(0.0, GREY)], events=events)
    _panel(canvas, (90, 380, width - 20, height - 40), times, volumes, "VOLUME / REST VOLUME", guides=[(1.0, GREY)],
           min_span=0.5, events=[(t, c, "") for t, c, _ in events])
    with open(path, "wb") as handle:
        handle.write(encode_png(canvas.pixels))
    return path
