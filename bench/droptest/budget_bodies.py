"""The bodies the drop test's budget path builds, without dropping them: for each body and
vertex budget, the method used, vertices, separate pieces (of the voxel remesh and of the
body dropped), the native checker's verdict and the shortest edge over the median.

    PYTHONPATH=<folder with meshflow_native> .venv/bin/python bench/droptest/budget_bodies.py \
        [--bodies uv vase vase_gt] [--budgets 400 1000 2000 5000 10000] [--out FILE.jsonl]

Bodies as in bench_cost.py: Blender's 32 x 16 UV sphere, the default reconstruction of the
shipped vase scan, its reference mesh. The bodies are built by `DropTest.setup` (the scene
functions the operator calls), so this measures exactly what a drop would simulate.
"""
import argparse
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_cost import uv_sphere, vase, vase_gt  # noqa: E402
from bench_droptest import emit_row, load_droptest  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--bodies", nargs="+", default=["uv", "vase", "vase_gt"])
    parser.add_argument("--budgets", type=int, nargs="+", default=[400, 1000, 2000, 5000, 10000])
    parser.add_argument("--out")
    args = parser.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else [])
    droptest = load_droptest()
    for name in args.bodies:
        for budget in args.budgets:
            bpy.ops.wm.read_factory_settings(use_empty=True)
            source = {"uv": uv_sphere, "vase": vase, "vase_gt": vase_gt}[name]()
            settings = droptest.DropTestSettings(
                frame_count=2, resolution=droptest.Resolution(mode="VERTEX_BUDGET", vertex_budget=budget))
            test = droptest.DropTest(bpy.context, source, settings)
            start = time.perf_counter()
            test.setup()
            seconds = time.perf_counter() - start - test.timing.get("warm_up_s", 0.0)
            body = test.bodies[0]
            resolution, check = body.resolution, body.precheck
            row = {"body": name, "budget": budget, "method": resolution["method"], "vertices": body.vertex_count,
                   "voxel_pieces": resolution.get("voxel_shells"), "pieces": resolution.get("shells", resolution.get("voxel_shells")),
                   "soft_body_ready": check.get("soft_body_ready"), "self_intersecting_faces": check.get("self_intersecting_faces"),
                   "checker_shells": check.get("shells"), "reasons": check.get("reasons"),
                   "shortest_edge_over_median": check.get("shortest_edge_over_median"),
                   "surface_remesh_notes": len(resolution.get("notes", [])), "setup_s": seconds,
                   "load": os.getloadavg()[0], "utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
            test.discard()
            emit_row(row, args.out)


if __name__ == "__main__":
    main()
