"""How good the drop test's time estimate is: estimated seconds per frame (shown before the
run, from this machine's calibration) against the measured seconds per frame of that run.

    .venv/bin/python bench/droptest/bench_estimate.py [--frames 48] [--levels 2 3 3 4] [--out FILE]

Runs the add-on's drop test (the `droptest` package loaded from the source tree, as
bench_droptest.py does) on icospheres in the order given, self collision on (the paper's
setup). The first run of a process estimates from the solver warm-up (a 162-vertex sphere
dropped through its landing, `DropTest.warm_up`); every later one from the previous run's
measured figure on this machine (what an artist's second drop test sees). Goal: the estimate within +-30% of the measured time per frame.
"""
import argparse
import os
import platform
import sys
import time

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_droptest import load_droptest, sphere  # noqa: E402


def cpu_name():
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--levels", type=int, nargs="+", default=[2, 3, 3, 4])
    parser.add_argument("--out")
    args = parser.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else [])
    droptest = load_droptest()
    from droptest import cost

    rows = []
    for level in args.levels:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        source = sphere(level)
        test = droptest.DropTest(bpy.context, source, droptest.DropTestSettings(frame_count=args.frames))
        calibrated = cost.CALIBRATION.measured[True]
        test.setup()
        estimated = test.estimate_before_s / args.frames
        start = time.perf_counter()
        test.run()
        wall = time.perf_counter() - start
        report = test.finish()
        measured = report["cost"]["measured_s_per_frame"]
        test.discard()
        rows.append((level, test_vertices(level), "previous run" if calibrated else "warm-up",
                     estimated, measured, estimated / measured, wall, os.getloadavg()[0]))
        print(rows[-1], file=sys.stderr, flush=True)

    lines = [f"`bench/droptest/bench_estimate.py --frames {args.frames} --levels {' '.join(map(str, args.levels))}`; "
             f"bpy {bpy.app.version_string}, {cpu_name()}, {os.cpu_count()} cores shared with other jobs, "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, self collision on.", "",
             "| icosphere | vertices | estimated from | estimated s/frame | measured s/frame | estimate / measured | wall (s) | load avg |",
             "|---|---|---|---|---|---|---|---|"]
    for level, vertices, source, estimated, measured, ratio, wall, load in rows:
        lines.append(f"| level {level} | {vertices} | {source} | {estimated:.3f} | {measured:.3f} | **{ratio:.2f}** | "
                     f"{wall:.1f} | {load:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as out:
            out.write(text)


def test_vertices(level):
    return 10 * 4 ** level + 2


if __name__ == "__main__":
    main()
