"""The drop test's estimate before a run, replayed on measured runs: no Blender.

    python bench/droptest/replay_estimate.py RUNS.jsonl [RUNS.jsonl ...] [--exponent P] [--markdown]

Each file holds the JSON lines of one Blender process (`bench_cost.py`, or
`tests/test_droptest_budgets.py` with MESHFLOW_BUDGET_LOG), in the order it ran them; each
line carries its frames' wall and CPU seconds, its self-collision setting and the process's
warm-up (bench_cost.py: "warm_up"; the drop test's report: cost.model.warm_up). For each
file a fresh `cost.Calibration` (the add-on's own code, loaded from the source tree) takes
the warm-up, then for every run in turn gives the estimate the operator would have shown
before it, and takes the run. Two models side by side: the figure in CPU seconds divided by
the latest share of the CPU (the add-on's model), and the figure in wall seconds (every
record in wall seconds). Ratios are estimate over the measured wall seconds per frame of the
run; the goal is 0.7-1.3. `--exponent P` replays with vertices^P in place of cost.EXPONENT
for the runs' self-collision setting, to compare growth models on the same runs;
`--warm-up-from FILE:INDEX` starts every file from the first frames of a logged run (the warm-up
a process would have had from that body) instead of its own warm-up.
"""
import argparse
import importlib.util
import json
import math
import os

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("cost", os.path.join(HERE, "..", "..", "addon", "droptest", "cost.py"))
cost = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cost)


def warm_up_of(row):
    model = row.get("model") or {}
    return row.get("warm_up") or model.get("warm_up")


def warm_up_from_run(spec):
    """FILE:INDEX: the first cost.WARMUP_DROP_FRAMES frames of that logged run, as a warm-up."""
    path, index = spec.rsplit(":", 1)
    rows = [json.loads(line) for line in open(path, encoding="utf-8") if line.strip()]
    row = rows[int(index)]
    frames = cost.WARMUP_DROP_FRAMES
    return {"vertices": row["vertices"], "frame_seconds": row["frame_seconds"][:frames],
            "frame_cpu_seconds": row["frame_cpu_seconds"][:frames], "overhead_s": warm_up_of(row).get("overhead_s", 0.0)}


def replay(path, warm_up=None, rows=None):
    rows = rows or [json.loads(line) for line in open(path, encoding="utf-8") if line.strip()]
    # solver_experiment.py's rows name no self-collision setting: their model's exponent does.
    self_collision = bool(rows[0].get("self_collision", (rows[0].get("model") or {}).get("exponent", 2) == 2))
    cpu_model, wall_model = cost.Calibration(), cost.Calibration()
    warm = warm_up or warm_up_of(rows[0])
    if warm is None:
        raise SystemExit(f"{path}: its first run carries no warm-up to start the replay from")
    for model, cpu in ((cpu_model, warm["frame_cpu_seconds"]), (wall_model, None)):
        model.overhead_s = warm.get("overhead_s", 0.0)
        model.record(warm["vertices"], warm["frame_seconds"], self_collision, cpu)
    out = []
    for row in rows:
        frames = row["frame_seconds"]
        measured = sum(frames) / len(frames)
        estimates = [model.seconds_per_frame(row["vertices"], self_collision) for model in (cpu_model, wall_model)]
        share = sum(row["frame_cpu_seconds"][1:]) / sum(frames[1:])
        out.append({"file": os.path.basename(path), "body": row["body"], "budget": row.get("budget"),
                    "vertices": row["vertices"], "frames": len(frames), "cpu_estimate": estimates[0],
                    "wall_estimate": estimates[1], "measured": measured, "share": share, "share_used": cpu_model.share,
                    "cpu_per_frame": sum(row["frame_cpu_seconds"][1:]) / (len(frames) - 1),
                    "logged_estimate": row.get("estimated_s_per_frame"), "load": row.get("load")})
        cpu_model.record(row["vertices"], frames, self_collision, row["frame_cpu_seconds"])
        wall_model.record(row["vertices"], frames, self_collision)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--exponent", type=float, help="replay with vertices^P (default: cost.EXPONENT)")
    parser.add_argument("--warm-up-from", metavar="FILE:INDEX",
                        help="start every file from this logged run's first frames instead of its own warm-up")
    parser.add_argument("--per-row", action="store_true",
                        help="every line is a process of its own (solver_experiment.py): replay each from its own warm-up")
    parser.add_argument("--fit-exponent", nargs="+", metavar="BODY",
                        help="pick the exponent (1.0-2.5 in steps of 0.05) whose estimates for these bodies' drops "
                             "have the least squared log error, and replay every drop with it")
    args = parser.parse_args()
    if args.fit_exponent:
        def error(exponent):
            cost.EXPONENT[True] = cost.EXPONENT[False] = exponent
            total = 0.0
            for path in args.runs:
                lines = [json.loads(line) for line in open(path, encoding="utf-8") if line.strip()]
                lines = [row for row in lines if "blew up" not in row.get("reason", "")]
                for group in ([[row] for row in lines] if args.per_row else [lines]):
                    for r in replay(path, None, group):
                        if r["body"] in args.fit_exponent:
                            total += math.log(r["cpu_estimate"] / r["measured"]) ** 2
            return total
        args.exponent = min((1.0 + 0.05 * i for i in range(31)), key=error)
        print(f"exponent {args.exponent:.2f}, fitted on the drops of {', '.join(args.fit_exponent)}\n")
    warm_up = warm_up_from_run(args.warm_up_from) if args.warm_up_from else None
    if args.exponent is not None:
        cost.EXPONENT[True] = cost.EXPONENT[False] = args.exponent
    print("| runs | body | vertices | frames | CPU s / frame | estimate, CPU figure / share (s/frame) | estimate, wall figure | "
          "measured | CPU model / measured | wall model / measured | share during / share estimated with |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    ratios = []
    for path in args.runs:
        lines = [json.loads(line) for line in open(path, encoding="utf-8") if line.strip()]
        lines = [row for row in lines if "blew up" not in row.get("reason", "")]
        groups = [[row] for row in lines] if args.per_row else [lines]
        for r in (r for group in groups for r in replay(path, warm_up, group)):
            ratios.append(r["cpu_estimate"] / r["measured"])
            print(f"| {r['file']} | {r['body']} | {r['vertices']} | {r['frames']} | {r['cpu_per_frame']:.3g} | "
                  f"{r['cpu_estimate']:.3g} | {r['wall_estimate']:.3g} | {r['measured']:.3g} | "
                  f"**{r['cpu_estimate'] / r['measured']:.2f}** | {r['wall_estimate'] / r['measured']:.2f} | "
                  f"{r['share']:.2f} / {r['share_used']:.2f} |")
    inside = sum(0.7 <= x <= 1.3 for x in ratios)
    print(f"\n{inside} of {len(ratios)} CPU-model estimates within +-30% "
          f"(range {min(ratios):.2f}-{max(ratios):.2f})")


if __name__ == "__main__":
    main()
