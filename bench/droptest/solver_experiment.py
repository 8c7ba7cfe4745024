"""One drop of a body with Blender's soft-body solver settings (or one material setting)
changed from the drop test's, to find out what a fine body's collapse comes from:

    PYTHONPATH=<meshflow_native> .venv/bin/python bench/droptest/solver_experiment.py -- \
        BODY BUDGET [--frames 72] [--error 0.1] [--step-min 10] [--step-max 300] [--no-auto-step] \
        [--mass-per-point KG] [--out FILE.jsonl]

BODY: `uv` (Blender's 32 x 16 UV sphere), `vase` (the default reconstruction of the shipped
vase scan), `vase_gt` (its reference mesh); BUDGET: a vertex budget (the budget path's body)
or 0 (the mesh as it is, Original resolution). Every setting not given stays as the drop test
sets it (settings.py; Blender's own solver defaults: error limit 0.1, 10-300 steps per frame,
auto step on). One JSON line: the settings Blender ran with, the verdict, the volume and
squash series and the CPU seconds per frame.
"""
import argparse
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import bpy  # noqa: E402

from bench_cost import uv_sphere, vase, vase_gt  # noqa: E402
from bench_droptest import emit_row, load_droptest  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("body", choices=["uv", "vase", "vase_gt"])
    parser.add_argument("budget", type=int)
    parser.add_argument("--frames", type=int, default=72)
    parser.add_argument("--error", type=float)
    parser.add_argument("--step-min", type=int)
    parser.add_argument("--step-max", type=int)
    parser.add_argument("--no-auto-step", action="store_true")
    parser.add_argument("--mass-per-point", type=float)
    parser.add_argument("--mass-law", help="H_REF:P: point mass (mean edge / H_REF m)^P kg, at most 1")
    parser.add_argument("--scale-friction", action="store_true",
                        help="air friction times the point mass (the same drag per kg as at 1 kg)")
    parser.add_argument("--label", default="")
    parser.add_argument("--out")
    parser.add_argument("--dump", help="write every frame's vertex positions and the triangles to this .npz")
    args = parser.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else [])
    droptest = load_droptest()
    from droptest import measure
    global VOLUME
    VOLUME = measure.SERIES.index("volume_ratio")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    source = {"uv": uv_sphere, "vase": vase, "vase_gt": vase_gt}[args.body]()
    resolution = (droptest.Resolution(mode="VERTEX_BUDGET", vertex_budget=args.budget) if args.budget
                  else droptest.Resolution())
    solver = {}
    for name, value in (("error_threshold", args.error), ("step_min", args.step_min), ("step_max", args.step_max)):
        if value is not None:
            solver[name] = value
    if args.no_auto_step:
        solver["use_auto_step"] = False
    settings = droptest.DropTestSettings(frame_count=args.frames, resolution=resolution)
    test = droptest.DropTest(bpy.context, source, settings)
    test.setup()
    soft = test.bodies[0].obj.soft_body
    for name, value in solver.items():
        setattr(soft, name, value)
    import numpy as np
    rest = test.bodies[0].rest
    mean_edge = float(np.mean(rest.edge_lengths))
    if args.mass_per_point is not None:
        soft.mass = args.mass_per_point
    if args.mass_law:
        h_ref, power = (float(v) for v in args.mass_law.split(":"))
        soft.mass = min(1.0, (mean_edge / h_ref) ** power)
    if args.scale_friction:
        soft.friction = soft.friction * soft.mass
    ran_with = {name: getattr(soft, name) for name in ("error_threshold", "step_min", "step_max", "use_auto_step",
                                                       "mass", "pull", "push", "bend", "shear", "damping", "friction", "fuzzy", "choke")}
    ran_with["mean_edge_m"] = mean_edge
    frames = []

    def progress(t):
        if args.dump:
            frames.append(t.bodies[0].read_world_positions(bpy.context.evaluated_depsgraph_get()).copy())
        print(f"frame {t.frame} {t.frame_seconds[-1]:.2f} s {t.frame_cpu_seconds[-1]:.2f} CPU s "
                             f"volume {t.bodies[0].measurer.rows[-1][VOLUME]:.3f}",
              file=sys.stderr, flush=True)
    start = time.perf_counter()
    test.run(progress)
    wall = time.perf_counter() - start
    report = test.finish()
    summary = report["tested"]["summary"]
    row = {"body": args.body, "budget": args.budget, "label": args.label, "vertices": test.vertex_count,
           "frames": args.frames, "solver": ran_with, "status": report["status"], "reason": report["reason"],
           "failed": report["tested"]["verdict"]["failed"], "min_volume": summary["min_volume_ratio"],
           "final_volume": summary["final_volume_ratio"], "min_squash": summary["min_squash_ratio"],
           "final_squash": summary["final_squash_ratio"], "contact": summary["contact_frame"],
           "settle": summary["settle_frame"], "max_penetration": summary["max_penetration"],
           "cpu_s_per_frame": statistics.mean(report["cost"]["frame_cpu_seconds"][1:]),
           "frame_cpu_seconds": report["cost"]["frame_cpu_seconds"], "frame_seconds": report["cost"]["frame_seconds"],
           "point_mass_kg": report["tested"].get("point_mass_kg"),
           "estimated_before_s_per_frame": report["cost"]["estimated_before_s_per_frame"],
           "measured_s_per_frame": report["cost"]["measured_s_per_frame"], "model": report["cost"]["model"],
           "cpu_share": report["cost"]["cpu_share"], "precheck": report["tested"]["precheck"],
           "wall_s": wall, "load": os.getloadavg()[0], "utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
           "volume": report["tested"]["series"]["volume_ratio"], "squash": report["tested"]["series"]["squash_ratio"],
           "resolution": {k: v for k, v in report["tested"]["resolution"].items() if k != "notes"}}
    if args.dump:
        import numpy as np
        np.savez_compressed(args.dump, positions=np.array(frames), triangles=test.bodies[0].rest.triangles)
    test.discard()
    emit_row(row, args.out, prefix="ROW ")


if __name__ == "__main__":
    main()
