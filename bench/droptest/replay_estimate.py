"""The drop test's estimate before a run, replayed on measured runs: no Blender.

    python bench/droptest/replay_estimate.py RUNS.jsonl [RUNS.jsonl ...]

Each file holds the JSON lines of one `bench_cost.py` process, in the order it ran them
(each line carries its frames' wall and CPU seconds and the process's warm-up). For each file
a fresh `cost.Calibration` (the add-on's own code, loaded from the source tree) takes the
warm-up, then for every run in turn gives the estimate the operator would have shown before
it, and takes the run. Two models side by side: the figure in CPU seconds divided by the
latest share of the CPU (the current model), and the figure in wall seconds (the model before
it: every record in wall seconds). Ratios are estimate over the measured wall seconds per
frame of the run; the goal is 0.7-1.3.
"""
import importlib.util
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("cost", os.path.join(HERE, "..", "..", "addon", "droptest", "cost.py"))
cost = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cost)


def replay(path):
    rows = [json.loads(line) for line in open(path, encoding="utf-8") if line.strip()]
    cpu_model, wall_model = cost.Calibration(), cost.Calibration()
    warm = rows[0]["warm_up"]
    for model, cpu in ((cpu_model, warm["frame_cpu_seconds"]), (wall_model, None)):
        model.record(warm["vertices"], warm["frame_seconds"], True, cpu)
    out = []
    for row in rows:
        frames = row["frame_seconds"]
        measured = sum(frames) / len(frames)
        estimates = [model.seconds_per_frame(row["vertices"], True) for model in (cpu_model, wall_model)]
        share = sum(row["frame_cpu_seconds"][1:]) / sum(frames[1:])
        out.append((os.path.basename(path), row["body"], row["vertices"], len(frames), estimates[0], estimates[1],
                    measured, share, cpu_model.share))
        cpu_model.record(row["vertices"], frames, True, row["frame_cpu_seconds"])
        wall_model.record(row["vertices"], frames, True)
    return out


def main():
    print("| runs | body | vertices | frames | estimate, CPU figure / share (s/frame) | estimate, wall figure | measured | "
          "CPU model / measured | wall model / measured | share during / share estimated with |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for path in sys.argv[1:]:
        for name, body, vertices, frames, cpu_est, wall_est, measured, share, used in replay(path):
            print(f"| {name} | {body} | {vertices} | {frames} | {cpu_est:.3g} | {wall_est:.3g} | {measured:.3g} | "
                  f"**{cpu_est / measured:.2f}** | {wall_est / measured:.2f} | {share:.2f} / {used:.2f} |")


if __name__ == "__main__":
    main()
