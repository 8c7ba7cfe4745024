#!/usr/bin/env python3
"""Speed of `meshflow check` against the checks artists use, in one run on this machine.

Run in the bench venv (bench/check/run.sh does it):
    .cache/venv-bench/bin/python bench/check/speed.py [--levels 5 6 7 8] [--repeats 3]

For each icosphere (clean and with every planted defect) every timed operation runs
`--repeats` times, interleaved (round r runs every tool once before round r+1 starts),
and the median is reported.  Peers are timed in-process around the check call only:
building their mesh object is left out, as is our file read (taken from timings_ms).

Ours: the `meshflow check --json` process under /usr/bin/time -v, so the same run gives
the whole suite, the self-intersection check alone (timings_ms) and the peak RSS.
"""
import argparse
import json
import os
import pathlib
import platform
import re
import statistics
import subprocess
import sys
import time

import peers

MESHES = pathlib.Path(__file__).resolve().parents[2] / ".cache" / "bench" / "meshes"
OUT = pathlib.Path(__file__).resolve().parents[2] / ".cache" / "bench"
# run.sh passes a copy of the binary, so a rebuild by someone else mid-run changes nothing.
MESHFLOW = pathlib.Path(os.environ.get("MESHFLOW", peers.REPO / "target" / "release" / "meshflow"))
OPEN3D_SELF_INTERSECTION_MAX_FACES = 21000  # all-pairs: 65 s at 80k faces, hours at 1.3M
# timings_ms keys that are file reading, not checking (the CLI adds one if it times it).
READ_KEYS = ("read", "read_mesh", "load", "parse", "io")
# Our self-intersection check = building the face BVH + the exact pair tests, as the
# Toolbox's figure includes BVHTree.FromBMesh.
# "bvh" was a separate timing before commit e977fda (2026-12-17); since then self_intersection
# includes its BVH; both keys are summed, so a binary from before that still reads right.
SELF_INTERSECTION_KEYS = ("bvh", "self_intersection")


def run_ours(path):
    cmd = ["/usr/bin/time", "-v", str(MESHFLOW), "check", str(path), "--json"]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr[-500:]}")
    report = json.loads(proc.stdout)
    rss_kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1))
    timings = report.get("timings_ms", {})
    read_ms = sum(v for k, v in timings.items() if k in READ_KEYS)
    check_ms = sum(v for k, v in timings.items() if k not in READ_KEYS)
    si_ms = sum(timings[k] for k in SELF_INTERSECTION_KEYS if k in timings) \
        if "self_intersection" in timings else None
    return {
        "process_wall_s": wall,
        "read_s": read_ms / 1000.0,
        # The check suite: the sum of the per-check timings (file reading excluded).
        "suite_s": check_ms / 1000.0,
        # What a pipeline waits for: the process minus its file read when timings_ms
        # reports one (process start, checks, JSON output).
        "process_minus_read_s": wall - read_ms / 1000.0,
        "self_intersection_s": None if si_ms is None else si_ms / 1000.0,
        "max_rss_bytes": rss_kb * 1024,
        "timings_ms": timings,
    }


def machine_info():
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((line.split(":", 1)[1].strip() for line in lscpu.splitlines()
                  if line.startswith("Model name")), platform.processor())
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30
    return {"cpu": model, "nproc": os.cpu_count(), "memory_gib": round(mem, 1),
            "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "load_before": os.getloadavg()}


def fmt(x):
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    return f"{x:.3f}" if x < 10 else f"{x:.1f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--levels", type=int, nargs="+", default=[5, 6, 7, 8])
    ap.add_argument("--variants", nargs="+", default=["clean", "all"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json-out", type=pathlib.Path, default=OUT / "speed.json")
    args = ap.parse_args()
    if not MESHFLOW.exists():
        sys.exit(f"{MESHFLOW} not built: cargo build --release -p meshflow-cli")

    info = machine_info()
    blender = peers.BlenderPeer()
    results = []
    started = time.perf_counter()
    try:
        for level in args.levels:
            for variant in args.variants:
                name = f"ico{level}_{variant}"
                path = MESHES / f"{name}.ply"
                v, f = peers.read_ply(path)
                blender.load(path)
                tools = {
                    "blender_solid": lambda: blender.time("solid"),
                    "blender_bvh_overlap": lambda: blender.time("intersections"),
                    "trimesh_watertight_winding": lambda: peers.trimesh_time_watertight(v, f),
                    "open3d_nm_edges_vertices": lambda: peers.open3d_time_manifold(v, f),
                    "pymeshlab_self_intersection": lambda: peers.pymeshlab_time_self_intersection(v, f),
                    "pymeshlab_topology": lambda: peers.pymeshlab_time_topology(v, f),
                }
                if len(f) <= OPEN3D_SELF_INTERSECTION_MAX_FACES:
                    tools["open3d_self_intersection"] = lambda: peers.open3d_time_self_intersection(v, f)
                samples = {k: [] for k in tools}
                ours_runs = []
                for _ in range(args.repeats):
                    ours_runs.append(run_ours(path))
                    for key, fn in tools.items():
                        samples[key].append(fn())
                med = {k: statistics.median(s) for k, s in samples.items()}
                if len(f) > OPEN3D_SELF_INTERSECTION_MAX_FACES:
                    med["open3d_self_intersection"] = "skipped: all-pairs, >60 s"
                for key in ("process_wall_s", "read_s", "suite_s", "process_minus_read_s",
                            "self_intersection_s"):
                    vals = [r[key] for r in ours_runs if r[key] is not None]
                    med[f"ours_{key}"] = statistics.median(vals) if vals else None
                med["ours_max_rss_bytes"] = max(r["max_rss_bytes"] for r in ours_runs)
                med["ours_timings_ms_median"] = {
                    k: statistics.median(r["timings_ms"][k] for r in ours_runs)
                    for k in ours_runs[0]["timings_ms"]}
                row = {"mesh": name, "faces": int(len(f)), "vertices": int(len(v)),
                       "samples": samples, **med}
                results.append(row)
                print(f"{name}: ours suite {fmt(med['ours_suite_s'])} s, "
                      f"SI {fmt(med['ours_self_intersection_s'])} s, "
                      f"BVH {fmt(med['blender_bvh_overlap'])} s, "
                      f"({time.perf_counter() - started:.0f} s so far)", file=sys.stderr)
    finally:
        blender.close()

    info["load_after"] = os.getloadavg()
    info["wall_s"] = time.perf_counter() - started
    from importlib.metadata import version
    import open3d
    import trimesh
    info["versions"] = {"trimesh": trimesh.__version__, "open3d": open3d.__version__,
                        "pymeshlab": version("pymeshlab"), "bpy": blender.version}
    args.json_out.parent.mkdir(parents=True, exist_ok=True)
    args.json_out.write_text(json.dumps({"machine": info, "results": results}, indent=1))
    print(markdown(info, results, args.repeats))


def markdown(info, results, repeats):
    v = info["versions"]
    lines = [
        f"Machine: {info['cpu']}, {info['nproc']} cores, {info['memory_gib']} GiB; "
        f"{info['date_utc']}; load average before/after {info['load_before'][0]:.2f}/"
        f"{info['load_after'][0]:.2f}; medians of {repeats} interleaved runs; whole run "
        f"{info['wall_s']:.0f} s. trimesh {v['trimesh']}, Open3D {v['open3d']}, PyMeshLab "
        f"{v['pymeshlab']}, bpy {v['bpy']}.",
        "",
        "Seconds (median). Ours: suite = the sum of `meshflow check --json`'s timings_ms "
        "(every check, file read excluded); process = the wall time of the whole "
        "`meshflow check --json` process minus its file read if timings_ms reports one "
        "(else including it); SI = self-intersection alone (BVH build + pair tests).",
        "",
        "| mesh | faces | ours suite | ours process | ours SI | Blender Solid | Blender BVHTree.overlap | "
        "trimesh watertight+winding | Open3D NM edges+verts | Open3D SI | PyMeshLab SI | "
        "PyMeshLab topology |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append("| " + " | ".join([
            r["mesh"], str(r["faces"]), fmt(r["ours_suite_s"]), fmt(r["ours_process_minus_read_s"]),
            fmt(r["ours_self_intersection_s"]),
            fmt(r["blender_solid"]), fmt(r["blender_bvh_overlap"]),
            fmt(r["trimesh_watertight_winding"]), fmt(r["open3d_nm_edges_vertices"]),
            fmt(r["open3d_self_intersection"]), fmt(r["pymeshlab_self_intersection"]),
            fmt(r["pymeshlab_topology"])]) + " |")
    lines += [
        "",
        "Ratios (peer time / our time; > 1 means we are faster) and our memory. "
        "Goals: suite <= 1.0 s at 1.3M faces, SI >= 10x faster than BVHTree.overlap, "
        "<= 200 B per face.",
        "",
        "| mesh | BVH.overlap / ours SI | PyMeshLab SI / ours SI | Open3D SI / ours SI | "
        "Blender Solid / ours suite | trimesh / ours suite | ours peak RSS | B per face | "
        "read (s) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        si = r["ours_self_intersection_s"]
        suite = r["ours_suite_s"]

        def ratio(x, base):
            return "—" if not isinstance(x, float) or not base else f"{x / base:.3g}x"
        lines.append("| " + " | ".join([
            r["mesh"], ratio(r["blender_bvh_overlap"], si),
            ratio(r["pymeshlab_self_intersection"], si),
            ratio(r["open3d_self_intersection"], si),
            ratio(r["blender_solid"], suite), ratio(r["trimesh_watertight_winding"], suite),
            f"{r['ours_max_rss_bytes'] / 2 ** 20:.0f} MiB",
            f"{r['ours_max_rss_bytes'] / r['faces']:.0f}", fmt(r["ours_read_s"])]) + " |")
    biggest = max(results, key=lambda r: r["faces"])
    t = biggest["ours_timings_ms_median"]
    lines += ["", f"Our timings_ms on {biggest['mesh']} (median ms per check, largest first):", "",
              "| check | ms |", "|---|---:|"]
    for key in sorted(t, key=t.get, reverse=True):
        lines.append(f"| {key} | {t[key]:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
