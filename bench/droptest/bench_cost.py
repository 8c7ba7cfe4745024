"""Where the drop test's solver time goes as the body grows: each frame's wall and CPU
seconds, for bodies of several sizes dropped in one Blender process (the drop test's default
settings: self collision off; --self-collision turns it on).

    .venv/bin/python bench/droptest/bench_cost.py [--frames 26] [--bodies ico:2 ico:3 uv:1000 uv:2000] [--out FILE.jsonl]

Bodies: `ico:L` an icosphere of level L (10 * 4**L + 2 vertices, dropped as it is), `uv:B`
Blender's 32 x 16 UV sphere at vertex budget B (the budget path's remesh), `vase:B` the
default reconstruction of the shipped vase scan and `vase_gt:B` its reference mesh at budget B
(these need meshflow_native on the path). Each frame is printed to stderr as it is solved. The `droptest`
package is loaded from the source tree (bench_droptest.py); the native module, when it is on
the path, does the pre-check. One JSON line per body: vertices, the estimate before the run,
the frames' wall and CPU seconds (CPU: every thread of this process, so a shared machine's
load moves the wall seconds, not these), and the warm-up's frames that the estimate came from.
"""
import argparse
import json
import os
import sys
import time

import bpy
import bmesh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_droptest import emit_row, load_droptest, sphere  # noqa: E402
from bench_estimate import cpu_name  # noqa: E402


def uv_sphere():
    mesh = bpy.data.meshes.new("uv")
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=1.0)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("uv", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                       "blend-scenes", "samples")


def mesh_object(name, vertices, faces):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices.astype(float).tolist(), [], faces.astype(int).tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def vase():
    """The default reconstruction of the shipped vase scan (meshflow_native.reconstruct with
    the Reconstruct operator's defaults: 5,000 faces, topology auto)."""
    import meshflow_native

    points = meshflow_native.read_points(os.path.join(SAMPLES, "vase.ply"))
    out = meshflow_native.reconstruct(points, faces=5000, topology="auto")
    return mesh_object("vase", out["vertices"], out["faces"])


def vase_gt():
    assert bpy.ops.wm.obj_import(filepath=os.path.join(SAMPLES, "vase_gt.obj")) == {"FINISHED"}
    obj = bpy.context.selected_objects[0]
    bpy.context.view_layer.objects.active = obj
    return obj


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=26)
    parser.add_argument("--bodies", nargs="+", default=["ico:2", "ico:3", "uv:1000", "uv:2000"])
    parser.add_argument("--out")
    parser.add_argument("--self-collision", action="store_true")
    args = parser.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else [])
    droptest = load_droptest()
    from droptest import cost

    for spec in args.bodies:
        kind, size = spec.split(":")
        bpy.ops.wm.read_factory_settings(use_empty=True)
        if kind == "ico":
            source, resolution = sphere(int(size)), droptest.Resolution()
        else:
            source = {"uv": uv_sphere, "vase": vase, "vase_gt": vase_gt}[kind]()
            resolution = droptest.Resolution(mode="VERTEX_BUDGET", vertex_budget=int(size))
        settings = droptest.DropTestSettings(frame_count=args.frames, resolution=resolution,
                                             material=droptest.SoftBodyMaterial(use_self_collision=args.self_collision))
        test = droptest.DropTest(bpy.context, source, settings)
        load_before = os.getloadavg()[0]
        test.setup()
        print(f"{spec}: {test.vertex_count} vertices, {json.dumps(test.bodies[0].resolution)}, "
              f"pre-check {json.dumps(test.bodies[0].precheck)}, estimated {test.estimate_before_s / args.frames:.3g} s/frame",
              file=sys.stderr, flush=True)
        start = time.perf_counter()

        def progress(test):
            print(f"{spec} frame {test.frame}: {test.frame_seconds[-1]:.2f} s, {test.frame_cpu_seconds[-1]:.2f} CPU s, "
                  f"load {os.getloadavg()[0]:.1f}", file=sys.stderr, flush=True)
        test.run(progress)
        wall = time.perf_counter() - start
        report = test.finish()
        test.discard()
        row = {"body": spec, "vertices": report["tested"]["vertex_count"], "frames": args.frames,
               "estimated_before_s_per_frame": report["cost"]["estimated_before_s_per_frame"],
               "measured_s_per_frame": report["cost"]["measured_s_per_frame"],
               "frame_seconds": report["cost"]["frame_seconds"],
               "frame_cpu_seconds": report["cost"]["frame_cpu_seconds"],
               "contact_frame": report["tested"]["summary"]["contact_frame"],
               "status": report["status"], "wall_s": wall,
               "self_collision": args.self_collision,
               "warm_up": cost.CALIBRATION.warm_up.get(args.self_collision),
               "load_before": load_before, "load_after": os.getloadavg()[0],
               "utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "cpu": cpu_name(), "cores": os.cpu_count(),
               "bpy": bpy.app.version_string}
        emit_row(row, args.out)


if __name__ == "__main__":
    main()
