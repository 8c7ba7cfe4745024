"""The native module as Blender installed it from the extension's wheel: numpy in, the
same report as the `meshflow check --json` CLI out, and clear errors for bad input."""
import json
import os
import subprocess
import threading
import time

import numpy as np
import pytest

from conftest import ROOT


def open_icosphere(native, level=2):
    """An icosphere with face 0 removed: one hole of three boundary edges."""
    sphere = native.icosphere(level)
    return sphere["vertices"], sphere["faces"][1:], sphere["faces"][0]


def test_installed_from_the_extension_wheel(native):
    from conftest import PROFILE

    assert os.path.realpath(native.__file__).startswith(os.path.realpath(PROFILE)), native.__file__
    assert native.version() == native.__version__


def test_clean_icosphere_is_soft_body_ready(native):
    sphere = native.icosphere(3)
    assert sphere["vertices"].shape == (642, 3) and sphere["vertices"].dtype == np.float32
    assert sphere["faces"].shape == (1280, 3) and sphere["faces"].dtype == np.uint32
    report = native.check(sphere["vertices"], sphere["faces"])
    assert report["vertices"] == 642 and report["faces"] == 1280
    assert report["soft_body_ready"] is True, report["reasons"]
    assert report["shells"] == 1 and report["watertight"] and report["genus"] == 0
    for key, indices in report["defects"].items():
        assert len(indices) == 0, key



def test_triangle_quality_counts_slivers(native):
    sphere = native.icosphere(3)
    even = native.check(sphere["vertices"], sphere["faces"])["triangle_quality"]
    assert even["under_10_deg"] == 0 and even["min_angle_deg"] > 45.0
    assert sum(even["min_angle_histogram"]) == 1280 and len(even["min_angle_histogram"]) == 12
    # Split one face at a point very near one of its edges: the new face on that edge is a sliver.
    vertices = sphere["vertices"].copy()
    a, b, c = (vertices[i] for i in sphere["faces"][0])
    near_edge = (0.499 * a + 0.499 * b + 0.002 * c).astype(np.float32)
    vertices = np.vstack([vertices, near_edge[None]])
    n = len(vertices) - 1
    ia, ib, ic = (int(i) for i in sphere["faces"][0])
    faces = np.vstack([sphere["faces"][1:], [[ia, ib, n], [ib, ic, n], [ic, ia, n]]]).astype(np.uint32)
    slivered = native.check(vertices, faces)["triangle_quality"]
    assert slivered["under_10_deg"] == 1 and slivered["min_angle_deg"] < 1.0
    assert abs(slivered["under_10_deg_percent"] - 100 / 1282) < 1e-9

def test_hole_is_reported_with_its_edges(native):
    vertices, faces, removed = open_icosphere(native)
    report = native.check(vertices, faces)
    assert report["boundary_edges"] == 3 and not report["soft_body_ready"]
    edges = report["defects"]["boundary_edges"]
    assert edges.shape == (3, 2) and edges.dtype == np.uint32
    expected = {frozenset((int(removed[i]), int(removed[(i + 1) % 3]))) for i in range(3)}
    assert {frozenset(map(int, e)) for e in edges} == expected
    assert any("boundary" in reason for reason in report["reasons"])


def test_triangle_soup_is_unwelded_and_weld_fixes_it(native):
    sphere = native.icosphere(2)
    soup_vertices = sphere["vertices"][sphere["faces"].ravel()]
    soup_faces = np.arange(len(soup_vertices), dtype=np.int64).reshape(-1, 3)
    soup = native.check(soup_vertices, soup_faces)
    assert soup["unwelded_vertices"] > 0 and soup["shells"] == len(soup_faces)
    assert not soup["soft_body_ready"]
    welded = native.weld(soup_vertices, soup_faces)
    assert welded["vertices_after"] == len(sphere["vertices"]) and welded["merged"] == len(soup_vertices) - 162
    assert native.check(welded["vertices"], welded["faces"])["soft_body_ready"]


def test_accepts_float64_int32_and_strided_input(native):
    sphere = native.icosphere(2)
    reference = native.check(sphere["vertices"], sphere["faces"])
    as64 = native.check(sphere["vertices"].astype(np.float64), sphere["faces"].astype(np.int32))
    strided_vertices = np.asfortranarray(sphere["vertices"])
    strided_faces = np.hstack([sphere["faces"], sphere["faces"]])[:, :3]
    strided = native.check(strided_vertices, strided_faces)
    for report in (as64, strided):
        for key in ("vertices", "faces", "volume", "area", "soft_body_ready", "shells"):
            assert report[key] == reference[key], key


@pytest.mark.parametrize("vertices, faces, message", [
    (np.zeros((4, 2), np.float32), np.zeros((1, 3), np.int32), "shape"),
    (np.zeros((4, 3), np.int32), np.zeros((1, 3), np.int32), "float32 or float64"),
    (np.zeros((4, 3), np.float16), np.zeros((1, 3), np.int32), "float32 or float64"),
    ([[0, 0, 0]], np.zeros((1, 3), np.int32), "numpy array"),
    (np.zeros((4, 3), np.float32), np.zeros((1, 3), np.float32), "int32"),
    (np.zeros((4, 3), np.float32), np.zeros((1, 4), np.int32), "shape"),
    (np.zeros((4, 3), np.float32), np.array([[0, 1, 4]], np.int32), "4 vertices"),
    (np.zeros((4, 3), np.float32), np.array([[0, 1, -1]], np.int64), "not a valid vertex index"),
    (np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]], np.float32), np.array([[0, 1, 2]], np.int32), "non-finite"),
    (np.array([[0, 0, 0], [1, 0, 0], [0, np.inf, 0]], np.float64), np.array([[0, 1, 2]], np.int32), "non-finite"),
])
def test_bad_input_raises_value_error(native, vertices, faces, message):
    with pytest.raises(ValueError, match=message):
        native.check(vertices, faces)


def test_thread_count_gives_the_same_report(native):
    sphere = native.icosphere(4)
    everything = native.check(sphere["vertices"], sphere["faces"])
    for threads in (1, 2, 3):
        report = native.check(sphere["vertices"], sphere["faces"], threads=threads)
        for key in ("volume", "area", "soft_body_ready", "self_intersecting_faces", "nm_faces", "genus"):
            assert report[key] == everything[key], (threads, key)


def test_bad_arguments_raise_value_error(native):
    sphere = native.icosphere(1)
    with pytest.raises(ValueError, match="degenerate_relative_area"):
        native.check(sphere["vertices"], sphere["faces"], degenerate_relative_area=float("nan"))
    with pytest.raises(ValueError, match="threads"):
        native.check(sphere["vertices"], sphere["faces"], threads=-1)
    with pytest.raises(ValueError, match="iterations"):
        native.smooth(sphere["vertices"], sphere["faces"], -3)
    with pytest.raises(ValueError, match="lam"):
        native.smooth(sphere["vertices"], sphere["faces"], 3, lam=2.0)
    with pytest.raises(ValueError, match="level"):
        native.icosphere(7)
    with pytest.raises(ValueError, match="positive area"):
        native.sample_surface(np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.int32), 10)


def test_files_round_trip_and_unreadable_files_raise_os_error(native, tmp_path):
    vertices, faces, _ = open_icosphere(native)
    for extension in ("obj", "ply", "stl"):
        path = str(tmp_path / f"open.{extension}")
        native.write_mesh(path, vertices, faces)
        mesh = native.read_mesh(path)
        assert len(mesh["faces"]) == len(faces)
    points_path = str(tmp_path / "points.npy")
    np.save(points_path, vertices.astype(np.float64))
    assert np.allclose(native.read_points(points_path), vertices)
    with pytest.raises(FileNotFoundError):
        native.read_mesh(str(tmp_path / "missing.obj"))
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n"
                        b"property float x\nproperty float y\nproperty float z\nend_header\n\x01\x02")
    with pytest.raises(OSError, match="PLY"):
        native.read_mesh(str(garbage))
    with pytest.raises(OSError):
        native.read_points(str(tmp_path / "points.unknown"))


def test_smooth_keeps_topology_and_shrinks_noise(native):
    sphere = native.icosphere(3)
    rng = np.random.default_rng(1)
    noisy = sphere["vertices"] + rng.normal(0, 0.02, sphere["vertices"].shape).astype(np.float32)
    smoothed = native.smooth(noisy, sphere["faces"], 5, lam=0.5)
    assert smoothed.shape == noisy.shape and smoothed.dtype == np.float32

    def roughness(v):
        return np.linalg.norm(v[sphere["faces"][:, 0]] - v[sphere["faces"][:, 1]], axis=1).std()
    assert roughness(smoothed) < 0.5 * roughness(noisy)


def test_taubin_smooth_removes_noise_and_keeps_the_volume(native):
    sphere = native.icosphere(3)
    faces = sphere["faces"]
    rng = np.random.default_rng(1)
    noisy = sphere["vertices"] + rng.normal(0, 0.02, sphere["vertices"].shape).astype(np.float32)

    def volume(v):
        return float(np.linalg.det(v.astype(np.float64)[faces]).sum() / 6.0)

    def roughness(v):
        return np.linalg.norm(v[faces[:, 0]] - v[faces[:, 1]], axis=1).std()

    plain = native.smooth(noisy, faces, 10, lam=0.5)
    taubin = native.smooth(noisy, faces, 10, lam=0.5, mu=-0.53)
    assert roughness(taubin) < 0.7 * roughness(noisy)
    assert abs(volume(taubin) / volume(noisy) - 1.0) < 0.01 < 1.0 - volume(plain) / volume(noisy)
    for mu in (-0.4, 0.2, -1.5, float("nan")):
        with pytest.raises(ValueError, match="mu must be in"):
            native.smooth(noisy, faces, 3, lam=0.5, mu=mu)


def test_sample_surface_is_on_the_surface_and_deterministic(native):
    sphere = native.icosphere(4)
    points = native.sample_surface(sphere["vertices"], sphere["faces"], 5000, seed=3)
    assert points.shape == (5000, 3)
    radius = np.linalg.norm(points, axis=1)
    assert radius.max() <= 1.0 + 1e-5 and radius.min() > 0.99
    assert np.array_equal(points, native.sample_surface(sphere["vertices"], sphere["faces"], 5000, seed=3))


def test_weld_smooth_and_sample_report_progress_and_cancel(native):
    """Each takes a Progress: it ends at fraction 1 with the same result as without one, and a
    cancelled Progress raises Cancelled (a MeshflowError) instead of a result."""
    sphere = native.icosphere(3)
    soup_vertices = sphere["vertices"][sphere["faces"].ravel()]
    soup_faces = np.arange(len(soup_vertices), dtype=np.uint32).reshape(-1, 3)
    calls = {
        "weld": lambda progress: native.weld(soup_vertices, soup_faces, progress=progress)["vertices"],
        "weld tolerance": lambda progress: native.weld(soup_vertices, soup_faces, tolerance=1e-4,
                                                       progress=progress)["vertices"],
        "smooth": lambda progress: native.smooth(sphere["vertices"], sphere["faces"], 4, lam=0.5, mu=-0.53,
                                                 threads=1, progress=progress),
        "sample_surface": lambda progress: native.sample_surface(sphere["vertices"], sphere["faces"], 100_000,
                                                                 seed=2, progress=progress),
    }
    for name, call in calls.items():
        progress = native.Progress()
        result = call(progress)
        assert progress.fraction == 1.0, name
        assert np.array_equal(result, call(None)), name
        cancelled = native.Progress()
        cancelled.cancel()
        with pytest.raises(native.Cancelled):
            call(cancelled)
    assert len(calls["weld tolerance"](None)) == len(sphere["vertices"])
    with pytest.raises(ValueError, match="tolerance"):
        native.weld(soup_vertices, soup_faces, tolerance=float("nan"))


def test_remesh_reaches_the_face_budget_keeping_one_certified_shell(native):
    """The certified remesh up and down from an icosphere: about the budget's faces, one
    closed shell the checker finds soft-body ready; an open mesh is refused; it reports
    progress and cancels."""
    for level, budget in ((1, 2000), (4, 800)):
        sphere = native.icosphere(level)
        out = native.remesh(sphere["vertices"], sphere["faces"], budget)
        assert out["remeshed"], out["notes"]
        assert abs(len(out["faces"]) / budget - 1.0) < 0.25, (level, len(out["faces"]))
        report = native.check(out["vertices"], out["faces"])
        assert report["soft_body_ready"] and report["shells"] == 1, report["reasons"]
        radius = np.linalg.norm(out["vertices"], axis=1)
        assert radius.max() <= 1.0 + 1e-4 and radius.min() > 0.9  # on the input's surface
    sphere = native.icosphere(2)
    with pytest.raises(ValueError, match="not a certified closed surface"):
        native.remesh(sphere["vertices"], sphere["faces"][:-1], 500)
    with pytest.raises(ValueError, match="target_faces"):
        native.remesh(sphere["vertices"], sphere["faces"], 0)
    progress = native.Progress()
    native.remesh(sphere["vertices"], sphere["faces"], 500, progress=progress)
    assert progress.fraction == 1.0
    cancelled = native.Progress()
    cancelled.cancel()
    with pytest.raises(native.Cancelled):
        native.remesh(sphere["vertices"], sphere["faces"], 500, progress=cancelled)


def test_progress_object(native):
    progress = native.Progress()
    assert progress.fraction == 0.0 and not progress.cancelled
    progress.cancel()
    assert progress.cancelled
    assert issubclass(native.Cancelled, native.MeshflowError)


def test_check_releases_the_gil(native):
    """While a long check runs on a worker thread, the main thread keeps running Python."""
    sphere = native.icosphere(6)  # 81920 faces
    busy = threading.Event()
    done = threading.Event()

    def work():
        busy.set()
        for _ in range(3):
            native.check(sphere["vertices"], sphere["faces"])
        done.set()

    worker = threading.Thread(target=work)
    worker.start()
    busy.wait()
    ticks = 0
    start = time.perf_counter()
    while not done.is_set():
        ticks += 1
        time.sleep(0)
    elapsed = time.perf_counter() - start
    worker.join()
    # Holding the GIL for the whole call would leave the loop only a few switch intervals.
    assert elapsed > 0.02 and ticks > 200, (elapsed, ticks)


def test_report_equals_cli_json(native, tmp_path):
    cli = os.environ.get("MESHFLOW_CLI", os.path.join(ROOT, "target", "release", "meshflow"))
    if not os.path.isfile(cli):
        pytest.fail(f"the meshflow CLI is not built at {cli}: run `make build`")
    vertices, faces, _ = open_icosphere(native, 3)
    path = str(tmp_path / "open.ply")
    native.write_mesh(path, vertices, faces)
    run = subprocess.run([cli, "check", path, "--json"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    from_cli = json.loads(run.stdout)
    mesh = native.read_mesh(path)
    from_python = native.check(mesh["vertices"], mesh["faces"])
    from_python.pop("defects")
    from_cli.pop("timings_ms")
    from_python.pop("timings_ms")
    assert set(from_cli) <= set(from_python)
    for key, value in from_cli.items():
        assert from_python[key] == value, key


TEST_MODEL = os.path.join(ROOT, "native", "nmf", "tests", "fixtures", "nmf_small.pt")


def test_check_counts_every_pair_lists_a_capped_few_and_cancels(native):
    """Stacked copies of one triangle: every pair intersects. The counts are exact, the listed
    pairs stop at the cap, the progress reaches 1, and a cancel from another thread while the
    search runs stops it with Cancelled."""
    copies = 1500
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    faces = np.tile(np.array([[0, 1, 2]], np.uint32), (copies, 1))
    progress = native.Progress()
    report = native.check(vertices, faces, progress=progress)
    assert progress.fraction == 1.0
    assert report["self_intersecting_pairs"] == copies * (copies - 1) // 2
    assert report["self_intersecting_faces"] == copies
    assert report["self_intersecting_pairs_listed"] == 1 << 20
    assert report["defects"]["self_intersecting_pairs"].shape == (1 << 20, 2)

    cancelled = native.Progress()
    cancelled.cancel()
    with pytest.raises(native.Cancelled):
        native.check(vertices, faces, progress=cancelled)

    # 12,000 copies: 72 million pairs, many seconds of work; cancelled after 0.2 s.
    many = np.tile(np.array([[0, 1, 2]], np.uint32), (12_000, 1))
    progress = native.Progress()
    outcome = {}

    def work():
        try:
            outcome["report"] = native.check(vertices, many, progress=progress)
        except native.Cancelled:
            outcome["cancelled_at"] = time.perf_counter()

    worker = threading.Thread(target=work)
    worker.start()
    time.sleep(0.2)
    asked = time.perf_counter()
    progress.cancel()
    worker.join(60)
    assert not worker.is_alive() and "cancelled_at" in outcome, outcome.keys()
    print(f"check stopped {outcome['cancelled_at'] - asked:.3f} s after cancel")


def test_preview_with_progress_and_cancel(native, tmp_path):
    """With the parity fixture's seeded random-weight model (no trained weights exist yet)."""
    model = native.Model(TEST_MODEL)
    sphere = native.icosphere(3)
    points = native.sample_surface(sphere["vertices"] * np.float32(3.0), sphere["faces"], 2000, seed=0)
    progress = native.Progress()
    result = native.preview(model, points, template_level=3, progress=progress, rtol=1e-4)
    assert progress.fraction == 1.0
    assert result["vertices"].shape == (642, 3) and result["faces"].shape == (1280, 3)
    assert result["uvs"].shape == (642, 2) and (result["uvs"] >= 0).all() and (result["uvs"] <= 1).all()
    assert np.array_equal(result["faces"], sphere["faces"])  # the template's topology
    report = result["report"]
    assert result["certified"] == (not result["defects"])
    assert report["shells"] == 1 and report["watertight"] and report["self_intersecting_faces"] == 0
    assert isinstance(report["defects"]["boundary_edges"], np.ndarray)

    cancelled = native.Progress()
    cancelled.cancel()
    with pytest.raises(native.Cancelled):
        native.preview(model, points, progress=cancelled)
    with pytest.raises(ValueError, match="empty"):
        native.preview(model, np.zeros((0, 3), np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        native.preview(model, np.array([[0, 0, 0], [np.nan, 0, 0]], np.float32))
    with pytest.raises(ValueError, match="rtol"):
        native.preview(model, points, rtol=0.0)
    with pytest.raises(ValueError, match="level"):
        native.preview(model, points, template_level=9)


def test_reconstruct_fits_a_certified_surface_by_topology(native):
    """The default path: no model, the topology asked for, always certified."""
    sphere = native.icosphere(3)
    points = native.sample_surface(sphere["vertices"] * np.float32([2.0, 1.0, 0.7]), sphere["faces"], 6000, seed=1)
    progress = native.Progress()
    result = native.reconstruct(points, faces=1280, topology="sphere", progress=progress)
    assert progress.fraction == 1.0 and result["certified"]
    assert np.array_equal(result["faces"], native.icosphere(3)["faces"])  # one vertex order for every result
    assert result["uvs"].shape == (642, 2)
    assert result["surface"]["genus"] == 0 and result["surface"]["shells"] == 1
    assert result["report"]["self_intersecting_faces"] == 0
    auto = native.reconstruct(points, faces=3000)
    assert auto["certified"] and auto["uvs"] is None and auto["surface"]["topology"] == "auto"
    own = native.reconstruct(points, faces=1280, template=(sphere["vertices"], sphere["faces"]))
    assert own["surface"]["topology"] == "template" and np.array_equal(own["faces"], sphere["faces"])

    cancelled = native.Progress()
    cancelled.cancel()
    with pytest.raises(native.Cancelled):
        native.reconstruct(points, progress=cancelled)
    with pytest.raises(ValueError, match="topology"):
        native.reconstruct(points, topology="torus")
    with pytest.raises(ValueError, match="face budget"):
        native.reconstruct(points, faces=10)
    with pytest.raises(ValueError, match="boundary edges"):
        native.reconstruct(points, template=(sphere["vertices"], sphere["faces"][:-1]))


def test_model_file_errors(native, tmp_path):
    with pytest.raises(FileNotFoundError):
        native.Model(str(tmp_path / "missing.pt"))
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(OSError):
        native.Model(str(bad))
