"""A drop's cross-section through the body's vertical mid-plane, at rest and at chosen frames,
from the positions solver_experiment.py --dump wrote: where a thin wall squashes, whether its
two sides stay apart or pass through each other.

    <python with matplotlib> bench/droptest/cross_section.py RUN.npz [RUN2.npz ...] --frames 1 26 --out FILE.png

Each triangle that straddles the plane y = mid contributes its segment; one panel per run and
frame, titled with the frame and the enclosed volume over the rest volume.
"""
import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402


def segments(positions, triangles, y):
    """The plane y = `y` cut through every triangle: (S, 2, 2) segments in (x, z)."""
    p = positions[triangles]  # (T, 3, 3)
    d = p[:, :, 1] - y
    out = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        crossing = (d[:, a] * d[:, b]) < 0
        t = d[:, a] / np.where(crossing, d[:, a] - d[:, b], 1.0)
        point = p[:, a] + t[:, None] * (p[:, b] - p[:, a])
        out.append((crossing, point[:, [0, 2]]))
    result = []
    for row in range(len(triangles)):
        points = [point[row] for crossing, point in out if crossing[row]]
        if len(points) == 2:
            result.append(points)
    return np.array(result).reshape(-1, 2, 2)


def volume(positions, triangles):
    a, b, c = (positions[triangles[:, i]].astype(np.float64) for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--labels", nargs="+")
    parser.add_argument("--frames", type=int, nargs="+", default=[1, 26])
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    labels = args.labels or args.runs
    fig, axes = plt.subplots(len(args.runs), len(args.frames), figsize=(3.2 * len(args.frames), 3.0 * len(args.runs)),
                             squeeze=False)
    for row, (path, label) in enumerate(zip(args.runs, labels)):
        data = np.load(path)
        positions, triangles = data["positions"], data["triangles"]
        rest = positions[0]
        y = float((rest[:, 1].min() + rest[:, 1].max()) / 2)
        rest_volume = volume(rest, triangles)
        for column, frame in enumerate(args.frames):
            ax = axes[row][column]
            current = positions[frame - 1]
            ax.add_collection(LineCollection(segments(current, triangles, y), linewidths=0.7, colors="k"))
            ax.axhline(0.0, color="0.6", linewidth=0.6)
            ax.set_xlim(rest[:, 0].min() - 0.1, rest[:, 0].max() + 0.1)
            low = float(current[:, 2].min()) - 0.05
            ax.set_ylim(low, low + float(np.ptp(rest[:, 2])) + 0.15)
            ax.set_aspect("equal")
            ax.set_title(f"{label}, frame {frame}: volume {volume(current, triangles) / rest_volume:.2f}", fontsize=8)
            ax.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(args.out, dpi=130)


if __name__ == "__main__":
    main()
