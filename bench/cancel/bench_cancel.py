"""How fast a cancel stops each long operation: Ctrl-C on the `meshflow` CLI and
`Progress.cancel()` on the Python module (what the add-on's Esc calls).

    .venv/bin/python bench/cancel/bench_cancel.py [--runs 5] [--out bench/cancel/RESULTS.md] [--only cli|python]
        [--case NAME-PART]

The native module is the wheel `make wheel` built (target/wheels/), installed with pip into
.cache/bench-cancel/ (no network: the local wheel only). Every case starts a real job on
hostile or large input, lets it run for a delay (varied per run, so the cancel lands in
different phases), cancels, and records the seconds from the cancel to the end:
  CLI     SIGINT, then the process's exit (must be 130, "meshflow: cancelled");
  Python  Progress.cancel() on the main thread, then the worker thread's Cancelled.
The goal is 0.5 s. In the add-on, Esc calls the same Progress.cancel(); its modal timer
notices the worker has ended within one more timer period (0.1 s), so Esc's latency is the
Python latency plus at most 0.1 s.
"""
import argparse
import glob
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MESHFLOW = os.path.join(REPO, "target", "release", "meshflow")
GOAL_S = 0.5


def native_module():
    target = os.path.join(REPO, ".cache", "bench-cancel")
    wheels = sorted(glob.glob(os.path.join(REPO, "target", "wheels", "meshflow_native-*.whl")))
    if not wheels:
        sys.exit("no wheel in target/wheels: run `make wheel` first")
    stamp = os.path.join(target, os.path.basename(wheels[-1]) + ".installed")
    if not os.path.exists(stamp) or os.path.getmtime(stamp) < os.path.getmtime(wheels[-1]):
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--upgrade",
                        "--target", target, wheels[-1]], check=True)
        open(stamp, "w").close()
    sys.path.insert(0, target)
    import meshflow_native

    return meshflow_native


# --- inputs ------------------------------------------------------------------------------

def sphere_points(n, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3)).astype(np.float32)
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def write_inputs(folder):
    paths = {}
    copies = 30_000  # 450 million intersecting pairs: minutes of checking
    with open(os.path.join(folder, "copies.obj"), "w") as f:
        f.write("v 0 0 0\nv 1 0 0\nv 0 1 0\n" + "f 1 2 3\n" * copies)
    paths["copies"] = os.path.join(folder, "copies.obj")
    fan = 100_000  # one vertex shared by 100,000 faces
    with open(os.path.join(folder, "fan.obj"), "w") as f:
        angles = np.arange(fan) / fan * 2 * np.pi
        f.write("v 0 0 0.1\n")
        f.write("".join(f"v {np.cos(a):.9f} {np.sin(a):.9f} 0\n" for a in angles))
        f.write("".join(f"f 1 {i + 2} {(i + 1) % fan + 2}\n" for i in range(fan)))
    paths["fan"] = os.path.join(folder, "fan.obj")
    np.savetxt(os.path.join(folder, "sphere.xyz"), sphere_points(30_000), fmt="%.6f")
    paths["cloud"] = os.path.join(folder, "sphere.xyz")
    with open(os.path.join(folder, "big.obj"), "w") as f:
        f.write("v 0.5 0.25 0.125\n" * 6_000_000)  # 100 MB to read
    paths["big"] = os.path.join(folder, "big.obj")
    # An RGBA disc for the single-view path.
    y, x = np.mgrid[0:256, 0:256]
    alpha = (((x - 128) ** 2 + (y - 128) ** 2) < 80 ** 2).astype(np.uint8) * 255
    rgba = np.dstack([np.full_like(alpha, 230), np.full_like(alpha, 120), np.full_like(alpha, 40), alpha])
    paths["disc"] = rgba
    return paths


def icosphere(native, level):
    s = native.icosphere(level)
    return s["vertices"], s["faces"]


# --- the two ways to cancel --------------------------------------------------------------

def process_cpu(pid):
    """User + system CPU seconds of a running process so far (/proc, 10 ms ticks)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class EndedBeforeCancel(RuntimeError):
    """The job finished before its cancel was sent (a faster machine than the delay assumed)."""


def cli_latency(args, delay):
    """(wall, CPU) seconds from SIGINT (sent `delay` s after the start) to the exit of
    `meshflow args`; CPU is what the process spent meanwhile, which a loaded machine does
    not inflate the way it inflates the wall time."""
    with tempfile.TemporaryFile() as err:
        child = subprocess.Popen([MESHFLOW, *args], stdout=subprocess.DEVNULL, stderr=err, cwd=REPO)
        time.sleep(delay)
        if child.poll() is not None:
            raise EndedBeforeCancel(f"meshflow {args} ended before the cancel")
        cpu_before = process_cpu(child.pid)
        sent = time.perf_counter()
        child.send_signal(signal.SIGINT)
        _, status, usage = os.wait4(child.pid, 0)
        latency = time.perf_counter() - sent
        child.returncode = os.waitstatus_to_exitcode(status)
        code = child.returncode
        cpu = usage.ru_utime + usage.ru_stime - cpu_before
        err.seek(0)
        text = err.read().decode()
    if code != 130 or "meshflow: cancelled" not in text:
        raise RuntimeError(f"meshflow {args}: exit {code}: {text}")
    return latency, max(cpu, 0.0)


def python_latency(native, call, delay):
    """Seconds from Progress.cancel() (called `delay` s after the start) to Cancelled."""
    progress = native.Progress()
    outcome = {}

    def work():
        try:
            call(progress)
            outcome["finished"] = time.perf_counter()
        except native.Cancelled:
            outcome["cancelled"] = time.perf_counter()

    worker = threading.Thread(target=work)
    worker.start()
    time.sleep(delay)
    if not worker.is_alive():
        raise EndedBeforeCancel("the job ended before the cancel")
    cpu_before = time.process_time()
    asked = time.perf_counter()
    progress.cancel()
    worker.join(120)
    cpu = time.process_time() - cpu_before
    if "cancelled" not in outcome:
        raise RuntimeError(f"no Cancelled: {outcome}")
    return outcome["cancelled"] - asked, cpu


# --- cases ------------------------------------------------------------------------------

def cases(native, paths, folder):
    out = os.path.join(folder, "out.obj")
    svr = os.path.join(REPO, "models", "svr-small.safetensors")
    nmf = os.path.join(REPO, "models", "nmf-small.safetensors")
    disc_png = os.path.join(folder, "disc.png")
    write_png(disc_png, paths["disc"])
    cli = [
        ("check: 30,000 copies of a triangle", ["check", paths["copies"]], (0.5, 1.0, 2.0)),
        ("check: 100,000-face fan", ["check", paths["fan"]], (0.3, 0.6, 1.2)),  # 1.8 s idle
        ("reading a 100 MB OBJ", ["check", paths["big"]], (0.1, 0.2, 0.3)),
        ("reconstruct (auto topology)", ["reconstruct", paths["cloud"], "-o", out, "--time-budget", "60"],
         (0.3, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5)),
        ("reconstruct --topology sphere --faces 20000", ["reconstruct", paths["cloud"], "-o", out, "--topology", "sphere",
                                                         "--faces", "20000", "--time-budget", "60"], (0.3, 0.6, 1.0)),
        ("reconstruct --mode preview", ["reconstruct", paths["cloud"], "-o", out, "--mode", "preview", "--template-level", "6"],
         (0.5, 1.0, 2.0)),
        ("reconstruct --mode network-fit", ["reconstruct", paths["cloud"], "-o", out, "--mode", "network-fit",
                                            "--time-budget", "60"], (1.0, 3.0, 6.0)),
        ("image", ["image", disc_png, "-o", out, "--template-level", "6"], (0.5, 1.0, 2.0)),
    ]
    if native is None:
        return cli, []
    copies_faces = np.zeros((30_000, 3), np.uint32) + np.array([0, 1, 2], np.uint32)
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    rng = np.random.default_rng(1)
    soup = rng.random((6_000_000, 3), dtype=np.float32)
    soup_faces = np.arange(len(soup), dtype=np.uint32).reshape(-1, 3)
    big_v, big_f = icosphere(native, 6)
    s4_v, s4_f = icosphere(native, 4)
    cloud = sphere_points(30_000)
    svr_model, nmf_model = native.SvrModel(svr), native.Model(nmf)
    python = [
        ("check: 30,000 copies", lambda p: native.check(tri, copies_faces, progress=p, threads=1), (0.3, 0.6, 1.0)),
        ("weld: 6M-vertex soup (tolerance 1e-4)", lambda p: native.weld(soup, soup_faces, tolerance=1e-4, progress=p),
         (0.2, 0.5, 0.8)),
        ("smooth: 40,962 vertices x 100,000 Taubin steps",
         lambda p: native.smooth(big_v, big_f, 100_000, lam=0.5, mu=-0.53, threads=1, progress=p), (0.3, 0.6, 1.0)),
        ("sample_surface: 20M points", lambda p: native.sample_surface(s4_v, s4_f, 20_000_000, progress=p),
         (0.1, 0.2, 0.4)),
        ("reconstruct (auto topology)", lambda p: native.reconstruct(cloud, time_budget=60, progress=p, threads=1),
         (0.3, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5)),
        ("reconstruct (sphere topology, 20,000 faces)",
         lambda p: native.reconstruct(cloud, topology="sphere", faces=20_000, time_budget=60, progress=p, threads=1),
         (0.3, 0.6, 1.0)),
        ("preview (template level 6)", lambda p: native.preview(nmf_model, cloud, template_level=6, progress=p, threads=1),
         (0.5, 1.0, 2.0)),
        ("fit (60 s budget)", lambda p: native.fit(nmf_model, cloud, time_budget=60, progress=p, threads=1), (1.0, 3.0, 6.0)),
        ("reconstruct_image (template level 6)",
         lambda p: native.reconstruct_image(svr_model, nmf_model, paths["disc"], template_level=6, progress=p, threads=1),
         (0.5, 1.0, 2.0)),
    ]
    return cli, python


def write_png(path, rgba):
    import struct
    import zlib

    height, width = rgba.shape[:2]
    rows = b"".join(b"\0" + rgba[y].tobytes() for y in range(height))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def measure(name, run_once, delays, runs):
    walls, cpus = [], []
    for i in range(runs):
        # On an idle machine a job can end before its later delays; such a run is repeated
        # with the delay halved, so every run still measures a cancel in flight.
        delay = delays[i % len(delays)]
        while True:
            try:
                wall, cpu = run_once(delay)
                break
            except EndedBeforeCancel:
                if delay < 0.02:
                    raise
                delay /= 2
        walls.append(wall)
        cpus.append(cpu)
    row = (name, statistics.median(walls), max(walls), statistics.median(cpus), max(cpus), runs)
    print(f"{name:50s} wall median {row[1] * 1000:6.0f} max {row[2] * 1000:6.0f} ms, "
          f"CPU median {row[3] * 1000:6.0f} max {row[4] * 1000:6.0f} ms ({runs} runs)", flush=True)
    return row


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--out", default=os.path.join(REPO, "bench", "cancel", "RESULTS.md"))
    parser.add_argument("--only", choices=["cli", "python"], help="run one half")
    parser.add_argument("--case", help="run only the operations whose name contains this")
    args = parser.parse_args()
    native = native_module() if args.only != "cli" else None
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
               platform.processor())
    load_before = os.getloadavg()
    rows = {"cli": [], "python": []}
    with tempfile.TemporaryDirectory() as folder:
        paths = write_inputs(folder)
        cli, python = cases(native, paths, folder)
        if args.case:
            cli = [c for c in cli if args.case in c[0]]
            python = [c for c in python if args.case in c[0]]
        if args.only != "python":
            for name, cli_args, delays in cli:
                rows["cli"].append(measure(name, lambda d, a=cli_args: cli_latency(a, d), delays, args.runs))
        if args.only != "cli":
            for name, call, delays in python:
                rows["python"].append(measure(name, lambda d, c=call: python_latency(native, c, d), delays, args.runs))
    load_after = os.getloadavg()
    with open(args.out, "w") as f:
        f.write("# Cancel latency: Ctrl-C on the CLI, Progress.cancel() in Python (Esc in the add-on)\n\n")
        f.write(f"`bench/cancel/bench_cancel.py --runs {args.runs}`, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
                f"{cpu}, {os.cpu_count()} cores, load {load_before[0]:.1f} before and "
                f"{load_after[0]:.1f} after. Seconds from the cancel to the end of the job (CLI: the process's exit "
                f"with status 130; Python: the worker thread's `Cancelled`), and the CPU time the job spent meanwhile "
                f"(on a loaded machine the wall time can be several times the CPU time); each run cancels after a different delay "
                f"so the cancel lands in different phases. Goal: {GOAL_S} s. In the add-on, Esc calls the same "
                f"`Progress.cancel()` and the modal timer sees the end within one more 0.1 s period.\n\n")
        for title, key in (("CLI, Ctrl-C (SIGINT)", "cli"), ("Python module, `Progress.cancel()` (threads=1)", "python")):
            if not rows[key]:
                continue
            f.write(f"## {title}\n\n| operation | wall median | wall max | CPU median | CPU max | runs | "
                    f"wall max within {GOAL_S} s |\n|---|---:|---:|---:|---:|---:|---|\n")
            for name, median, worst, cpu_median, cpu_worst, runs in rows[key]:
                f.write(f"| {name} | {median * 1000:.0f} ms | {worst * 1000:.0f} ms | {cpu_median * 1000:.0f} ms | "
                        f"{cpu_worst * 1000:.0f} ms | {runs} | {'yes' if worst <= GOAL_S else 'no'} |\n")
            f.write("\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
