"""The paper's rubber soft-body drop test, measured headless.

A copy of a mesh falls onto a floor as a Blender soft body (pull 0.9, push 0.9, bending 10,
as in Neural Mesh Flow's experiment); every frame is measured and the run is judged on the
thresholds in `settings.Thresholds`. The report is a JSON file plus a PNG plot.

    test = DropTest(context, obj, DropTestSettings())
    test.setup(); test.run(); report = test.finish(); test.restore()
    write_report(report, "drop.json")   # also writes drop.png
"""
import json
import os

from .plot import plot_report
from .run import REPORT_FORMAT, DropTest
from .settings import DropTestSettings, FloorMaterial, Resolution, SoftBodyMaterial, Thresholds

__all__ = [
    "DropTest", "DropTestSettings", "FloorMaterial", "Resolution", "SoftBodyMaterial", "Thresholds",
    "REPORT_FORMAT", "STATUS_WORDS", "write_report", "summary_lines",
]


# How each verdict status reads in the panel, the operator's message and the plot.
STATUS_WORDS = {"PASS": "PASS", "FAIL": "FAIL", "INCONCLUSIVE": "TOO SHORT TO JUDGE"}


def write_report(report, json_path):
    """Write `report` as JSON at `json_path` and its plot beside it (same name, .png).

    Returns (json_path, png_path). The report records the plot's path.
    """
    json_path = os.path.abspath(json_path)
    folder = os.path.dirname(json_path)
    os.makedirs(folder, exist_ok=True)
    png_path = os.path.splitext(json_path)[0] + ".png"
    plot_report(report, png_path)
    report["plot"] = png_path
    report["report"] = json_path
    # One json.dumps call without indent runs the C encoder (json.dump and indent fall back
    # to the pure-Python one, about 20x slower); `python -m json.tool` pretty-prints it.
    text = json.dumps(report, allow_nan=False)
    with open(json_path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return json_path, png_path


def summary_lines(report):
    """Short lines for the panel and the operator's message."""
    tested = report["tested"]
    summary = tested["summary"]
    verdict = tested["verdict"]
    status = verdict["status"]
    lines = [f"{STATUS_WORDS[status]} ({tested['vertex_count']} vertices, {tested['resolution']['mode'].lower().replace('_', ' ')})"]
    if status != "PASS":
        lines.append(verdict["reason"])

    def fmt(value, pattern="{:.2f}"):
        return "n/a" if value is None else pattern.format(value)

    lines.append(f"penetration {fmt(summary['max_penetration'], '{:.1%}')} of size, squash min {fmt(summary['min_squash_ratio'])}")
    lines.append(f"volume min {fmt(summary['min_volume_ratio'])}, final {fmt(summary['final_volume_ratio'])}")
    lines.append(f"contact at frame {fmt(summary['contact_frame'], '{}')}, settled from frame "
                 f"{fmt(summary['settle_frame'], '{}')}")
    lines.append(f"bounces {summary['bounce_count']}, highest {summary['max_bounce_ratio']:.0%} of drop, "
                 + ("at rest" if summary["comes_to_rest"] else "still moving"))
    comparison = report.get("comparison")
    if comparison:
        lines.append(f"vs reference: height RMS {fmt(comparison['rms_centroid_height'], '{:.3f}')}, volume RMS {fmt(comparison['rms_volume_ratio'], '{:.3f}')}")
    return lines
