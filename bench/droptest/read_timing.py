"""The first read of a soft body's evaluated vertices after frame_set, in wall and CPU seconds,
for icospheres of 162 and 642 vertices (the drop test's settings, 30 frames): where the drop
test's "read" overhead goes. No native module needed.

    .venv/bin/python bench/droptest/read_timing.py
"""
import sys, time, numpy as np, bpy, bmesh
import os
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_droptest import load_droptest, sphere
droptest = load_droptest()
for level in (2, 3):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    src = sphere(level)
    t = droptest.DropTest(bpy.context, src, droptest.DropTestSettings(frame_count=30))
    t.setup()
    body = t.bodies[0]
    reads, reads_cpu, second = [], [], []
    for f in range(1, 31):
        t.scene.frame_set(f)
        dg = bpy.context.evaluated_depsgraph_get()
        a, ac = time.perf_counter(), time.process_time()
        body.read_world_positions(dg)
        b, bc = time.perf_counter(), time.process_time()
        body.read_world_positions(dg)
        c = time.perf_counter()
        reads.append(b - a); reads_cpu.append(bc - ac); second.append(c - b)
    print(level, len(body.obj.data.vertices), "read ms median %.3f max %.3f, cpu median %.3f; second read median %.3f" % (
        1e3*np.median(reads), 1e3*max(reads), 1e3*np.median(reads_cpu), 1e3*np.median(second)), flush=True)
    t.discard()
