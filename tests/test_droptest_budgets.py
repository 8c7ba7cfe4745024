"""Opt-in: the drop test's budget path at every budget from 400 to 10,000 vertices, full
length, with the panel's settings (self collision off, as in the paper's settings), on a UV
sphere and on the shipped samples (the add-on's own reconstruction of the vase scan, and the
vase's reference mesh).

Blender's soft body without self collision costs about c x vertices^1.65 seconds per frame
(droptest/cost.py; 21-53 CPU s per frame at 10,000 vertices with the body mass): CPU hours for
all fifteen drops on a 2-core machine; with self collision (MESHFLOW_BUDGET_SELF_COLLISION=1)
c x vertices^2. So
these runs are not part of `make test`; the lean CI versions are in test_droptest.py.

    MESHFLOW_BUDGET_DROPS=1 .venv/bin/python -m pytest -q tests/test_droptest_budgets.py
        MESHFLOW_BUDGETS="400 1000 2000 5000 10000"   which budgets (default: all five)
        MESHFLOW_BUDGET_BODIES="uv_sphere vase"       which bodies (uv_sphere, vase, vase_gt)
        MESHFLOW_BUDGET_FRAMES=72                     frames per drop (the drop test's default; in 48 the
                                                      400-vertex vase, which bounces once, and the
                                                      10,000-vertex UV sphere, which recovers slowly,
                                                      have not settled)
        MESHFLOW_BUDGET_SELF_COLLISION=0              1 runs with self collision
        MESHFLOW_BUDGET_LOG=runs.jsonl                one JSON line per run (for RESULTS.md)

Each run must PASS: contact, bounce and settling, no blow-up, every check within its
threshold (a run too short to settle is INCONCLUSIVE and fails this test).
"""
import json
import os
import time

import bpy
import bmesh  # after bpy: Blender provides it
import pytest

from conftest import ADDON_MODULE, ROOT

pytestmark = pytest.mark.skipif(
    os.environ.get("MESHFLOW_BUDGET_DROPS") != "1",
    reason="hours of soft-body solver time: set MESHFLOW_BUDGET_DROPS=1 to run")

BUDGETS = [int(b) for b in os.environ.get("MESHFLOW_BUDGETS", "400 1000 2000 5000 10000").split()]
BODIES = os.environ.get("MESHFLOW_BUDGET_BODIES", "uv_sphere vase vase_gt").split()
FRAMES = int(os.environ.get("MESHFLOW_BUDGET_FRAMES", "72"))
SELF_COLLISION = os.environ.get("MESHFLOW_BUDGET_SELF_COLLISION", "0") == "1"
SAMPLES = os.path.join(ROOT, "blend-scenes", "samples")


def uv_sphere():
    mesh = bpy.data.meshes.new("uv")
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=1.0)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("uv", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def vase():
    """The add-on's own default reconstruction of the shipped vase scan."""
    bpy.context.preferences.addons[ADDON_MODULE].preferences.model_path = ""
    assert bpy.ops.meshflow.reconstruct(filepath=os.path.join(SAMPLES, "vase.ply")) == {"FINISHED"}
    result = bpy.context.active_object
    assert result.get("meshflow_certified") is True
    return result


def vase_gt():
    """The vase's reference mesh as shipped."""
    assert bpy.ops.wm.obj_import(filepath=os.path.join(SAMPLES, "vase_gt.obj")) == {"FINISHED"}
    return bpy.context.selected_objects[0]


@pytest.mark.parametrize("budget", BUDGETS)
@pytest.mark.parametrize("body", BODIES)
def test_the_budget_path_passes_at_full_length(factory_scene, tmp_path, body, budget):
    obj = {"uv_sphere": uv_sphere, "vase": vase, "vase_gt": vase_gt}[body]()
    bpy.context.view_layer.objects.active = obj
    path = tmp_path / f"{body}-{budget}.json"
    start = time.perf_counter()
    result = bpy.ops.meshflow.drop_test(report_path=str(path), frame_count=FRAMES, resolution="VERTEX_BUDGET",
                                        vertex_budget=budget, self_collision=SELF_COLLISION, keep_scene=False)
    wall = time.perf_counter() - start
    assert result == {"FINISHED"}
    with open(path, encoding="utf-8") as handle:
        report = json.load(handle)
    tested = report["tested"]
    summary = tested["summary"]
    row = {
        "body": body, "budget": budget, "frames": FRAMES, "self_collision": SELF_COLLISION,
        "vertices": tested["vertex_count"], "status": report["status"], "reason": report["reason"],
        "failed": tested["verdict"]["failed"], "contact_frame": summary["contact_frame"],
        "settle_frame": summary["settle_frame"], "exploded": summary["exploded"],
        "min_volume_ratio": summary["min_volume_ratio"], "max_penetration": summary["max_penetration"],
        "shortest_edge_over_median": tested["resolution"].get("shortest_edge_over_median"),
        "estimated_s_per_frame": report["cost"]["estimated_before_s_per_frame"],
        "measured_s_per_frame": report["cost"]["measured_s_per_frame"], "wall_s": wall,
        "frame_seconds": report["cost"]["frame_seconds"],
        "frame_cpu_seconds": report["cost"]["frame_cpu_seconds"], "cpu_share": report["cost"]["cpu_share"],
        "model": report["cost"].get("model"), "final_volume_ratio": summary.get("final_volume_ratio"),
        "settled": summary.get("settled"), "bounce_count": summary.get("bounce_count"),
        "resolution": tested["resolution"], "precheck": tested["precheck"],
        "load": os.getloadavg()[0], "utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }
    log = os.environ.get("MESHFLOW_BUDGET_LOG")
    if log:
        with open(log, "a", encoding="utf-8") as handle:
            handle.write(json.dumps(row) + "\n")
    assert abs(tested["vertex_count"] - budget) <= 0.15 * budget, row
    assert report["status"] == "PASS", row
