"""Tests of the data-set pipeline: `python -m pytest data/test_dataset.py` (dev venv).

The geometry tests build small meshes whose answers are known (a torus has genus 1, a
triangle with three times the area gets three times the samples). The last test checks the
built data set itself when .cache/data holds one.
"""

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import build_dataset  # noqa: E402
import genus_shapes  # noqa: E402
import load  # noqa: E402
import procedural  # noqa: E402
import sources  # noqa: E402
from geometry import (Z_UP_TO_Y_UP, GeometryError, TriangleSoup, convex_parts_keep_outer,  # noqa: E402
                      normalise, parse_obj, sample_surface, topology)

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".cache", "data")


def torus(major=1.0, minor=0.3, n=24, m=12) -> TriangleSoup:
    u, v = np.meshgrid(np.arange(n) * 2 * np.pi / n, np.arange(m) * 2 * np.pi / m, indexing="ij")
    verts = np.stack([(major + minor * np.cos(v)) * np.cos(u), minor * np.sin(v),
                      (major + minor * np.cos(v)) * np.sin(u)], axis=-1).reshape(-1, 3)
    faces = []
    for i in range(n):
        for j in range(m):
            a, b = i * m + j, i * m + (j + 1) % m
            c, d = ((i + 1) % n) * m + j, ((i + 1) % n) * m + (j + 1) % m
            faces += [(a, c, d), (a, d, b)]
    return TriangleSoup(verts, np.array(faces))


def cube(centre, half) -> TriangleSoup:
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return TriangleSoup(np.asarray(centre) + half * corners, np.array(faces))


def test_topology_sphere_torus_open_and_two_shells():
    sphere = procedural.icosphere(2)
    top = topology(sphere)
    assert (top.closed, top.genus, top.shells) == (True, 0, 1)
    top = topology(torus())
    assert (top.closed, top.genus, top.shells) == (True, 1, 1)
    holed = TriangleSoup(sphere.vertices, sphere.triangles[1:])
    top = topology(holed)
    assert not top.closed and top.genus is None
    two = TriangleSoup(np.concatenate([sphere.vertices, sphere.vertices + 3]),
                       np.concatenate([sphere.triangles, sphere.triangles + len(sphere.vertices)]))
    top = topology(two)
    assert (top.closed, top.genus, top.shells) == (True, 0, 2)


def test_topology_rejects_pinched_vertices():
    # Two tetrahedra sharing one vertex: every edge has two faces, but the shared vertex has
    # two fans, so the surface is not a manifold (and Euler's formula would give a wrong genus).
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    soup = TriangleSoup(np.concatenate([tet, -tet[1:]]),
                        np.concatenate([faces, np.where(faces == 0, 0, faces + 3)[:, ::-1]]))
    top = topology(soup)
    assert not top.closed and top.genus is None and top.shells == 1
    assert topology(TriangleSoup(tet, faces)).closed


def test_topology_welds_split_vertices_and_rejects_flipped_faces():
    # An OBJ that repeats each corner per face (as exporters do per UV seam) is still closed.
    c = cube((0, 0, 0), 1.0)
    soup = TriangleSoup(c.vertices[c.triangles.reshape(-1)], np.arange(len(c.triangles) * 3).reshape(-1, 3))
    assert topology(soup).closed
    flipped = TriangleSoup(c.vertices, np.concatenate([c.triangles[:1, ::-1], c.triangles[1:]]))
    assert not topology(flipped).closed


def test_parse_obj_fans_polygons_and_resolves_relative_indices():
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1/1 2/1/1 3/1/1 4/1/1\nv 0 0 1\nf -1 -4 -5\n"
    soup = parse_obj(text)
    assert soup.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [4, 1, 0]]
    with pytest.raises(GeometryError):
        parse_obj("v 0 0 0\nl 1 1\n")
    with pytest.raises(GeometryError):
        parse_obj("v 0 0 0\nf 1 2 3\n")  # index out of range


def test_normalise_centres_bounding_box_and_scales_to_unit_sphere():
    soup, centre, scale = normalise(cube((10, -5, 2), 3.0))
    assert np.allclose(centre, (10, -5, 2))
    assert np.isclose(np.linalg.norm(soup.vertices, axis=1).max(), 1.0)
    assert np.allclose(soup.vertices.min(axis=0), -soup.vertices.max(axis=0))
    assert np.isclose(scale, 3.0 * np.sqrt(3))


def test_sampling_is_area_weighted_on_the_surface_and_seeded():
    # Two triangles in the plane z=0 with areas 0.5 and 1.5.
    soup = TriangleSoup(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [5, 0, 0], [2, 1, 0]], float),
                        np.array([[0, 1, 2], [3, 4, 5]]))
    points, normals = sample_surface(soup, 40_000, np.random.default_rng(1))
    share_big = np.mean(points[:, 0] >= 2)
    assert abs(share_big - 0.75) < 0.01
    assert np.allclose(points[:, 2], 0) and np.allclose(normals, [0, 0, 1])
    small = points[points[:, 0] < 2]
    assert np.all(small[:, 0] + small[:, 1] <= 1 + 1e-9)
    # Uniform inside the small triangle: the mean is its centroid.
    assert np.allclose(small[:, :2].mean(axis=0), [1 / 3, 1 / 3], atol=0.01)
    again, _ = sample_surface(soup, 40_000, np.random.default_rng(1))
    assert np.array_equal(points, again)


def test_convex_union_sampling_drops_buried_points():
    a, b = cube((0, 0, 0), 1.0), cube((1, 0, 0), 1.0)
    whole = TriangleSoup(np.concatenate([a.vertices, b.vertices]),
                         np.concatenate([a.triangles, b.triangles + len(a.vertices)]))
    keep = convex_parts_keep_outer([a, b], [0, len(a.triangles)])
    points, _ = sample_surface(whole, 5000, np.random.default_rng(0), keep=keep, oversample=3)
    inside_a = np.all(np.abs(points) < 1 - 1e-6, axis=1)
    inside_b = np.all(np.abs(points - [1, 0, 0]) < 1 - 1e-6, axis=1)
    assert not inside_a.any() and not inside_b.any()
    # The union's outer surface only: no samples on the buried walls x = 0 (of b) and x = 1 (of a)
    # except on their edges, which lie on the union's boundary.
    on_buried_wall = (np.isclose(points[:, 0], 0) | np.isclose(points[:, 0], 1)) & \
        np.all(np.abs(points[:, 1:]) < 1 - 1e-6, axis=1)
    assert not on_buried_wall.any()


def test_convex_union_rejection_runs_in_the_normalised_frame():
    # Parts far from the origin and large: the rejection must use the same centre and scale as
    # the samples, or buried points slip through.
    a, b = cube((100, 50, 0), 10.0), cube((110, 50, 0), 10.0)
    whole = TriangleSoup(np.concatenate([a.vertices, b.vertices]),
                         np.concatenate([a.triangles, b.triangles + len(a.vertices)]))
    loaded = sources.LoadedShape(whole, convex_parts=[a, b])
    _, centre, scale, points, _ = build_dataset.normalise_and_sample(loaded, np.random.default_rng(3), 4000)
    original = points * scale + centre
    assert np.isclose(np.linalg.norm(points, axis=1).max(), 1.0, atol=0.05)
    for c in ((100, 50, 0), (110, 50, 0)):
        assert not np.all(np.abs(original - c) < 10 - 1e-4, axis=1).any()


def test_z_up_conversion():
    assert np.allclose(Z_UP_TO_Y_UP @ [0, 0, 1], [0, 1, 0])
    assert np.isclose(np.linalg.det(Z_UP_TO_Y_UP), 1.0)


@pytest.mark.parametrize("kind", procedural.KINDS)
def test_procedural_shapes_are_closed_genus_zero_and_deterministic(kind):
    for seed in range(5):
        soup, params = procedural.generate(kind, seed)
        top = topology(soup)
        assert (top.closed, top.genus, top.shells) == (True, 0, 1), (kind, seed, top)
        assert procedural._signed_volume(soup) > 0  # outward winding
        again, _ = procedural.generate(kind, seed)
        assert np.array_equal(soup.vertices, again.vertices)
    other, _ = procedural.generate(kind, 99)
    assert not np.array_equal(soup.vertices, other.vertices)


@pytest.mark.parametrize("kind", genus_shapes.KINDS)
def test_genus_shapes_have_their_stated_genus_and_are_deterministic(kind):
    """Each family's first shape passes the build's verification (with `meshflow check` when a
    binary is there), has genus 1-5, winds outward, and is the same mesh when drawn again."""
    checker = build_dataset.meshflow_checker()
    soup, params = build_dataset.genus_shape(kind, 0, checker)
    top = topology(soup)
    assert (top.closed, top.shells, top.genus) == (True, 1, params["genus"]), (kind, top, params)
    assert 1 <= params["genus"] <= 5
    assert procedural._signed_volume(soup) > 0
    again, _ = genus_shapes.generate_attempt(kind, 0, params["attempt"])
    assert np.array_equal(soup.vertices, again.vertices)


def test_genus_verification_rejects_a_wrong_genus():
    soup = torus()
    assert build_dataset.verify_genus_shape(soup, 1, None) is None
    assert "genus 1" in build_dataset.verify_genus_shape(soup, 2, None)
    open_soup = TriangleSoup(soup.vertices, soup.triangles[1:])
    assert "closed False" in build_dataset.verify_genus_shape(open_soup, 1, None)


def test_splits_keep_groups_together_and_stratify():
    records = [{"id": f"c{i}", "category": "chair", "group": f"c{i}"} for i in range(50)]
    records += [{"id": f"p{i}", "category": "plane", "group": f"g{i // 5}"} for i in range(60)]
    records += [{"id": "lone", "category": "boat", "group": "lone"}]
    records += [{"id": f"b{i}", "category": "balloon", "group": "balloons"} for i in range(8)]
    build_dataset.assign_splits(records)
    chairs = [r["split"] for r in records if r["category"] == "chair"]
    assert (chairs.count("test"), chairs.count("val"), chairs.count("train")) == (5, 5, 40)
    planes = {}
    for r in records:
        if r["category"] == "plane":
            planes.setdefault(r["group"], set()).add(r["split"])
    assert all(len(s) == 1 for s in planes.values())
    plane_splits = [r["split"] for r in records if r["category"] == "plane"]
    assert plane_splits.count("test") == 5 and plane_splits.count("val") == 5
    assert next(r["split"] for r in records if r["id"] == "lone") == "train"
    # One group bigger than the 10% share cannot go to test or val as a whole: train.
    assert {r["split"] for r in records if r["category"] == "balloon"} == {"train"}
    first = [r["split"] for r in records]
    build_dataset.assign_splits(records)
    assert [r["split"] for r in records] == first


def test_sweet_home_classes_and_properties():
    assert sources.sh3d_class("Desk lamp", "Office", False) == "lamp"
    assert sources.sh3d_class("Corner sofa", "Living room", False) == "sofa"
    assert sources.sh3d_class("Bar stool", "Kitchen", False) == "chair"
    assert sources.sh3d_class("Glass table", "Living room", False) == "table"
    assert sources.sh3d_class("Double window", "Doors and windows", True) == "door_window"
    props = sources._read_java_properties("# c\nname#1=Bill 10\\u20ac\nmodel#1=/a/b.obj\nlong=a\\\n  b\n")
    assert props == {"name#1": "Bill 10\u20ac", "model#1": "/a/b.obj", "long": "ab"}


@pytest.mark.skipif(not os.path.exists(os.path.join(DATA, "manifest.json")), reason="data set not built (make data)")
def test_built_data_set_is_consistent():
    with open(os.path.join(DATA, "manifest.json")) as handle:
        manifest = json.load(handle)
    shapes = manifest["shapes"]
    assert len(shapes) > 1000
    splits = {s: {r["id"] for r in shapes if r["split"] == s} for s in ("train", "val", "test")}
    assert not (splits["train"] & splits["test"]) and not (splits["val"] & splits["test"])
    groups = {}
    for r in shapes:
        groups.setdefault(r["group"], set()).add(r["split"])
    assert all(len(s) == 1 for s in groups.values())
    rng = np.random.default_rng(0)
    for r in rng.choice(shapes, size=50, replace=False):
        points = np.load(os.path.join(DATA, r["point_file"]))
        assert points.shape == (manifest["points_per_shape"], 6) and points.dtype == np.float16
        xyz, normal = points[:, :3].astype(np.float32), points[:, 3:].astype(np.float32)
        assert np.linalg.norm(xyz, axis=1).max() <= 1.0 + 2e-3
        assert np.allclose(np.linalg.norm(normal, axis=1), 1.0, atol=2e-3)
        assert r["licence"] and r["category"] and r["up_axis"] in ("Y", "Z")


@pytest.mark.skipif(not os.path.exists(os.path.join(DATA, "manifest.json")), reason="data set not built (make data)")
def test_loader_reads_splits_and_points():
    ds = load.DataSet(DATA)
    test = ds.records("test")
    assert test and all(r["split"] == "test" for r in test)
    chairs = ds.records("train", category="chair")
    assert chairs and all(r["category"] == "chair" for r in chairs)
    points, normals = ds.points(test[0]["id"])
    assert points.shape == normals.shape == (ds.manifest["points_per_shape"], 3) and points.dtype == np.float32
    with open(os.path.join(DATA, "splits", "test.txt")) as handle:
        assert [line.strip() for line in handle] == [r["id"] for r in test]
    with pytest.raises(ValueError):
        ds.records("training")
    with pytest.raises(FileNotFoundError):
        load.DataSet(os.path.join(DATA, "no-such-folder"))
