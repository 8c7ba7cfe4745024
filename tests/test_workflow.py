"""The add-on as an artist chains it: Reconstruct then Fit, georeferenced scans, parented
and edit-mode sources, several objects at once, smoothing that keeps the volume, one-click
simulation setup, and operators that grey out with a reason. Real bpy, the installed
extension, `bpy.ops.meshflow.*` only."""
import numpy as np
import pytest

from conftest import ADDON_MODULE
from test_addon import TEST_MODEL, make_object, sampled_ellipsoid_points, set_model, vertex_buffer


def world_vertices(obj):
    matrix = np.array(obj.matrix_world, dtype=np.float64)
    return vertex_buffer(obj.data).astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]


# --- 4. no trap between Reconstruct and Fit -------------------------------------------------

def test_fit_after_reconstruct_fits_the_cloud_the_result_came_from(factory_scene, native, capfd):
    bpy = factory_scene
    set_model(bpy)
    points = sampled_ellipsoid_points(native, 1500)
    cloud = make_object(bpy, "Scan", points)
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2) == {"FINISHED"}
    blob = bpy.context.active_object
    assert blob.name == "Scan_meshflow" and blob["meshflow_source_object"] == cloud
    capfd.readouterr()
    # The obvious next click, with the reconstruction active.
    assert bpy.ops.meshflow.fit(topology="NETWORK", template_level=2, iterations=1, time_budget=600) == {"FINISHED"}
    fitted = bpy.context.active_object
    out = capfd.readouterr().out
    # It fitted the cloud (1,500 points), not a re-mesh of the blob, and is named after it;
    # the first message already names the object that exists.
    assert fitted.name == "Scan_meshflow_fit" and fitted["meshflow_source_object"] == cloud
    assert 'Info: "Scan_meshflow_fit" from 1,500 points' in out, out
    assert "Scan_meshflow_meshflow" not in out and '"Scan_meshflow"' not in out.split("Fitted")[0]

    # With the cloud gone, Fit refuses and says what to select.
    bpy.data.objects.remove(cloud)
    bpy.context.view_layer.objects.active = blob
    with pytest.raises(RuntimeError, match="is a reconstruction.*select the point cloud"):
        bpy.ops.meshflow.fit(topology="NETWORK", template_level=2, iterations=1)


# --- 6. far from the origin -----------------------------------------------------------------

@pytest.mark.parametrize("offset", [1e6, 1e7])
def test_a_georeferenced_cloud_is_reconstructed_in_a_local_frame(factory_scene, native, offset):
    bpy = factory_scene
    set_model(bpy)
    # A 100-unit scan (a building) in map coordinates, as LiDAR stores it (float32).
    local = sampled_ellipsoid_points(native) * np.float32(100.0)
    shift = np.array([offset, -offset / 2, 25.0])
    cloud = make_object(bpy, "Lidar", (local + shift).astype(np.float32))
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=3) == {"FINISHED"}
    result = bpy.context.active_object
    # Certified in the coordinates it is stored in: small ones, with the offset in the transform.
    assert result.get("meshflow_certified") is True
    stored = vertex_buffer(result.data)
    assert np.abs(stored).max() < 200.0
    report = native.check(stored, _faces(result))
    assert report["soft_body_ready"] and report["self_intersecting_faces"] == 0 and report["degenerate_faces"] == 0
    centre = np.array(result.matrix_world.translation)
    stored_cloud = vertex_buffer(cloud.data).astype(np.float64)
    assert np.allclose(centre, (stored_cloud.min(axis=0) + stored_cloud.max(axis=0)) / 2, rtol=0, atol=1.0)
    # It sits on the scan in the world.
    assert np.abs(world_vertices(result).mean(axis=0) - stored_cloud.mean(axis=0)).max() < 50.0


def _faces(obj):
    corners = np.empty(len(obj.data.loops), dtype=np.int32)
    obj.data.loops.foreach_get("vertex_index", corners)
    return corners.reshape(-1, 3)


# --- 7. Blender conventions -------------------------------------------------------------------

def test_the_result_is_parented_like_its_source(factory_scene, native):
    bpy = factory_scene
    set_model(bpy)
    rig = bpy.data.objects.new("Rig", None)
    bpy.context.scene.collection.objects.link(rig)
    rig.location = (3.0, 0.0, 1.0)
    rig.rotation_euler = (0.0, 0.0, 0.7)
    cloud = make_object(bpy, "Scan", sampled_ellipsoid_points(native))
    cloud.parent = rig
    bpy.context.view_layer.update()
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2) == {"FINISHED"}
    result = bpy.context.active_object
    assert result.parent == rig
    # Moving the parent moves both alike.
    bpy.context.view_layer.update()
    before = world_vertices(result).mean(axis=0)
    rig.location.x += 2.0
    bpy.context.view_layer.update()
    assert np.allclose(world_vertices(result).mean(axis=0) - before, [2.0, 0.0, 0.0], atol=1e-4)


def test_a_source_in_edit_mode_is_left_in_edit_mode(factory_scene):
    bpy = factory_scene
    set_model(bpy)
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3)
    source = bpy.context.active_object
    bpy.ops.object.mode_set(mode="EDIT")
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2) == {"FINISHED"}
    assert source.mode == "EDIT" and bpy.context.active_object == source
    assert bpy.context.mode == "EDIT_MESH"
    assert f"{source.name}_meshflow" in bpy.data.objects
    bpy.ops.object.mode_set(mode="OBJECT")


def test_check_counts_polygons_beside_triangles(factory_scene, tmp_path):
    from test_addon import check_report

    bpy = factory_scene
    bpy.ops.mesh.primitive_cube_add()
    report = check_report(bpy, tmp_path)
    assert report["polygons"] == 6 and report["triangles"] == 12 and report["faces"] == 12


def _volume(obj):
    v = vertex_buffer(obj.data).astype(np.float64)
    f = _faces(obj)
    return float(np.linalg.det(v[f]).sum() / 6.0)


def test_smooth_keeps_the_volume_by_default(factory_scene):
    bpy = factory_scene
    volumes = {}
    for method in ("TAUBIN", "LAPLACIAN"):
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4)
        obj = bpy.context.active_object
        bpy.ops.object.modifier_add(type="TRIANGULATE")
        bpy.ops.object.modifier_apply(modifier=obj.modifiers[0].name)
        rng = np.random.default_rng(3)
        co = vertex_buffer(obj.data)
        co *= (1.0 + 0.02 * rng.standard_normal(len(co)))[:, None].astype(np.float32)
        obj.data.vertices.foreach_set("co", co.ravel())
        obj.data.update()
        before = _volume(obj)
        props = {} if method == "TAUBIN" else {"method": "LAPLACIAN"}
        assert bpy.ops.meshflow.smooth(iterations=10, **props) == {"FINISHED"}
        volumes[method] = _volume(obj) / before
    assert abs(volumes["TAUBIN"] - 1.0) < 0.01, volumes  # the default keeps it
    assert volumes["LAPLACIAN"] < 0.95, volumes  # plain Laplacian shrinks


def test_every_operator_greys_out_with_a_reason(factory_scene):
    bpy = factory_scene
    bpy.ops.object.camera_add()
    camera_bound = {
        "check": "camera object", "smooth": "camera object", "reconstruct": "camera object",
        "fit": "camera object", "make_simulation_ready": "camera object", "drop_test": "not a mesh",
        "morph_add": "must be a mesh", "select_report_row": "Edit Mode",
    }
    for name, reason in camera_bound.items():
        operator = getattr(bpy.ops.meshflow, name)
        assert not operator.poll(), name
        with pytest.raises(RuntimeError, match=reason):
            operator()
    # An empty object reads as one.
    empty = bpy.data.objects.new("Nothing", None)
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.view_layer.objects.active = empty
    with pytest.raises(RuntimeError, match='"Nothing" is an empty object'):
        bpy.ops.meshflow.check()
    # Every registered operator of the extension has a poll.
    for cls in bpy.types.Operator.__subclasses__():
        if cls.bl_idname.startswith("meshflow."):
            assert "poll" in vars(cls), cls.bl_idname


# --- 8. many objects at once ----------------------------------------------------------------

def test_every_selected_cloud_is_reconstructed_in_one_run(factory_scene, native, capfd):
    bpy = factory_scene
    set_model(bpy)
    clouds = []
    for index in range(3):
        clouds.append(make_object(bpy, f"Scan{index}", sampled_ellipsoid_points(native, 800) + np.float32(3 * index)))
    for cloud in clouds:
        cloud.select_set(True)
    capfd.readouterr()
    assert bpy.ops.meshflow.reconstruct(topology="PREVIEW", template_level=2) == {"FINISHED"}
    out = capfd.readouterr().out
    results = [bpy.data.objects.get(f"Scan{index}_meshflow") for index in range(3)]
    assert all(r is not None and r.get("meshflow_certified") for r in results)
    assert set(bpy.context.selected_objects) == set(results)
    assert "3 of 3 selected objects done" in out and "(3 certified)" in out, out


# --- 9. make simulation ready ---------------------------------------------------------------

def test_make_simulation_ready_gives_the_papers_rubber_body_and_a_ground(factory_scene, native):
    bpy = factory_scene
    set_model(bpy)
    cloud = make_object(bpy, "Scan", sampled_ellipsoid_points(native))
    before = vertex_buffer(cloud.data).copy()
    assert bpy.ops.meshflow.make_simulation_ready(topology="SPHERE", vertex_count="3") == {"FINISHED"}
    body = bpy.context.active_object
    assert body.name == "Scan_softbody" and len(body.data.vertices) == 642
    assert body.get("meshflow_certified") is True
    soft = body.soft_body
    assert [m.type for m in body.modifiers] == ["SOFT_BODY"]
    assert (round(soft.pull, 3), round(soft.push, 3), soft.bend) == (0.9, 0.9, 10.0) and not soft.use_goal
    grounds = [o for o in bpy.context.scene.objects if any(m.type == "COLLISION" for m in o.modifiers)]
    assert len(grounds) == 1
    assert np.array_equal(vertex_buffer(cloud.data), before)
    # Pressing Play: it falls.
    low = world_vertices(body)[:, 2].min()
    for frame in range(1, 6):
        bpy.context.scene.frame_set(frame)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = body.evaluated_get(depsgraph).data
    co = np.empty(len(evaluated.vertices) * 3, np.float32)
    evaluated.vertices.foreach_get("co", co)
    assert co.reshape(-1, 3)[:, 2].min() + body.matrix_world.translation.z < low - 1e-3
    # A second body in the same scene reuses the ground.
    make_object(bpy, "Scan2", sampled_ellipsoid_points(native) + np.float32(5.0))
    assert bpy.ops.meshflow.make_simulation_ready(vertex_count="2") == {"FINISHED"}
    assert len([o for o in bpy.context.scene.objects if any(m.type == "COLLISION" for m in o.modifiers)]) == 1


@pytest.mark.parametrize("offset, warned", [(0.0, False), (1e7, True)])
def test_make_simulation_ready_warns_where_the_solver_cannot_resolve_the_body(factory_scene, native, capfd,
                                                                               offset, warned):
    """Blender's soft body integrates in single-precision world coordinates: 10^7 units out
    its points move in steps of one unit, 0.5% of this 200-unit scan. The mesh is certified
    there (stored about its centre), but pressing Play would not show the paper's drop, so
    the operator says so; near the origin it does not."""
    bpy = factory_scene
    set_model(bpy)
    local = sampled_ellipsoid_points(native) * np.float32(100.0)
    make_object(bpy, "Lidar", (local + np.array([offset, -offset / 2, 25.0])).astype(np.float32))
    capfd.readouterr()
    assert bpy.ops.meshflow.make_simulation_ready(topology="SPHERE", vertex_count="2") == {"FINISHED"}
    out = capfd.readouterr().out
    body = bpy.context.active_object
    assert body.get("meshflow_certified") is True and body.soft_body is not None
    assert ("from the world origin" in out) == warned, out
    if warned:
        assert "steps of 1 (0.5% of its size)" in out, out


def test_a_long_job_does_not_rerun_synchronously_from_redo(factory_scene, native, capfd):
    from conftest import undo_context

    bpy = factory_scene
    set_model(bpy)
    make_object(bpy, "Scan", sampled_ellipsoid_points(native, 800))
    with undo_context(bpy):
        bpy.ops.ed.undo_push(message="before reconstruct")
        assert bpy.ops.meshflow.reconstruct("EXEC_DEFAULT", True, topology="PREVIEW", template_level=2) == {"FINISHED"}
        objects = set(bpy.data.objects.keys())
        # What Adjust Last Operation / Repeat Last do: run the last operator again, synchronously
        # (it used to reconstruct the result itself, "Scan_meshflow_meshflow", freezing Blender).
        bpy.ops.screen.repeat_last()
    assert set(bpy.data.objects.keys()) == objects


# --- the default path's options in the operators ---------------------------------------------

def ring_points(n=6000, seed=3):
    angles = np.random.default_rng(seed).uniform(0, 2 * np.pi, size=(n, 2))
    u, v = angles[:, 0], angles[:, 1]
    return np.stack([(1.0 + 0.4 * np.cos(v)) * np.cos(u), (1.0 + 0.4 * np.cos(v)) * np.sin(u),
                     0.4 * np.sin(v)], axis=1).astype(np.float32)


def test_close_gaps_up_to_decides_whether_the_hole_stays(factory_scene, native):
    """The ring's hole is 1.2 wide: closing gaps up to 0.3 keeps it (genus 1), up to 2.0
    closes it (genus 0); 0 decides from the spacing (genus 1)."""
    bpy = factory_scene
    set_model(bpy, "")
    make_object(bpy, "ring", ring_points())
    genus = {}
    for width in (0.0, 0.3, 2.0):
        bpy.context.view_layer.objects.active = bpy.data.objects["ring"]
        assert bpy.ops.meshflow.reconstruct(faces=3000, close_gaps=width) == {"FINISHED"}
        result = bpy.context.active_object
        assert result.get("meshflow_certified") is True
        genus[width] = result["meshflow_genus"]
    assert genus == {0.0: 1, 0.3: 1, 2.0: 0}, genus


def test_a_template_mesh_of_the_artists_own_sets_the_topology(factory_scene, native):
    """Topology Template Mesh: a torus object (genus 1) as the template of an ellipsoid's
    cloud gives a genus-1 result; the template is not changed; without a template, or with an
    open one, the operator says what to choose and creates nothing."""
    bpy = factory_scene
    set_model(bpy, "")
    bpy.ops.mesh.primitive_torus_add(major_radius=1.0, minor_radius=0.4)
    torus = bpy.context.active_object
    torus_before = vertex_buffer(torus.data).copy()
    cloud = make_object(bpy, "Scan", sampled_ellipsoid_points(native))
    assert bpy.ops.meshflow.reconstruct(topology="TEMPLATE", template_object=torus.name, faces=2000) == {"FINISHED"}
    result = bpy.context.active_object
    assert result.name == "Scan_meshflow" and result["meshflow_topology"] == "TEMPLATE"
    assert result["meshflow_genus"] == 1 and result.get("meshflow_certified") is True
    np.testing.assert_array_equal(vertex_buffer(torus.data), torus_before)

    objects = set(bpy.data.objects.keys())
    bpy.context.view_layer.objects.active = cloud
    with pytest.raises(RuntimeError, match="Topology is Template Mesh: choose the template mesh object"):
        bpy.ops.meshflow.reconstruct(topology="TEMPLATE")
    with pytest.raises(RuntimeError, match='no object named "nowhere"'):
        bpy.ops.meshflow.reconstruct(topology="TEMPLATE", template_object="nowhere")
    bpy.ops.mesh.primitive_plane_add()
    plane = bpy.context.active_object
    bpy.context.view_layer.objects.active = cloud
    with pytest.raises(RuntimeError, match="template mesh is not closed"):
        bpy.ops.meshflow.reconstruct(topology="TEMPLATE", template_object=plane.name)
    assert set(bpy.data.objects.keys()) == objects | {plane.name}


def test_fit_to_points_fits_the_default_path_for_its_time_budget(factory_scene, native, capfd):
    """Fit to Points' default is the fitted surface of the cloud's own topology (a ring stays
    a ring), with the fit's time budget; Network (Icosphere) is the sphere option."""
    bpy = factory_scene
    set_model(bpy, "")
    make_object(bpy, "ring", ring_points())
    capfd.readouterr()
    assert bpy.ops.meshflow.fit(time_budget=4.0, faces=3000) == {"FINISHED"}
    fitted = bpy.context.active_object
    assert fitted.name == "ring_meshflow_fit" and fitted["meshflow_topology"] == "AUTO"
    assert fitted["meshflow_genus"] == 1 and fitted.get("meshflow_certified") is True
    out = capfd.readouterr().out
    assert 'Fitted "ring_meshflow_fit": genus 1' in out and "of 4 s" in out, out


def test_make_simulation_ready_keeps_the_clouds_topology_by_default(factory_scene, native):
    bpy = factory_scene
    set_model(bpy, "")
    make_object(bpy, "ring", ring_points())
    assert bpy.ops.meshflow.make_simulation_ready(vertex_count="3") == {"FINISHED"}
    body = bpy.context.active_object
    assert body.name == "ring_softbody" and body["meshflow_genus"] == 1
    assert 0.8 * 642 <= len(body.data.vertices) <= 1.25 * 642, len(body.data.vertices)
    assert [m.type for m in body.modifiers] == ["SOFT_BODY"]
