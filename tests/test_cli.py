"""The headless command line `addon/cli.py`, run as its own process (as `blender -b -P
addon/cli.py -- ...` would run it; here through the pip bpy module) against the profile in
which conftest.py installed the extension."""
import json
import os
import subprocess
import tempfile

import numpy as np
import pytest

from conftest import PYTHON, ROOT, cli_env

CLI = os.path.join(ROOT, "addon", "cli.py")
TEST_MODEL = os.path.join(ROOT, "native", "nmf", "tests", "fixtures", "nmf_small.pt")


def run_cli(*args, env=None):
    return subprocess.run([PYTHON, CLI, "--", *args], capture_output=True, text=True, timeout=300,
                          env=env or cli_env(), cwd=ROOT)


def test_check_prints_the_report(blender, native, tmp_path):
    sphere = native.icosphere(3)
    path = str(tmp_path / "open.obj")
    native.write_mesh(path, sphere["vertices"], sphere["faces"][1:])
    run = run_cli("check", path, "--json")
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["vertices"] == 642 and report["faces"] == 1279
    assert report["boundary_edges"] == 3 and not report["soft_body_ready"]

    human = run_cli("check", path)
    assert human.returncode == 0 and "NOT soft-body ready" in human.stdout


def test_check_unreadable_input_exits_2(blender, tmp_path):
    run = run_cli("check", str(tmp_path / "missing.obj"))
    assert run.returncode == 2 and "cannot read" in run.stderr
    run = run_cli("check", str(tmp_path / "mesh.xyz"))
    assert run.returncode == 2 and "unsupported mesh file type" in run.stderr
    run = run_cli("frobnicate")
    assert run.returncode == 2


def test_reconstruct_writes_a_manifold_mesh(blender, native, tmp_path):
    sphere = native.icosphere(3)
    points = native.sample_surface(sphere["vertices"] * np.float32(2.0), sphere["faces"], 3000, seed=0)
    points_path = str(tmp_path / "scan.npy")
    np.save(points_path, points)
    out = str(tmp_path / "out" / "scan.obj")
    run = run_cli("reconstruct", points_path, "-o", out, "--model", TEST_MODEL, "--template-level", "3", "--topology", "preview")
    assert run.returncode == 0, run.stderr
    assert "certified manifold" in run.stdout
    mesh = native.read_mesh(out)
    assert mesh["vertices"].shape == (642, 3) and mesh["faces"].shape == (1280, 3)
    report = native.check(mesh["vertices"], mesh["faces"])
    assert report["shells"] == 1 and report["watertight"] and report["self_intersecting_faces"] == 0
    with open(out, encoding="utf-8") as obj_file:
        assert any(line.startswith("vt ") for line in obj_file)


def test_reconstruct_without_a_model_is_a_clear_error(blender, native, tmp_path):
    points_path = str(tmp_path / "scan.npy")
    np.save(points_path, native.icosphere(2)["vertices"])
    run = run_cli("reconstruct", points_path, "-o", str(tmp_path / "out.obj"),
                  "--model", str(tmp_path / "none.pt"))
    # A model file that is not there is an unusable argument (exit code 2), named.
    assert run.returncode == 2 and "none.pt: no such file" in run.stderr


def test_droptest_writes_its_report(blender, native, tmp_path):
    sphere = native.icosphere(2)
    path = str(tmp_path / "sphere.obj")
    native.write_mesh(path, sphere["vertices"], sphere["faces"])
    report_path = str(tmp_path / "drop.json")
    run = run_cli("droptest", path, "--frames", "12", "--report", report_path)
    with open(report_path, encoding="utf-8") as report_file:
        report = json.load(report_file)
    # 12 frames end before the body lands (frame ~22): not a PASS, and the exit status says so.
    assert report["status"] == "INCONCLUSIVE" and not report["passed"]
    assert run.returncode == 1, run.stderr
    assert "TOO SHORT TO JUDGE" in run.stdout and "no floor contact in 12 frames" in run.stderr
    # Self collision is off unless asked for (the drop test's default, settings.py).
    assert report["settings"]["material"]["use_self_collision"] is False
    run = run_cli("droptest", path, "--frames", "4", "--self-collision", "--report", report_path)
    with open(report_path, encoding="utf-8") as report_file:
        assert json.load(report_file)["settings"]["material"]["use_self_collision"] is True, run.stderr


def test_droptest_failed_verdict_exits_1(blender, native, tmp_path):
    # A triangle soup (no shared vertices): Blender's OBJ importer keeps it unwelded, and
    # the soft body collapses or explodes, so the verdict is FAIL and a pipeline must see it.
    sphere = native.icosphere(2)
    corners = sphere["vertices"][sphere["faces"].ravel()]
    soup_faces = np.arange(len(corners), dtype=np.uint32).reshape(-1, 3)
    path = str(tmp_path / "soup.obj")
    native.write_mesh(path, corners, soup_faces)
    run = run_cli("droptest", path, "--frames", "12")
    assert run.returncode == 1, (run.returncode, run.stdout, run.stderr)
    assert "FAILED" in run.stdout and "failed the drop test" in run.stderr


def test_without_the_extension_installed_it_says_so(blender, tmp_path):
    profile = tempfile.mkdtemp(prefix="meshflow-empty-profile-")
    env = {**os.environ}
    for name in ("BLENDER_USER_RESOURCES", "BLENDER_USER_CONFIG", "BLENDER_USER_SCRIPTS",
                 "BLENDER_USER_EXTENSIONS", "BLENDER_USER_DATAFILES"):
        env[name] = os.path.join(profile, name.lower())
    run = run_cli("check", str(tmp_path / "x.obj"), env=env)
    assert run.returncode == 2 and "not installed" in run.stderr


def test_render_a_reconstruction_beside_its_input(blender, native, tmp_path):
    import struct

    sphere = native.icosphere(3)
    points_path = str(tmp_path / "scan.npy")
    np.save(points_path, native.sample_surface(sphere["vertices"], sphere["faces"], 1000, seed=0))
    out = str(tmp_path / "render" / "side_by_side.png")
    run = run_cli("render", points_path, "-o", out, "--reconstruct", "--model", TEST_MODEL,
                  "--template-level", "2", "--size", "320x160")
    assert run.returncode == 0, run.stderr
    assert "2 objects" in run.stdout
    with open(out, "rb") as png:
        head = png.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", head[16:24]) == (320, 160)


def test_reconstruct_fit_writes_a_certified_mesh(blender, native, tmp_path):
    sphere = native.icosphere(3)
    points = native.sample_surface(sphere["vertices"] * np.float32(np.array([2.0, 1.0, 1.0], np.float32)),
                                   sphere["faces"], 3000, seed=1)
    points_path = str(tmp_path / "ellipsoid.npy")
    np.save(points_path, points)
    out = str(tmp_path / "ellipsoid_fit.obj")
    # The shipped model (no --model); a time budget no machine exhausts, so 2 steps governs.
    run = run_cli("reconstruct", points_path, "-o", out, "--fit", "--topology", "preview", "--iterations", "2",
                  "--time-budget", "600", "--template-level", "3")
    assert run.returncode == 0, run.stderr
    assert "certified manifold" in run.stdout
    mesh = native.read_mesh(out)
    report = native.check(mesh["vertices"], mesh["faces"])
    assert mesh["vertices"].shape == (642, 3) and report["shells"] == 1 and report["watertight"]
    assert report["self_intersecting_faces"] == 0
    # Fit budgets without --fit are a usage error, not silently ignored.
    misuse = run_cli("reconstruct", points_path, "-o", out, "--iterations", "2")
    assert misuse.returncode == 2 and "need --fit" in misuse.stderr
    # Iterations count the network's steps: with the default path's fit they would be ignored.
    misuse = run_cli("reconstruct", points_path, "-o", out, "--fit", "--iterations", "2")
    assert misuse.returncode == 2 and "needs --fit --topology preview" in misuse.stderr


def ring_cloud(path, n=6000):
    angles = np.random.default_rng(3).uniform(0, 2 * np.pi, size=(n, 2))
    u, v = angles[:, 0], angles[:, 1]
    points = np.stack([(1.0 + 0.4 * np.cos(v)) * np.cos(u), (1.0 + 0.4 * np.cos(v)) * np.sin(u),
                       0.4 * np.sin(v)], axis=1).astype(np.float32)
    np.save(path, points)
    return path


def test_reconstruct_closes_gaps_up_to_the_given_width_and_takes_a_template(blender, native, tmp_path):
    """--close-gaps decides whether the ring's hole (1.2 wide) stays; --template gives the
    result the topology of a mesh file (a genus-1 torus here, for an ellipsoid's cloud)."""
    ring = ring_cloud(str(tmp_path / "ring.npy"))
    genus = {}
    for width in ("0.3", "2.0"):
        out = str(tmp_path / f"ring_{width}.obj")
        run = run_cli("reconstruct", ring, "-o", out, "--faces", "3000", "--close-gaps", width, "--json")
        assert run.returncode == 0, run.stderr
        mesh = native.read_mesh(out)
        genus[width] = native.check(mesh["vertices"], mesh["faces"])["genus"]
    assert genus == {"0.3": 1, "2.0": 0}, genus

    template = str(tmp_path / "torus.obj")
    write_torus_obj(template)
    sphere = native.icosphere(3)
    ellipsoid = str(tmp_path / "ellipsoid.npy")
    np.save(ellipsoid, native.sample_surface(sphere["vertices"] * np.float32(np.array([2.0, 1.0, 1.0], np.float32)),
                                             sphere["faces"], 4000, seed=1))
    out = str(tmp_path / "ellipsoid_torus.obj")
    run = run_cli("reconstruct", ellipsoid, "-o", out, "--template", template, "--faces", "2000")
    assert run.returncode == 0, run.stderr
    mesh = native.read_mesh(out)
    report = native.check(mesh["vertices"], mesh["faces"])
    assert report["genus"] == 1 and report["shells"] == 1 and report["self_intersecting_faces"] == 0
    # Usage errors, named: a template with another topology, close-gaps without auto, out of range.
    bad = run_cli("reconstruct", ellipsoid, "-o", out, "--template", template, "--topology", "sphere")
    assert bad.returncode == 2 and "--template sets the topology itself" in bad.stderr
    bad = run_cli("reconstruct", ellipsoid, "-o", out, "--close-gaps", "0.5", "--topology", "sphere")
    assert bad.returncode == 2 and "--close-gaps applies to --topology auto" in bad.stderr
    bad = run_cli("reconstruct", ellipsoid, "-o", out, "--close-gaps", "-1")
    assert bad.returncode == 2 and "--close-gaps -1.0 is out of range" in bad.stderr
    bad = run_cli("reconstruct", ellipsoid, "-o", out, "--template", str(tmp_path / "missing.obj"))
    assert bad.returncode == 2 and "no such file" in bad.stderr


def write_torus_obj(path, major=1.0, minor=0.4, nu=24, nv=12):
    """A closed, outward-oriented quad torus (genus 1) as an OBJ file."""
    lines = []
    for i in range(nu):
        for j in range(nv):
            u, v = 2 * np.pi * i / nu, 2 * np.pi * j / nv
            r = major + minor * np.cos(v)
            lines.append(f"v {r * np.cos(u):.6f} {r * np.sin(u):.6f} {minor * np.sin(v):.6f}")
    for i in range(nu):
        for j in range(nv):
            a, b = i * nv + j, ((i + 1) % nu) * nv + j
            c, d = ((i + 1) % nu) * nv + (j + 1) % nv, i * nv + (j + 1) % nv
            lines.append(f"f {a + 1} {b + 1} {c + 1} {d + 1}")
    with open(path, "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")


def test_image_writes_a_certified_mesh(blender, native, tmp_path):
    from test_image import write_gray_png, write_random_svr_model

    svr_model = write_random_svr_model(str(tmp_path / "svr-random.safetensors"))
    y, x = np.mgrid[0:48, 0:64]
    image = str(tmp_path / "disc.png")
    write_gray_png(image, np.where((x - 32) ** 2 + (y - 24) ** 2 < 15 ** 2, 80, 255), 8)
    out = str(tmp_path / "disc_meshflow.ply")
    run = run_cli("image", image, "-o", out, "--svr-model", svr_model, "--template-level", "2")
    assert run.returncode == 0, run.stderr
    assert "certified manifold" in run.stdout
    mesh = native.read_mesh(out)
    assert mesh["faces"].shape == (320, 3)
    assert native.check(mesh["vertices"], mesh["faces"])["watertight"]
    missing = run_cli("image", str(tmp_path / "missing.png"), "-o", out, "--svr-model", svr_model)
    assert missing.returncode in (1, 2) and "missing.png" in missing.stderr


# --- the headless contract ---------------------------------------------------------------

def no_traceback(run):
    assert "Traceback" not in run.stderr and "Traceback" not in run.stdout, run.stderr


def test_json_stdout_is_only_json_for_every_command(blender, native, tmp_path):
    sphere = native.icosphere(2)
    mesh = str(tmp_path / "sphere.obj")
    native.write_mesh(mesh, sphere["vertices"], sphere["faces"])
    points = str(tmp_path / "scan.npy")
    np.save(points, native.sample_surface(sphere["vertices"], sphere["faces"], 1000, seed=0))
    runs = {
        "check": run_cli("check", mesh, "--json"),
        "reconstruct": run_cli("reconstruct", points, "-o", str(tmp_path / "out.obj"), "--model", TEST_MODEL,
                               "--template-level", "2", "--json"),
        "render": run_cli("render", mesh, "-o", str(tmp_path / "r.png"), "--size", "64x32", "--json"),
        "droptest": run_cli("droptest", mesh, "--frames", "3", "--json"),
        "error": run_cli("check", str(tmp_path / "missing.obj"), "--json"),
        "check two": run_cli("check", mesh, mesh, "--json"),
    }
    for name, run in runs.items():
        data = json.loads(run.stdout)  # the whole of stdout: nothing before or after it
        no_traceback(run)
        assert isinstance(data, dict), name
    assert runs["check"].returncode == 0 and json.loads(runs["check"].stdout)["vertices"] == 162
    assert json.loads(runs["reconstruct"].stdout)["certified"] is True
    assert json.loads(runs["render"].stdout)["width"] == 64
    drop = json.loads(runs["droptest"].stdout)
    assert runs["droptest"].returncode == 1 and drop["ok"] is False and drop["results"][0]["status"] == "INCONCLUSIVE"
    two = json.loads(runs["check two"].stdout)["results"]
    assert [r["input"] for r in two] == [mesh, mesh] and all(r["vertices"] == 162 for r in two)
    error = json.loads(runs["error"].stdout)
    assert runs["error"].returncode == 2 and error == {**error, "ok": False, "exit_code": 2}


def test_exit_codes_follow_the_readme_per_command(blender, native, tmp_path):
    corrupt = tmp_path / "corrupt.ply"
    corrupt.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nend_header\n\x01\x02")
    garbage_png = tmp_path / "garbage.png"
    garbage_png.write_bytes(b"not a png at all")
    missing = str(tmp_path / "missing.npy")
    a_file = tmp_path / "file"
    a_file.write_text("x")
    unwritable = str(a_file / "out.obj")  # a path under a file: no folder can be made there
    sphere = native.icosphere(2)
    mesh = str(tmp_path / "sphere.obj")
    native.write_mesh(mesh, sphere["vertices"], sphere["faces"])
    points = str(tmp_path / "scan.npy")
    np.save(points, sphere["vertices"])
    cases = [
        (("reconstruct", missing, "-o", str(tmp_path / "o.obj")), "no such file"),
        (("reconstruct", str(corrupt), "-o", str(tmp_path / "o.obj")), "cannot read"),
        (("reconstruct", points, "-o", unwritable), "cannot write"),
        (("reconstruct", points, "-o", str(tmp_path / "o.obj"), "--template-level", "9"), "valid values are 2 to 6"),
        (("image", str(garbage_png), "-o", str(tmp_path / "o.obj")), "cannot read"),
        (("image", str(tmp_path / "none.png"), "-o", str(tmp_path / "o.obj")), "no such file"),
        (("check", str(tmp_path / "none.stl")), "no such file"),
        (("check", mesh, "--report", str(a_file / "r.json")), "cannot write"),
        (("droptest", mesh, "--frames", "1"), "valid values are 2 to 2000"),
        (("droptest", mesh, "--vertex-budget", "10"), "valid values are 50 to 50000"),
        (("droptest", mesh, "--report", str(a_file / "d.json")), "cannot write"),
        (("render", mesh, "-o", unwritable.replace(".obj", ".png")), "cannot write"),
        (("reconstruct",), "the following arguments are required"),
    ]
    for args, message in cases:
        run = run_cli(*args)
        assert run.returncode == 2, (args, run.returncode, run.stderr)
        assert message in run.stderr, (args, run.stderr)
        no_traceback(run)


def test_reconstruct_takes_several_inputs_or_a_folder(blender, native, tmp_path):
    folder = tmp_path / "scans"
    folder.mkdir()
    sphere = native.icosphere(3)
    for index in range(2):
        np.save(str(folder / f"scan{index}.npy"),
                native.sample_surface(sphere["vertices"] * np.float32(1 + index), sphere["faces"], 1000, seed=index))
    out = tmp_path / "out"
    run = run_cli("reconstruct", str(folder), "-o", str(out), "--model", TEST_MODEL, "--template-level", "2", "--topology", "preview", "--json")
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert [r["output"] for r in data["results"]] == [str(out / "scan0_meshflow.obj"), str(out / "scan1_meshflow.obj")]
    assert all(r["certified"] for r in data["results"])
    for index in range(2):
        assert native.read_mesh(str(out / f"scan{index}_meshflow.obj"))["faces"].shape == (320, 3)
