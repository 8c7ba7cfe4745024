"""The paper's rubber drop test, through the installed extension's operator.

Every test drives `bpy.ops.meshflow.drop_test` on real objects in a factory-startup scene
with the built extension installed and enabled (the `factory_scene` fixture of conftest.py), and
reads the JSON report the operator writes. Bodies are kept small (162-vertex icospheres,
48 frames) so each bake takes seconds.
"""
import json
import struct
import zlib

import bpy
import bmesh
import numpy as np
import pytest

FRAMES = 48


def make_object(name, build):
    """A mesh object from a bmesh builder, linked to the scene and made active."""
    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    build(bm)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def sphere(bm, subdivisions=3):
    """162 vertices: Blender's subdivisions=3 is icosphere level 2."""
    bmesh.ops.create_icosphere(bm, subdivisions=subdivisions, radius=1.0)


def triangle_soup(bm):
    """The same sphere with every face on its own vertices, as an STL import gives."""
    sphere(bm)
    bmesh.ops.split_edges(bm, edges=bm.edges[:])


def folded_sphere(bm):
    """The sphere with its top cap pushed down through its bottom: a self-intersecting fold."""
    sphere(bm)
    for vertex in bm.verts:
        if vertex.co.z > 0.5:
            vertex.co.z -= 1.6


def vertex_buffer(obj):
    buffer = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
    obj.data.vertices.foreach_get("co", buffer)
    return buffer


def drop(obj, tmp_path, **options):
    bpy.context.view_layer.objects.active = obj
    path = tmp_path / f"{obj.name}.json"
    result = bpy.ops.meshflow.drop_test(report_path=str(path), frame_count=options.pop("frame_count", FRAMES), **options)
    assert result == {"FINISHED"}
    with open(path, encoding="utf-8") as handle:
        return json.load(handle)


def failed_checks(report, role="tested"):
    return set(report[role]["verdict"]["failed"])


def read_png(path):
    """(width, height, pixels [H, W, 3]) of an 8-bit RGB, unfiltered PNG like the plot."""
    with open(path, "rb") as handle:
        data = handle.read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    position, chunks = 8, {}
    while position < len(data):
        (length,) = struct.unpack(">I", data[position:position + 4])
        kind = data[position + 4:position + 8]
        chunks[kind] = chunks.get(kind, b"") + data[position + 8:position + 8 + length]
        position += 12 + length
    width, height, depth, color_type = struct.unpack(">IIBB", chunks[b"IHDR"][:10])
    assert (depth, color_type) == (8, 2)
    rows = np.frombuffer(zlib.decompress(chunks[b"IDAT"]), dtype=np.uint8).reshape(height, 1 + 3 * width)
    assert (rows[:, 0] == 0).all()
    return width, height, rows[:, 1:].reshape(height, width, 3)


def test_welded_sphere_passes(factory_scene, tmp_path):
    source = make_object("welded", sphere)
    before = vertex_buffer(source)
    matrix_before = [list(row) for row in source.matrix_world]
    user_scene = bpy.context.scene

    # With no report path, the report goes next to the saved .blend.
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    assert bpy.ops.meshflow.drop_test(frame_count=FRAMES) == {"FINISHED"}
    with open(tmp_path / "droptest" / "welded.json", encoding="utf-8") as handle:
        report = json.load(handle)

    tested = report["tested"]
    assert report["passed"], tested["verdict"]
    assert tested["precheck"]["available"] and tested["precheck"]["soft_body_ready"]
    assert tested["vertex_count"] == 162 and tested["resolution"]["mode"] == "ORIGINAL"
    summary = tested["summary"]
    assert not summary["exploded"]
    assert 0.0 < summary["max_penetration"] <= 0.10  # it does land on the floor
    assert summary["first_contact_frame_index"] is not None
    # A PASS covers the landing and the settling, and the report says when they happened.
    assert report["status"] == "PASS" and tested["verdict"]["status"] == "PASS"
    assert 15 <= summary["contact_frame"] <= 30 and summary["settle_frame"] > summary["contact_frame"]
    assert summary["settled"] and summary["bounce_count"] >= 1
    assert summary["min_volume_ratio"] > 0.9 and abs(summary["final_volume_ratio"] - 1.0) < 0.05
    assert summary["max_edge_stretch"] < 1.5
    assert len(tested["series"]["volume_ratio"]) == FRAMES
    # The source is untouched; the user's scene is shown again.
    assert np.array_equal(vertex_buffer(source), before)
    assert [list(row) for row in source.matrix_world] == matrix_before
    assert not source.modifiers
    assert bpy.context.scene == user_scene
    # The drop scene is the paper's setup.
    scene = bpy.data.scenes[report["scene"]]
    body = scene.objects[tested["body_object"]]
    soft = body.soft_body
    assert (round(soft.pull, 3), round(soft.push, 3), soft.bend) == (0.9, 0.9, 10.0)
    # Self collision is off by default (settings.py says why).
    assert not soft.use_goal and not soft.use_self_collision
    floors = [obj for obj in scene.objects if any(m.type == "COLLISION" for m in obj.modifiers)]
    assert len(floors) == 1
    assert (scene.frame_start, scene.frame_end) == (1, FRAMES)
    assert report["settings"]["material"]["pull"] == 0.9 and report["settings"]["material"]["bend"] == 10.0
    width, height, pixels = read_png(report["plot"])
    assert (width, height) == (800, 600)
    # The centroid curve (blue) and the lowest-point curve (orange) are drawn, and the contact
    # (purple) and settling (cyan) frames are marked.
    for color in ((31, 119, 180), (255, 127, 14)):
        assert (pixels == color).all(axis=2).sum() > 500
    for color in ((148, 103, 189), (23, 190, 207)):
        assert (pixels == color).all(axis=2).sum() > 100
    # The cost was estimated before the run and measured during it.
    assert report["cost"]["estimated_before_s"] > 0 and report["cost"]["measured_s_per_frame"] > 0
    frame_seconds = report["cost"]["frame_seconds"]
    assert len(frame_seconds) == FRAMES and all(s > 0 for s in frame_seconds)
    assert abs(sum(frame_seconds) / FRAMES - report["cost"]["measured_s_per_frame"]) < 1e-9


def test_triangle_soup_collapses_and_fails(factory_scene, tmp_path):
    soup = make_object("soup", triangle_soup)
    welded = make_object("welded", sphere)

    # Without self collision the unconnected faces fall through each other: a collapse.
    collapsed = drop(soup, tmp_path, self_collision=False)
    intact = drop(welded, tmp_path, self_collision=False)
    assert not collapsed["passed"]
    assert collapsed["tested"]["summary"]["min_squash_ratio"] < 0.5
    assert "min_squash" in failed_checks(collapsed)
    assert intact["tested"]["summary"]["min_squash_ratio"] > 0.8
    assert not collapsed["tested"]["precheck"]["soft_body_ready"]

    # With self collision, Blender's solver turns the coincident vertices into NaN at once;
    # the test detects it, stops stepping and fails the run as unstable.
    exploded = drop(soup, tmp_path, self_collision=True)
    assert not exploded["passed"]
    assert exploded["tested"]["summary"]["exploded"]
    assert "stable" in failed_checks(exploded)
    assert exploded["stopped_at_frame"] is not None


def test_self_intersecting_fold_is_flagged(factory_scene, tmp_path):
    fold = make_object("fold", folded_sphere)
    report = drop(fold, tmp_path)
    assert not report["passed"]
    assert "checker" in failed_checks(report)
    assert report["tested"]["precheck"]["self_intersecting_faces"] > 0
    assert "self-intersecting" in " ".join(c["message"] for c in report["tested"]["verdict"]["checks"])


def test_reference_trajectories_are_compared(factory_scene, tmp_path):
    same = make_object("twin", sphere)
    squashed = make_object("squashed", sphere)
    squashed.data.transform(np.diag([1.0, 1.0, 0.5, 1.0]))
    tested = make_object("tested", sphere)

    close = drop(tested, tmp_path, reference_object="twin")["comparison"]
    far = drop(tested, tmp_path, reference_object="squashed")["comparison"]

    assert close["frames_compared"] == FRAMES
    assert close["rms_centroid_height"] < 0.02 and close["rms_volume_ratio"] < 0.01
    assert far["rms_centroid_height"] > 5 * close["rms_centroid_height"]


def test_vertex_budget_runs_on_a_remeshed_copy(factory_scene, tmp_path):
    source = make_object("budget", sphere)
    before = vertex_buffer(source)
    report = drop(source, tmp_path, frame_count=6, resolution="VERTEX_BUDGET", vertex_budget=400)
    resolution = report["tested"]["resolution"]
    assert resolution["mode"] == "VERTEX_BUDGET" and resolution["method"] == "voxel remesh, tangentially relaxed"
    assert abs(resolution["vertex_count"] - 400) <= 0.15 * 400
    assert report["tested"]["vertex_count"] == resolution["vertex_count"]
    assert np.array_equal(vertex_buffer(source), before)


@pytest.mark.parametrize("offset", [1e6, 1e7])
def test_a_georeferenced_body_keeps_its_shape(factory_scene, tmp_path, offset):
    """A 100-unit sphere 10^6 / 10^7 units from the origin, the offset in its transform (as
    Reconstruct stores a georeferenced result): the dropped body is the sphere's own shape
    scaled to the body size, not float32 world coordinates rounded to 0.06 / 1 unit."""
    source = make_object("far", sphere)
    source.scale = (50.0, 50.0, 50.0)
    source.location = (offset, -offset / 2, 25.0)
    report = drop(source, tmp_path, frame_count=2, keep_scene=True)
    scene = bpy.data.scenes[report["scene"]]
    body = scene.objects[report["tested"]["body_object"]]
    local = vertex_buffer(source).reshape(-1, 3).astype(np.float64)
    dropped = vertex_buffer(body).reshape(-1, 3).astype(np.float64)
    # Same shape up to the drop test's scale to 2 m and its placement over the floor.
    expected = (local - (local.min(axis=0) + local.max(axis=0)) / 2) * (2.0 / np.ptp(local, axis=0).max())
    placed = dropped - (dropped.min(axis=0) + dropped.max(axis=0)) / 2
    assert np.abs(placed - expected).max() < 1e-5
    assert report["tested"]["precheck"]["soft_body_ready"]

def _no_active_object():
    bpy.context.view_layer.objects.active = None


def _camera():
    obj = bpy.data.objects.new("camera object", bpy.data.cameras.new("camera object"))
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj


def _empty_mesh():
    obj = bpy.data.objects.new("empty mesh", bpy.data.meshes.new("empty mesh"))
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj


def _points_only():
    mesh = bpy.data.meshes.new("points")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], [], [])
    obj = bpy.data.objects.new("points", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj


def _nan_vertex():
    obj = make_object("nan", sphere)
    obj.data.vertices[0].co.x = float("nan")


def _too_many_vertices():
    make_object("dense", lambda bm: bmesh.ops.create_grid(bm, x_segments=250, y_segments=250, size=1.0))


@pytest.mark.parametrize("setup, message", [
    (_no_active_object, "no active object"),
    (_camera, "not a mesh"),
    (_empty_mesh, "has no vertices"),
    (_points_only, "has no faces"),
    (_nan_vertex, "NaN"),
    (_too_many_vertices, "63,001 vertices .* vertex budget"),
])
def test_bad_input_is_a_clear_error(factory_scene, tmp_path, setup, message):
    setup()
    scenes = len(bpy.data.scenes)
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.meshflow.drop_test(report_path=str(tmp_path / "bad.json"), frame_count=4)
    assert len(bpy.data.scenes) == scenes
    assert not (tmp_path / "bad.json").exists()


def test_missing_reference_is_a_clear_error(factory_scene, tmp_path):
    make_object("alone", sphere)
    with pytest.raises(RuntimeError, match="reference object 'nowhere' not found"):
        bpy.ops.meshflow.drop_test(report_path=str(tmp_path / "r.json"), frame_count=4, reference_object="nowhere")


def strict_json(path):
    """The report parsed by a strict reader: NaN and Infinity are not JSON."""
    def refuse(constant):
        raise AssertionError(f"non-finite value {constant} in the report")
    with open(path, encoding="utf-8") as handle:
        return json.load(handle, parse_constant=refuse)


@pytest.mark.parametrize("frames", [2, 10, 15])
def test_a_run_too_short_to_judge_is_not_a_pass(factory_scene, tmp_path, frames, capfd):
    # The body falls for ~21 frames before it lands: these runs end in the air.
    source = make_object("short", sphere)
    report = drop(source, tmp_path, frame_count=frames)
    summary = report["tested"]["summary"]
    assert not report["passed"] and report["status"] == "INCONCLUSIVE"
    assert summary["contact_frame"] is None and summary["settle_frame"] is None
    assert f"no floor contact in {frames} frames" in report["reason"]
    assert report["tested"]["verdict"]["failed"] == []  # nothing failed: it cannot be judged yet
    strict_json(tmp_path / "short.json")
    # The plot does not say PASS (its title is grey, not green).
    _, _, pixels = read_png(report["plot"])
    assert not (pixels[:40] == (44, 160, 44)).all(axis=2).any()
    assert ((pixels[:40] == (110, 110, 110)).all(axis=2)).sum() > 50
    # Headless, the estimate comes first and progress follows frame by frame.
    err = capfd.readouterr().err
    assert "estimated" in err and "(measured on this machine)" in err and f"frame {frames}/{frames}" in err


def test_landing_without_settling_is_not_a_pass(factory_scene, tmp_path):
    # 26 frames: it lands at ~22, too few frames after that to have settled (6 on the floor).
    # (At Blender's 1 kg per point it was still rebounding at 28; at the body mass's 2.5 kg
    # per point this 162-vertex sphere lies still from its landing.)
    report = drop(make_object("bouncing", sphere), tmp_path, frame_count=26)
    summary = report["tested"]["summary"]
    assert report["status"] == "INCONCLUSIVE" and not report["passed"]
    assert summary["contact_frame"] is not None and summary["settle_frame"] is None
    assert "has not settled" in report["reason"]


def uv_sphere(bm):
    """Blender's default UV sphere (482 vertices): a vertex budget remeshes it, and Blender's
    voxel remesh of it leaves edges down to 1/1000 of the median at 400 and 1,000 vertices."""
    bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=1.0)


def sliver_sphere(bm):
    """The 642-vertex icosphere with one vertex moved to 1/10,000 of its edge from a
    neighbour: one spring 10,000 times shorter than the rest. (A 1/1,000 sliver, as Blender's
    voxel remesher leaves them, blew the solver up at its 300 steps per frame; the drop test's
    3,000 hold it.)"""
    sphere(bm, subdivisions=4)
    bm.verts.ensure_lookup_table()
    vertex = bm.verts[0]
    neighbour = vertex.link_edges[0].other_vert(vertex)
    vertex.co = neighbour.co + (vertex.co - neighbour.co) * 0.0001


def test_a_solver_blow_up_is_reported_as_such_with_finite_values(factory_scene, tmp_path):
    obj = make_object("slivers", sliver_sphere)
    report = drop(obj, tmp_path, frame_count=8, self_collision=False)
    summary = report["tested"]["summary"]
    assert report["status"] == "FAIL" and summary["exploded"]
    assert "stable" in failed_checks(report)
    stable = next(c for c in report["tested"]["verdict"]["checks"] if c["name"] == "stable")
    import re
    named = re.search(r"shortest edge is ([0-9.e+-]+) of the median", stable["message"])
    assert "solver blew up at frame" in stable["message"] and named and float(named.group(1)) < 0.001
    assert summary["first_invalid_frame"] is not None and summary["first_invalid_frame"] <= 6
    # Only frames before the blow-up are measured: no bounce "height" of 1e11 sizes.
    assert all(abs(h) < 10 for h in summary["bounce_heights"])
    strict_json(tmp_path / "slivers.json")


@pytest.mark.parametrize("budget", [400, 1000, 2000])
def test_the_budget_path_relaxes_the_remesh_and_simulates(factory_scene, tmp_path, budget):
    """The same UV sphere at a vertex budget: the remesh is relaxed (no sliver springs) and the
    body falls without blowing up (until it lands at 400 and 1,000; the blow-up came within
    3 frames, so 2,000 runs 6 frames to keep the test short)."""
    obj = make_object("uv", uv_sphere)
    frames = {400: 24, 1000: 24, 2000: 6}[budget]
    report = drop(obj, tmp_path, frame_count=frames, resolution="VERTEX_BUDGET", vertex_budget=budget,
                  self_collision=False)
    tested = report["tested"]
    resolution = tested["resolution"]
    assert abs(resolution["vertex_count"] - budget) <= 0.15 * budget
    relaxed = resolution["shortest_edge_over_median"]
    assert relaxed > 0.3 and relaxed > resolution["shortest_edge_over_median_remeshed"]
    if budget in (400, 1000):  # where Blender's remesh leaves slivers on this sphere
        assert resolution["shortest_edge_over_median_remeshed"] < 0.05
    assert tested["precheck"]["soft_body_ready"], tested["precheck"]
    assert not tested["summary"]["exploded"] and "stable" not in failed_checks(report)
    if frames >= 24:
        assert tested["summary"]["contact_frame"] is not None
    strict_json(tmp_path / "uv.json")


def test_a_uv_sphere_at_a_vertex_budget_passes(factory_scene, tmp_path):
    report = drop(make_object("uv", uv_sphere), tmp_path, resolution="VERTEX_BUDGET", vertex_budget=400)
    assert report["status"] == "PASS", report["reason"]


def test_the_addons_own_reconstruction_simulates_at_vertex_budgets(factory_scene, tmp_path):
    """The shipped sample scan (a vase from the data set's test split) reconstructed with the
    shipped model, then dropped at 400 and 1,000 vertices: it falls and lands intact."""
    import os

    from conftest import ADDON_MODULE, ROOT

    bpy.context.preferences.addons[ADDON_MODULE].preferences.model_path = ""
    scan = os.path.join(ROOT, "blend-scenes", "samples", "vase.ply")
    assert bpy.ops.meshflow.reconstruct(filepath=scan, topology="PREVIEW", template_level=3) == {"FINISHED"}
    result = bpy.context.active_object
    assert result.get("meshflow_certified") is True
    for budget in (400, 1000):
        report = drop(result, tmp_path, frame_count=24, resolution="VERTEX_BUDGET", vertex_budget=budget,
                      self_collision=False)
        tested = report["tested"]
        assert tested["precheck"]["soft_body_ready"], (budget, tested["precheck"])
        assert not tested["summary"]["exploded"], (budget, tested["summary"])
        assert tested["summary"]["contact_frame"] is not None, budget


def test_the_estimate_is_calibrated_robustly(factory_scene, tmp_path):
    """The cost figure the estimate uses: the warm-up separates a frame's fixed part from the
    part that grows with the body; a run too short to land does not move the figure (its
    falling frames are the cheap ones); full runs are pooled."""
    import sys

    from conftest import ADDON_MODULE

    calibration = sys.modules[ADDON_MODULE + ".droptest.cost"].CALIBRATION
    drop(make_object("first", sphere), tmp_path, frame_count=4)  # the warm-up runs before it
    assert calibration.measured[False]
    assert 0.0 < calibration.overhead_s < calibration.seconds_per_frame(162, False)
    figure, pooled = calibration.figure[False], list(calibration.runs[False])
    drop(make_object("short", sphere), tmp_path, frame_count=10)
    assert calibration.figure[False] == figure and calibration.runs[False] == pooled
    drop(make_object("full", sphere), tmp_path, frame_count=30)
    assert len(calibration.runs[False]) == min(len(pooled) + 1, 3)
    assert calibration.figure[False] != figure


def test_the_running_estimate_leaves_out_the_start_frame(blender):
    """Frame 1 is the point cache's start frame: Blender does not integrate it, so it costs
    next to nothing and would halve the first running estimate."""
    import sys

    from conftest import ADDON_MODULE

    cost = sys.modules[ADDON_MODULE + ".droptest.cost"]
    assert cost.running_estimate([0.1, 2.0], 10) is None
    assert cost.running_estimate([0.1, 2.0, 2.0], 10) == (2.0, 20.0)
    assert cost.running_estimate([0.1, 1.0, 1.0, 1.0, 1.0, 3.0], 2) == (1.5, 3.0)


def test_the_estimate_from_the_bodys_own_frames_leaves_out_the_start_at_rest(blender):
    """Until the body lands the estimate is its own falling frames times the landing's extra
    cost: frame 1 (not integrated) and the next BODY_WARMUP_SKIP frames (started at rest, so
    Blender's velocity-sized steps are cheap) are left out of the window."""
    import sys

    from conftest import ADDON_MODULE

    cost = sys.modules[ADDON_MODULE + ".droptest.cost"]
    skip, frames = cost.BODY_WARMUP_SKIP, cost.BODY_WARMUP_FRAMES
    assert cost.warmup_estimate([0.1] + [0.01] * skip + [1.0] * (frames - 1)) is None
    measured = [0.1] + [0.01] * skip + [1.0, 1.0, 3.0, 3.0][:frames] + [50.0]
    window = measured[1 + skip:1 + skip + frames]
    assert cost.warmup_estimate(measured) == pytest.approx(cost.LANDING_FACTOR * sum(window) / frames)


def test_the_point_mass_spreads_the_body_mass(blender):
    """Blender's mass is per point: the drop test spreads the body's mass over its points, so
    a finer copy of the same shape weighs the same."""
    import sys

    from conftest import ADDON_MODULE

    droptest = sys.modules[ADDON_MODULE + ".droptest"]
    scene = sys.modules[ADDON_MODULE + ".droptest.scene"]
    material = droptest.SoftBodyMaterial(body_mass=400.0)
    assert scene.point_mass(material, 400) == pytest.approx(1.0)
    assert scene.point_mass(material, 10000) == pytest.approx(0.04)
    with pytest.raises(ValueError, match="body mass"):
        droptest.DropTestSettings(material=droptest.SoftBodyMaterial(body_mass=0.0)).validate()


def test_the_estimate_is_the_cpu_figure_at_the_latest_share_of_the_cpu(blender):
    """The figure is CPU seconds per vertex squared; the estimate divides it by the share of
    the CPU (CPU over wall seconds) of the latest measured frames, so a machine whose load
    changed since the figure was measured gets its estimate from the new share, and the
    figure itself does not take in the load."""
    import sys

    from conftest import ADDON_MODULE

    cost = sys.modules[ADDON_MODULE + ".droptest.cost"]
    calibration = cost.Calibration()
    frames = cost.WARMUP_DROP_FRAMES
    # 1,000 vertices, 1 CPU second per integrated frame at half a core (2 wall seconds).
    assert calibration.record(1000, [0.1] + [2.0] * (frames - 1), True, [0.05] + [1.0] * (frames - 1))
    assert calibration.share == 0.5
    cpu_per_frame = (0.05 + frames - 1) / frames
    assert calibration.cpu_seconds_per_frame(1000, True) == pytest.approx(cpu_per_frame)
    assert calibration.seconds_per_frame(1000, True) == pytest.approx(cpu_per_frame / 0.5)
    # A short run at a whole core: too short for the figure, but the share is the new one.
    figure = calibration.figure[True]
    assert not calibration.record(1000, [0.1, 1.0, 1.0], True, [0.1, 1.0, 1.0])
    assert calibration.figure[True] == figure and calibration.share == 1.0
    assert calibration.seconds_per_frame(1000, True) == pytest.approx(cpu_per_frame)
    # Without CPU seconds the wall seconds stand for both (share 1).
    assert calibration.record(1000, [0.1] + [3.0] * (frames - 1), True)
    assert calibration.share == 1.0
    # Without self collision the part that grows with the body is vertices^EXPONENT[False]:
    # twice the vertices, 2^EXPONENT[False] times that part (the fixed part stays).
    linear = cost.Calibration()
    linear.overhead_s = 0.01
    assert linear.record(1000, [0.1] + [0.31] * (frames - 1), False, [0.1] + [0.31] * (frames - 1))
    grow = linear.cpu_seconds_per_frame(2000, False) - linear.overhead_s
    exponent = cost.EXPONENT[False]
    assert grow == pytest.approx(2 ** exponent * (linear.cpu_seconds_per_frame(1000, False) - linear.overhead_s))
    assert cost.EXPONENT[True] == 2 and 1.0 < exponent < 2.0


def shipped_vase(body):
    """The shipped vase: the add-on's own default reconstruction of its scan ("vase"), or its
    reference mesh ("vase_gt"), as the active object."""
    import os

    from conftest import ADDON_MODULE, ROOT

    samples = os.path.join(ROOT, "blend-scenes", "samples")
    if body == "vase":
        bpy.context.preferences.addons[ADDON_MODULE].preferences.model_path = ""
        assert bpy.ops.meshflow.reconstruct(filepath=os.path.join(samples, "vase.ply")) == {"FINISHED"}
        result = bpy.context.active_object
        assert result.get("meshflow_certified") is True
        return result
    assert bpy.ops.wm.obj_import(filepath=os.path.join(samples, "vase_gt.obj")) == {"FINISHED"}
    result = bpy.context.selected_objects[0]
    bpy.context.view_layer.objects.active = result
    return result


@pytest.mark.parametrize("body, budgets", [("vase", (400, 2000, 5000)), ("vase_gt", (400, 2000))])
def test_a_thin_walled_vase_stays_one_soft_body_ready_shell_at_a_vertex_budget(factory_scene, tmp_path, body, budgets):
    """Blender's voxel remesh breaks the vase's walls, thinner than a voxel, into 13 to 145
    separate shells with slivers at 400 to 5,000 vertices; the budget body is then the native
    library's certified surface remesh, which keeps the one closed shell: the checker finds it
    soft-body ready, at the budget, without sliver edges (the reconstruction at 400 vertices,
    far coarser than its walls are thick, in certified steps). Two frames: the body, not the
    drop."""
    source = shipped_vase(body)
    for budget in budgets:
        report = drop(source, tmp_path, frame_count=2, resolution="VERTEX_BUDGET", vertex_budget=budget,
                      self_collision=False)
        tested = report["tested"]
        resolution, check = tested["resolution"], tested["precheck"]
        assert resolution["method"] == "certified surface remesh", (budget, resolution)
        assert resolution["voxel_shells"] > 1 and resolution["shells"] == 1, (budget, resolution)
        assert check["soft_body_ready"] and check["shells"] == 1 and check["self_intersecting_faces"] == 0, (budget, check)
        assert abs(tested["vertex_count"] - budget) <= 0.15 * budget, (budget, tested["vertex_count"])
        assert resolution["shortest_edge_over_median"] > 0.05, (budget, resolution)  # slivers: < 0.05
        assert "checker" not in tested["verdict"]["failed"], (budget, tested["verdict"])


def test_a_body_the_checker_rejects_is_announced_before_the_first_frame(factory_scene, tmp_path, capfd):
    """The vase reconstruction with one face removed (open, so the certified surface remesh
    refuses it): its voxel remesh at a budget breaks the thin walls into separate shells, the
    checker rejects the body, so the run can only FAIL, and the operator says so, and why,
    before simulating (a 5,000-vertex run of such a body costs hours)."""
    result = shipped_vase("vase")
    bm = bmesh.new()
    bm.from_mesh(result.data)
    bm.faces.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.faces[0]], context="FACES_ONLY")
    bm.to_mesh(result.data)
    bm.free()
    capfd.readouterr()
    report = drop(result, tmp_path, frame_count=2, resolution="VERTEX_BUDGET", vertex_budget=400, self_collision=False)
    captured = capfd.readouterr()
    said = captured.out + captured.err
    assert not report["tested"]["precheck"]["soft_body_ready"]
    assert report["tested"]["resolution"]["method"].startswith("voxel")
    assert "not soft-body ready" in said and "separate shells" in said and "drop it at Original resolution" in said, said
    assert "certified surface remesh could not be used" in said and "boundary" in said, said
    assert "checker" in report["tested"]["verdict"]["failed"] and report["status"] == "FAIL"
    # A body the checker accepts gets no such line.
    capfd.readouterr()
    drop(make_object("fine", sphere), tmp_path, frame_count=2)
    captured = capfd.readouterr()
    assert "not soft-body ready" not in captured.out + captured.err
