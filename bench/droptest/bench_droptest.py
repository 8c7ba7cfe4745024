"""The drop test's own overhead, outside Blender's soft-body solver, against the bake time.

    .venv/bin/python bench/droptest/bench_droptest.py [--runs 3] [--levels 2 3] [--out RESULTS.md]

For each icosphere size it runs the add-on's drop test (the same `droptest` package the
operator calls, loaded from the source tree) and splits its wall time into
  solver   - `scene.frame_set` + depsgraph evaluation: Blender's own soft-body work
  overhead - scene setup (copy, floor, soft body, native pre-check), per-frame reading of
             the evaluated vertices, per-frame measurements, the report, and writing the
             JSON and the PNG plot.
Separately it times a plain `bpy.ops.ptcache.bake` of the same scene (no reading, no
measuring), the cost an artist pays anyway. Goal: overhead <= 5% of the bake. Medians of
`--runs` runs.
"""
import argparse
import importlib.util
import json
import os
import statistics
import sys
import tempfile
import time

import bpy
import bmesh

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def load_droptest():
    folder = os.path.join(REPO, "addon", "droptest")
    spec = importlib.util.spec_from_file_location("droptest", os.path.join(folder, "__init__.py"),
                                                  submodule_search_locations=[folder])
    module = importlib.util.module_from_spec(spec)
    sys.modules["droptest"] = module
    spec.loader.exec_module(module)
    return module


def emit_row(row, out_path, prefix=""):
    """One result row as a JSON line: printed (after `prefix`), and appended to `out_path`
    when one is given, so an interrupted series keeps the rows it has."""
    line = json.dumps(row)
    print(prefix + line, flush=True)
    if out_path:
        with open(out_path, "a", encoding="utf-8") as out:
            out.write(line + "\n")


def sphere(level):
    """Icosphere with 10 * 4**level + 2 vertices (bmesh counts subdivisions from 1)."""
    mesh = bpy.data.meshes.new("sphere")
    bm = bmesh.new()
    bmesh.ops.create_icosphere(bm, subdivisions=level + 1, radius=1.0)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("sphere", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def one_drop_test(droptest, level, folder):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    source = sphere(level)
    settings = droptest.DropTestSettings()
    start = time.perf_counter()
    test = droptest.DropTest(bpy.context, source, settings)
    test.setup()
    test.run()
    report = test.finish()
    test.restore()
    write_start = time.perf_counter()
    droptest.write_report(report, os.path.join(folder, f"bench_level{level}.json"))
    end = time.perf_counter()
    timing = report["timing"]
    overhead = timing["setup_s"] + timing["read_s"] + timing["measure_s"] + timing["report_s"] + (end - write_start)
    return {"wall": end - start, "solver": timing["solver_s"], "overhead": overhead,
            "setup": timing["setup_s"], "read": timing["read_s"], "measure": timing["measure_s"],
            "report": timing["report_s"] + (end - write_start), "vertices": report["tested"]["vertex_count"],
            "passed": report["passed"]}


def one_plain_bake(droptest, level):
    """The same scene, baked by Blender alone."""
    from droptest import scene as drop_scene

    bpy.ops.wm.read_factory_settings(use_empty=True)
    source = sphere(level)
    settings = droptest.DropTestSettings()
    context = bpy.context
    mesh = drop_scene.world_mesh_copy(context, source, "bake copy")
    scene = context.scene
    scene.frame_start, scene.frame_end, scene.render.fps = 1, settings.frame_count, settings.fps
    drop_scene.add_floor(scene, settings, "floor")
    body, _, _ = drop_scene.build_body(context, scene, mesh, settings, "bake")
    cache = body.modifiers["Softbody"].point_cache
    start = time.perf_counter()
    with context.temp_override(point_cache=cache):
        bpy.ops.ptcache.bake(bake=True)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--levels", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "RESULTS.md"))
    args = parser.parse_args()
    droptest = load_droptest()
    try:
        import meshflow_native  # noqa: F401  (the pre-check's cost is part of the overhead)
        checker = "native checker included"
    except ImportError:
        checker = "native checker NOT importable here: its pre-check is not in these numbers"
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for level in args.levels:
            runs = [one_drop_test(droptest, level, folder) for _ in range(args.runs)]
            bakes = [one_plain_bake(droptest, level) for _ in range(args.runs)]
            median = {key: statistics.median(run[key] for run in runs) for key in
                      ("wall", "solver", "overhead", "setup", "read", "measure", "report")}
            bake = statistics.median(bakes)
            rows.append((level, runs[0]["vertices"], median, bake))
            print(f"level {level}: {runs[0]['vertices']} vertices, bake {bake:.3f} s, solver {median['solver']:.3f} s, "
                  f"overhead {median['overhead'] * 1000:.1f} ms = {100 * median['overhead'] / bake:.2f}% of bake", flush=True)
    frames = load_droptest().DropTestSettings().frame_count
    lines = [
        "# Drop test overhead vs Blender's soft-body bake",
        "",
        f"`bench/droptest/bench_droptest.py --runs {args.runs}`; bpy {bpy.app.version_string}, "
        f"{os.cpu_count()} CPU cores (shared with other jobs; load average {os.getloadavg()[0]:.1f} at the end), "
        f"{frames} frames, medians of {args.runs} runs; {checker}.",
        "",
        "Overhead = scene setup + per-frame vertex reading + per-frame measurements + report + JSON/PNG writing.",
        "Bake = `bpy.ops.ptcache.bake` of the same scene alone. Solver = `frame_set` inside the drop test.",
        "",
        "| icosphere | vertices | bake (s) | solver in test (s) | overhead (ms) | setup | read | measure | report+write | overhead / bake |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for level, vertices, median, bake in rows:
        lines.append(f"| level {level} | {vertices} | {bake:.3f} | {median['solver']:.3f} | {median['overhead'] * 1000:.1f} | "
                     f"{median['setup'] * 1000:.1f} | {median['read'] * 1000:.1f} | {median['measure'] * 1000:.1f} | "
                     f"{median['report'] * 1000:.1f} | **{100 * median['overhead'] / bake:.2f}%** |")
    lines += [
        "",
        "Goal: overhead <= 5% of the bake time.",
        "",
        "The per-frame part (reading + measuring, a few numpy calls on the vertex array) grows with the",
        "vertex count like the solver does but is ~50x cheaper per vertex; setup and the report are a",
        "fixed ~10-15 ms. So the ratio is worst for the smallest bodies and falls with size.",
    ]
    with open(args.out, "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
