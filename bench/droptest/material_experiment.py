"""One 48-frame drop of a vase budget body with one soft-body setting changed from the drop
test's defaults, to see what holds a thin wall (its committed rows were taken when the defaults
were self collision off and 1 kg per point; the drop test now spreads a body mass over the
points, so `default` drops today's body and `constmass` overrides it):

    PYTHONPATH=<meshflow_native> .venv/bin/python bench/droptest/material_experiment.py -- vase 2000 MODE

MODE: `default`; `constmass` (point mass 1000 / vertices, so every budget body weighs as much
as a 1,000-vertex one); `ballR` (self collision with collision_type MANUAL, ball size R metres
on the 2 m body, e.g. ball0.004). Appends one JSON line to
results/material-experiments-20261222.jsonl (the volume series included).
"""
import os, statistics, sys, time
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import bpy
from bench_droptest import emit_row, load_droptest
from bench_cost import vase, vase_gt
args = sys.argv[sys.argv.index("--") + 1:]
kind, budget, mode = args[0], int(args[1]), args[2]
droptest = load_droptest()
bpy.ops.wm.read_factory_settings(use_empty=True)
source = {"vase": vase, "vase_gt": vase_gt}[kind]()
res = droptest.Resolution(mode="VERTEX_BUDGET", vertex_budget=budget)
mat = droptest.SoftBodyMaterial(use_self_collision=False)
settings = droptest.DropTestSettings(frame_count=48, resolution=res, material=mat)
test = droptest.DropTest(bpy.context, source, settings)
test.setup()
v = test.vertex_count
body = test.bodies[0].obj
if mode == "constmass":
    body.soft_body.mass = 1000.0 / v
elif mode.startswith("ball"):
    body.soft_body.use_self_collision = True
    body.soft_body.collision_type = "MANUAL"
    body.soft_body.ball_size = float(mode[4:])
t0 = time.perf_counter()
test.run(lambda t: print(f"frame {t.frame} {t.frame_seconds[-1]:.2f}s {t.frame_cpu_seconds[-1]:.2f}cpu", file=sys.stderr, flush=True))
report = test.finish()
s = report["tested"]["summary"]
row = dict(kind=kind, budget=budget, mode=mode, vertices=v, mass=body.soft_body.mass, status=report["status"],
           reason=report["reason"], failed=report["tested"]["verdict"]["failed"],
           min_volume=s["min_volume_ratio"], final_volume=s["final_volume_ratio"], min_squash=s["min_squash_ratio"],
           contact=s["contact_frame"], settle=s["settle_frame"], wall=time.perf_counter() - t0,
           cpu_per_frame=statistics.mean(report["cost"]["frame_cpu_seconds"][1:]), load=os.getloadavg()[0],
           utc=time.strftime("%Y-%m-%d %H:%M", time.gmtime()), volume=report["tested"]["series"]["volume_ratio"])
emit_row(row, os.path.join(HERE, "results", "material-experiments-20261222.jsonl"), prefix="ROW ")
