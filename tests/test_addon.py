"""The extension's operators on real objects, in the real bpy module, with the extension
installed from its zip (conftest.py). Everything goes through `bpy.ops.meshflow.*`."""
import json
import os

import numpy as np
import pytest

from conftest import ADDON_MODULE, ROOT, undo_context

# The parity fixture's small seeded random-weight checkpoint: a real model file in the
# authors' torch format. No trained weights exist yet, so reconstructions here test the
# pipeline (input, certification, output object), not the shapes' fidelity.
TEST_MODEL = os.path.join(ROOT, "native", "nmf", "tests", "fixtures", "nmf_small.pt")


def vertex_buffer(mesh):
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def make_object(bpy, name, vertices, faces=(), edges=()):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in vertices], list(edges), [tuple(map(int, f)) for f in faces])
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    return obj


def check_report(bpy, tmp_path, name="report.json", **props):
    path = str(tmp_path / name)
    assert bpy.ops.meshflow.check(report_path=path, **props) == {"FINISHED"}
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def set_model(bpy, path=TEST_MODEL):
    bpy.context.preferences.addons[ADDON_MODULE].preferences.model_path = path


def sampled_ellipsoid_points(native, n=4000):
    sphere = native.icosphere(3)
    stretched = sphere["vertices"] * np.array([1.0, 0.7, 0.5], np.float32)
    return native.sample_surface(stretched, sphere["faces"], n, seed=1)


# --- installation ---------------------------------------------------------------------

def test_extension_registers_operators_and_panel(factory_scene):
    bpy = factory_scene
    for name in ("check", "select_report_row", "reconstruct", "smooth", "morph_add", "drop_test"):
        assert hasattr(bpy.ops.meshflow, name), name
    assert hasattr(bpy.types, "VIEW3D_PT_meshflow")
    prefs = bpy.context.preferences.addons[ADDON_MODULE].preferences
    assert prefs.solver_tolerance == pytest.approx(1e-5) and prefs.threads == 0


# --- check ------------------------------------------------------------------------------

def test_check_on_the_evaluated_mesh_with_modifiers(factory_scene, tmp_path):
    bpy = factory_scene
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    plain = check_report(bpy, tmp_path, "plain.json")
    assert plain["vertices"] == 8 and plain["faces"] == 12 and plain["soft_body_ready"]
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 1
    subdivided = check_report(bpy, tmp_path, "subsurf.json")
    assert subdivided["vertices"] == 26 and subdivided["faces"] == 48
    assert len(cube.data.vertices) == 8


# A mesh with planted defects: an open cube (top missing: 4 boundary edges), a bowtie (two
# triangles sharing only vertex 8: a non-manifold vertex, 6 boundary edges), and an exactly
# collinear zero-area triangle far from the origin (3 more boundary edges).
PLANTED_VERTICES = [
    (0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1),
    (3, 0, 0), (4, 0, 0), (4, 1, 0), (2, 0, 0), (2, -1, 0),
    (1000, 1000, 1000), (1001, 1001, 1001), (1002, 1002, 1002),
]
PLANTED_FACES = [
    (0, 3, 2, 1), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7),  # open cube
    (8, 9, 10), (8, 11, 12),  # bowtie
    (13, 14, 15),  # zero area
]


def edges_with_one_face(mesh):
    """Boundary edges counted independently of the checker, from Blender's own topology."""
    uses = {}
    for polygon in mesh.polygons:
        for key in polygon.edge_keys:
            uses[key] = uses.get(key, 0) + 1
    return {frozenset(k) for k, n in uses.items() if n == 1}


def selected(mesh):
    import bmesh

    bm = bmesh.from_edit_mesh(mesh)
    return ({v.index for v in bm.verts if v.select},
            {frozenset((e.verts[0].index, e.verts[1].index)) for e in bm.edges if e.select},
            {f.index for f in bm.faces if f.select})


def test_rows_select_the_planted_defects_in_edit_mode(factory_scene, tmp_path):
    bpy = factory_scene
    obj = make_object(bpy, "Planted", PLANTED_VERTICES, PLANTED_FACES)
    expected_boundary = edges_with_one_face(obj.data)
    assert len(expected_boundary) == 13
    bpy.ops.object.mode_set(mode="EDIT")
    report = check_report(bpy, tmp_path)
    assert report["boundary_edges"] == 13
    assert report["non_manifold_vertices"] == 1
    assert report["degenerate_faces"] == 1
    assert not report["soft_body_ready"]

    assert bpy.ops.meshflow.select_report_row(row="boundary_edges") == {"FINISHED"}
    _, edges, _ = selected(obj.data)
    assert edges == expected_boundary

    assert bpy.ops.meshflow.select_report_row(row="non_manifold_vertices") == {"FINISHED"}
    verts, _, _ = selected(obj.data)
    assert verts == {8}

    assert bpy.ops.meshflow.select_report_row(row="degenerate_faces") == {"FINISHED"}
    _, _, faces = selected(obj.data)
    assert faces == {7}
    assert tuple(bpy.context.tool_settings.mesh_select_mode) == (False, False, True)


def test_rows_refuse_when_the_report_is_stale(factory_scene, tmp_path):
    import bmesh

    bpy = factory_scene
    obj = make_object(bpy, "Planted", PLANTED_VERTICES, PLANTED_FACES)
    bpy.ops.object.mode_set(mode="EDIT")
    check_report(bpy, tmp_path)
    assert bpy.ops.meshflow.select_report_row(row="boundary_edges") == {"FINISHED"}
    bm = bmesh.from_edit_mesh(obj.data)
    bm.verts.ensure_lookup_table()
    bm.verts[0].co.x -= 0.5
    bmesh.update_edit_mesh(obj.data)
    with pytest.raises(RuntimeError, match="changed since it was checked"):
        bpy.ops.meshflow.select_report_row(row="boundary_edges")
    check_report(bpy, tmp_path, "again.json")
    assert bpy.ops.meshflow.select_report_row(row="boundary_edges") == {"FINISHED"}


def test_rows_refuse_indices_from_topology_changing_modifiers(factory_scene, tmp_path):
    bpy = factory_scene
    obj = make_object(bpy, "Planted", PLANTED_VERTICES, PLANTED_FACES)
    obj.modifiers.new("Subdivision", "SUBSURF").levels = 1
    check_report(bpy, tmp_path)  # Object Mode: the evaluated mesh
    bpy.ops.object.mode_set(mode="EDIT")
    with pytest.raises(RuntimeError, match="check again in Edit Mode|run Check again in Edit Mode"):
        bpy.ops.meshflow.select_report_row(row="boundary_edges")


def test_check_bad_input(factory_scene):
    bpy = factory_scene
    with pytest.raises(RuntimeError, match="No active object"):
        bpy.ops.meshflow.check()
    make_object(bpy, "Cloud", [(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    with pytest.raises(RuntimeError, match="no faces"):
        bpy.ops.meshflow.check()
    bpy.ops.object.camera_add()
    with pytest.raises(RuntimeError, match="camera object"):
        bpy.ops.meshflow.check()
    nan = make_object(bpy, "NaN", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    nan.data.vertices[1].co.x = float("nan")
    with pytest.raises(RuntimeError, match="non-finite"):
        bpy.ops.meshflow.check()


def test_check_hostile_meshes_give_reports_and_leave_the_mesh(factory_scene, tmp_path):
    """Hostile geometry inside Blender: a tetrahedron 1e30 wide and 600 stacked, shifted copies
    of one triangle (179,700 intersecting pairs, every one counted) are checked to a report,
    and the mesh is unchanged."""
    bpy = factory_scene
    big = make_object(bpy, "Huge", [(0, 0, 0), (1e30, 0, 0), (0, 1e30, 0), (0, 0, 1e30)],
                      [(0, 2, 1), (0, 1, 3), (1, 2, 3), (2, 0, 3)])
    before = vertex_buffer(big.data).copy()
    result = check_report(bpy, tmp_path, "huge.json")
    assert result["boundary_edges"] == 0 and result["self_intersecting_pairs"] == 0, result
    assert np.array_equal(vertex_buffer(big.data), before)
    copies = 600
    vertices = [v for i in range(copies) for v in ((i * 1e-5, 0, 0), (1 + i * 1e-5, 0, 0), (i * 1e-5, 1, 0))]
    make_object(bpy, "Stacked", vertices, [(3 * i, 3 * i + 1, 3 * i + 2) for i in range(copies)])
    result = check_report(bpy, tmp_path, "stacked.json")
    assert result["self_intersecting_pairs"] == copies * (copies - 1) // 2
    assert result["self_intersecting_faces"] == copies


def test_threads_follow_the_preference_then_the_scene(factory_scene):
    """The native calls' thread count: the add-on preference when set, else the scene's
    Performance > Threads when it is Fixed, else 0 (every core but one, in the native module)."""
    import importlib

    bpy = factory_scene
    lib = importlib.import_module(ADDON_MODULE + ".lib")
    prefs = bpy.context.preferences.addons[ADDON_MODULE].preferences
    render = bpy.context.scene.render
    try:
        prefs.threads = 0
        render.threads_mode = "AUTO"
        assert lib.native_threads(bpy.context) == 0
        render.threads_mode = "FIXED"
        render.threads = 3
        assert lib.native_threads(bpy.context) == 3
        prefs.threads = 2
        assert lib.native_threads(bpy.context) == 2
    finally:
        prefs.threads = 0
        render.threads_mode = "AUTO"


# --- smooth -----------------------------------------------------------------------------

def test_smooth_changes_vertices_and_undo_restores_them(factory_scene):
    bpy = factory_scene
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3)
    name = bpy.context.active_object.name
    before = vertex_buffer(bpy.context.active_object.data).copy()
    with undo_context(bpy):
        bpy.ops.ed.undo_push(message="before smooth")
        # Called the way the UI calls it: with an undo push (the operator's UNDO flag).
        assert bpy.ops.meshflow.smooth("EXEC_DEFAULT", True, iterations=5, factor=0.5) == {"FINISHED"}
        after = vertex_buffer(bpy.context.active_object.data)
        assert not np.allclose(after, before)
        assert len(after) == len(before)
        bpy.ops.ed.undo()
    # Undo reloads the data: look the object up again.
    assert np.array_equal(vertex_buffer(bpy.data.objects[name].data), before)


def test_smooth_bad_input(factory_scene):
    bpy = factory_scene
    with pytest.raises(RuntimeError, match="No active object"):
        bpy.ops.meshflow.smooth()
    make_object(bpy, "Cloud", [(0, 0, 0), (1, 0, 0)])
    with pytest.raises(RuntimeError, match="no faces"):
        bpy.ops.meshflow.smooth()


# --- reconstruct ------------------------------------------------------------------------

def test_reconstruct_point_cloud_mesh(factory_scene, native, tmp_path):
    bpy = factory_scene
    set_model(bpy)
    points = sampled_ellipsoid_points(native)
    source = make_object(bpy, "Scan", points)
    source.location = (2.0, -1.0, 0.5)
    source.rotation_euler = (0.3, 0.0, 1.1)
    bpy.context.view_layer.update()
    before = vertex_buffer(source.data).copy()
    matrix = np.array(source.matrix_world)

    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=3) == {"FINISHED"}
    result = bpy.context.active_object
    assert result is not source and result.name == "Scan_meshflow"
    assert len(result.data.vertices) == 642 and len(result.data.polygons) == 1280
    # Stored in a frame centred on the cloud: the source's transform, then the centre.
    centre = (points.min(axis=0).astype(np.float64) + points.max(axis=0)) / 2.0
    result_matrix = np.array(result.matrix_world)
    assert np.allclose(result_matrix[:3, :3], matrix[:3, :3], atol=1e-6)
    assert np.allclose(result_matrix[:3, 3], matrix[:3, :3] @ centre + matrix[:3, 3], atol=1e-5)
    assert "SphereUV" in result.data.uv_layers and len(result.data.uv_layers["SphereUV"].data) == 3 * 1280
    assert result.get("meshflow_certified") is True
    # The source is untouched.
    assert np.array_equal(vertex_buffer(source.data), before) and len(source.data.polygons) == 0

    # A single closed manifold shell with no self-intersections, by the add-on's own check.
    report = check_report(bpy, tmp_path)
    assert report["shells"] == 1 and report["watertight"]
    assert report["boundary_edges"] == 0 and report["non_manifold_edges"] == 0
    assert report["non_manifold_vertices"] == 0 and report["inconsistent_edges"] == 0
    assert report["self_intersecting_faces"] == 0 and report["volume"] > 0
    # The output sits on the input: its bounds match the points' (the source's object space).
    out = vertex_buffer(result.data) + centre
    scale = np.abs(points).max()
    assert np.abs(out.mean(axis=0) - points.mean(axis=0)).max() < 0.5 * scale


def test_reconstruct_undo_removes_the_result(factory_scene, native):
    bpy = factory_scene
    set_model(bpy)
    make_object(bpy, "Scan", sampled_ellipsoid_points(native))
    with undo_context(bpy):
        bpy.ops.ed.undo_push(message="before reconstruct")
        assert bpy.ops.meshflow.reconstruct("EXEC_DEFAULT", True, topology="PREVIEW", template_level=2) == {"FINISHED"}
        assert "Scan_meshflow" in bpy.data.objects
        bpy.ops.ed.undo()
    assert "Scan_meshflow" not in bpy.data.objects
    assert "Scan" in bpy.data.objects


def test_reconstruct_remeshes_a_mesh_and_a_point_cloud_object(factory_scene):
    bpy = factory_scene
    set_model(bpy)
    bpy.ops.mesh.primitive_torus_add()
    torus = bpy.context.active_object
    before = vertex_buffer(torus.data).copy()
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2) == {"FINISHED"}
    assert bpy.context.active_object.name == "Torus_meshflow"
    assert np.array_equal(vertex_buffer(torus.data), before)

    bpy.ops.mesh.primitive_uv_sphere_add()
    sphere = bpy.context.active_object
    bpy.ops.object.convert(target="POINTCLOUD")
    cloud = bpy.context.active_object
    assert cloud.type == "POINTCLOUD" and cloud is sphere or cloud.name == sphere.name
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2) == {"FINISHED"}
    assert bpy.context.active_object.name == f"{cloud.name}_meshflow"


def test_reconstruct_from_a_point_file(factory_scene, native, tmp_path):
    bpy = factory_scene
    set_model(bpy)
    path = str(tmp_path / "scan.npy")
    np.save(path, sampled_ellipsoid_points(native))
    assert bpy.ops.meshflow.reconstruct(filepath=path, topology="PREVIEW", template_level=2) == {"FINISHED"}
    assert bpy.context.active_object.name == "scan_meshflow"


def test_reconstruct_bad_input(factory_scene, tmp_path):
    bpy = factory_scene
    # (An empty preference means the shipped model: test_reconstruct_with_the_shipped_model...)
    make_object(bpy, "Scan", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)])
    set_model(bpy, str(tmp_path / "missing.pt"))
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.meshflow.reconstruct(topology="PREVIEW")
    not_a_model = tmp_path / "bad.pt"
    not_a_model.write_bytes(b"not a checkpoint")
    set_model(bpy, str(not_a_model))
    with pytest.raises(RuntimeError, match="Reconstruction failed.*checkpoint"):
        bpy.ops.meshflow.reconstruct(topology="PREVIEW")

    set_model(bpy)
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    with pytest.raises(RuntimeError, match="No active object"):
        bpy.ops.meshflow.reconstruct()
    bpy.ops.object.camera_add()
    with pytest.raises(RuntimeError, match="camera object"):
        bpy.ops.meshflow.reconstruct()
    make_object(bpy, "Empty", [])
    with pytest.raises(RuntimeError, match="no points"):
        bpy.ops.meshflow.reconstruct()
    nan = make_object(bpy, "NaN", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)])
    nan.data.vertices[3].co.y = float("nan")
    with pytest.raises(RuntimeError, match="1 of 5 points have NaN"):
        bpy.ops.meshflow.reconstruct()
    with pytest.raises(RuntimeError, match="Cannot read points"):
        bpy.ops.meshflow.reconstruct(filepath=str(tmp_path / "missing.ply"))
    assert not [o for o in bpy.data.objects if o.name.endswith("_meshflow")]


def test_reconstruct_subsamples_ten_million_points_and_says_so(factory_scene, capfd):
    bpy = factory_scene
    set_model(bpy)
    n = 10_000_001
    rng = np.random.default_rng(0)
    points = rng.normal(size=(n, 3)).astype(np.float32)
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    mesh = bpy.data.meshes.new("Huge")
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", points.ravel())
    del points
    obj = bpy.data.objects.new("Huge", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    capfd.readouterr()
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2) == {"FINISHED"}
    out = capfd.readouterr().out
    assert "subsampled 10,000,001 points to 10,000,000" in out, out


# --- morph ------------------------------------------------------------------------------

def test_morph_adds_the_second_reconstruction_as_a_shape_key(factory_scene, native):
    bpy = factory_scene
    set_model(bpy)
    make_object(bpy, "A", sampled_ellipsoid_points(native))
    bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2)
    first = bpy.context.active_object
    sphere = native.icosphere(3)
    other = native.sample_surface(sphere["vertices"] * np.float32(1.5), sphere["faces"], 3000, seed=2)
    make_object(bpy, "B", other)
    bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2)
    second = bpy.context.active_object
    second.location = (5.0, 0.0, 0.0)
    bpy.context.view_layer.update()

    first.select_set(True)
    second.select_set(True)
    bpy.context.view_layer.objects.active = first
    assert bpy.ops.meshflow.morph_add() == {"FINISHED"}
    keys = first.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", second.name]
    # The second shape where it stands in the world, in the first's object space (each result
    # is stored in a frame centred on its cloud; the transforms carry the centres).
    to_first = np.linalg.inv(np.array(first.matrix_world, np.float64)) @ np.array(second.matrix_world, np.float64)
    target = vertex_buffer(second.data) @ to_first[:3, :3].T + to_first[:3, 3]
    morph = np.empty(len(keys[1].data) * 3, np.float32)
    keys[1].data.foreach_get("co", morph)
    assert np.allclose(morph.reshape(-1, 3), target, atol=1e-5)

    # A mesh with another topology cannot be a morph target.
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)
    cube = bpy.context.active_object
    first.select_set(True)
    cube.select_set(True)
    bpy.context.view_layer.objects.active = first
    second.select_set(False)
    with pytest.raises(RuntimeError, match="different topology"):
        bpy.ops.meshflow.morph_add()


def test_reconstruct_a_ply_point_cloud_imported_by_blender(factory_scene, native, tmp_path):
    bpy = factory_scene
    set_model(bpy)
    points = sampled_ellipsoid_points(native, 2000)
    path = tmp_path / "scan.ply"
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    path.write_text(header + "\n".join(" ".join(f"{c:.6f}" for c in p) for p in points) + "\n")
    bpy.ops.wm.ply_import(filepath=str(path), forward_axis="Y", up_axis="Z")
    imported = bpy.context.active_object
    assert imported.type == "MESH" and len(imported.data.vertices) == 2000 and len(imported.data.polygons) == 0
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2) == {"FINISHED"}
    result = bpy.context.active_object
    assert result.name == "scan_meshflow" and len(result.data.polygons) == 320


# --- the shipped model ----------------------------------------------------------------

def test_reconstruct_with_the_shipped_model_and_no_preference(factory_scene, native):
    """The zip carries models/nmf-small: with the preference left empty, Reconstruct uses
    it and turns a sampled closed shape into one certified closed manifold shell."""
    bpy = factory_scene
    set_model(bpy, "")
    points = sampled_ellipsoid_points(native)
    source = make_object(bpy, "scan", points)
    before = vertex_buffer(source.data).copy()
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW") == {"FINISHED"}
    result = bpy.context.active_object
    assert result.name == "scan_meshflow" and result is not source
    assert len(result.data.vertices) == 2562 and len(result.data.polygons) == 5120
    np.testing.assert_array_equal(vertex_buffer(source.data), before)
    vertices = vertex_buffer(result.data)
    faces = np.empty(len(result.data.polygons) * 3, dtype=np.int32)
    result.data.polygons.foreach_get("vertices", faces)
    report = native.check(vertices, faces.reshape(-1, 3))
    assert report["shells"] == 1 and report["watertight"] and report["genus"] == 0
    assert report["non_manifold_edges"] == 0 and report["non_manifold_vertices"] == 0
    assert report["self_intersecting_faces"] == 0 and report["volume"] > 0
    # A trained model follows the shape: the output's extent tracks the 1 : 0.7 : 0.5 input.
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    assert extent[0] > extent[1] > extent[2], extent


# --- fit to points --------------------------------------------------------------------

def test_fit_to_points_headless(factory_scene, native, tmp_path):
    """Fit to Points with the shipped model on a sampled shape: a new object named after the
    source, one certified closed shell, the fit's numbers on it, the source unchanged."""
    bpy = factory_scene
    set_model(bpy, "")
    points = sampled_ellipsoid_points(native)
    source = make_object(bpy, "Scan", points)
    source.location = (1.0, 2.0, 0.0)
    bpy.context.view_layer.update()
    before = vertex_buffer(source.data).copy()
    prefs = bpy.context.preferences.addons[ADDON_MODULE].preferences
    assert prefs.fit_time_budget == pytest.approx(30.0) and prefs.fit_iterations == 0
    prefs.fit_iterations = 2  # the preference is the operator's default
    prefs.fit_time_budget = 900.0  # more than a loaded machine needs for 2 steps: the steps govern
    assert bpy.ops.meshflow.fit(template_level=3) == {"FINISHED"}
    result = bpy.context.active_object
    assert result is not source and result.name == "Scan_meshflow_fit"
    assert len(result.data.vertices) == 642 and len(result.data.polygons) == 1280
    assert "SphereUV" in result.data.uv_layers
    # The source's transform, then the cloud's centre (the local frame the mesh is stored in).
    centre = (points.min(axis=0).astype(np.float64) + points.max(axis=0)) / 2.0
    expected = np.array(source.matrix_world) @ np.append(centre, 1.0)
    assert np.allclose(np.array(result.matrix_world)[:3, :3], np.eye(3), atol=1e-6)
    assert np.allclose(np.array(result.matrix_world)[:3, 3], expected[:3], atol=1e-5)
    assert result.get("meshflow_certified") is True and result["meshflow_fit_iterations"] == 2
    assert result["meshflow_fit_chamfer_before"] > 0 and result["meshflow_fit_chamfer_after"] > 0
    np.testing.assert_array_equal(vertex_buffer(source.data), before)
    assert len(source.data.polygons) == 0
    report = check_report(bpy, tmp_path)
    assert report["shells"] == 1 and report["watertight"] and report["self_intersecting_faces"] == 0
    assert report["non_manifold_edges"] == 0 and report["non_manifold_vertices"] == 0


def test_fit_undo_and_bad_input(factory_scene, native):
    bpy = factory_scene
    set_model(bpy, "")
    make_object(bpy, "Scan", sampled_ellipsoid_points(native, 1500))
    with undo_context(bpy):
        bpy.ops.ed.undo_push(message="before fit")
        assert bpy.ops.meshflow.fit("EXEC_DEFAULT", True, template_level=2, iterations=1) == {"FINISHED"}
        assert "Scan_meshflow_fit" in bpy.data.objects
        bpy.ops.ed.undo()
    assert "Scan_meshflow_fit" not in bpy.data.objects and "Scan" in bpy.data.objects

    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    with pytest.raises(RuntimeError, match="No active object"):
        bpy.ops.meshflow.fit(iterations=1)
    make_object(bpy, "Same", [(1.0, 1.0, 1.0)] * 20)
    with pytest.raises(RuntimeError, match="coincide"):
        bpy.ops.meshflow.fit(iterations=1)


def test_native_fit_keeps_the_model_and_cancels(native):
    """The Python binding: a cancelled Progress raises Cancelled; bad budgets are ValueErrors."""
    model = native.Model(os.path.join(ROOT, "models", "nmf-small.safetensors"))
    points = sampled_ellipsoid_points(native, 1500)
    progress = native.Progress()
    progress.cancel()
    with pytest.raises(native.Cancelled):
        native.fit(model, points, max_iterations=5, template_level=2, progress=progress)
    with pytest.raises(ValueError, match="time budget"):
        native.fit(model, points, time_budget=-1.0, template_level=2)
    with pytest.raises(ValueError, match="max_iterations"):
        native.fit(model, points, max_iterations=0, template_level=2)
    first = native.preview(model, points, template_level=2)
    result = native.fit(model, points, max_iterations=1, template_level=2)
    assert result["fit"]["iterations"] == 1 and result["certified"]
    # Fitting works on a copy: the model reconstructs exactly as before.
    np.testing.assert_array_equal(native.preview(model, points, template_level=2)["vertices"], first["vertices"])


def test_the_default_is_the_fitted_surface_of_the_clouds_topology(factory_scene, native):
    """With no option, Reconstruct fits a surface of the cloud's own topology (here a torus,
    genus 1) at the face budget, certified; the source is never changed."""
    bpy = factory_scene
    set_model(bpy, "")
    angles = np.random.default_rng(3).uniform(0, 2 * np.pi, size=(6000, 2))
    u, v = angles[:, 0], angles[:, 1]
    points = np.stack([(1.0 + 0.4 * np.cos(v)) * np.cos(u), (1.0 + 0.4 * np.cos(v)) * np.sin(u),
                       0.4 * np.sin(v)], axis=1).astype(np.float32)
    source = make_object(bpy, "ring", points)
    before = vertex_buffer(source.data).copy()
    assert bpy.ops.meshflow.reconstruct(faces=3000) == {"FINISHED"}
    result = bpy.context.active_object
    assert result.name == "ring_meshflow" and result is not source
    assert result["meshflow_topology"] == "AUTO" and result["meshflow_genus"] == 1
    assert result["meshflow_certified"]
    assert 1500 <= len(result.data.polygons) <= 4500
    np.testing.assert_array_equal(vertex_buffer(source.data), before)
    vertices = vertex_buffer(result.data) + np.array(result.matrix_world.translation)
    faces = np.array([p.vertices[:] for p in result.data.polygons], dtype=np.int32)
    report = native.check(vertices.astype(np.float32), faces)
    assert report["genus"] == 1 and report["shells"] == 1 and report["self_intersecting_faces"] == 0
