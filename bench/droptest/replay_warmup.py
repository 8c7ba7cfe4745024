"""The estimate from a drop's own first frames, replayed on measured drops: no Blender.

    python bench/droptest/replay_warmup.py RUNS.jsonl [...] [--frames K] [--fit-bodies uv uv_sphere] [--markdown]

The drop test shows its estimate of the time left from the frames it has solved
(cost.running_estimate). Before the body lands those frames are the fall's, which a falling
body's adaptive solver solves with fewer steps than the landing's. So the estimate after the
first K integrated frames past the first S (frames S + 2 to S + K + 1; frame 1 is the point
cache's start frame, not integrated; the first S integrated frames start at rest, where
Blender's auto step, sized by the velocities, is cheap) is their mean CPU seconds per frame times a landing factor, divided by the share of
the CPU in those same frames: wall seconds per frame for the whole drop.

The factor is fitted on the drops of the --fit-bodies only (the median, over those drops, of
the drop's mean CPU seconds per integrated frame over its first K frames' mean) and the
estimate is judged on every other drop: estimate over the measured wall seconds per integrated
frame; the goal is 0.7-1.3. Rows come from tests/test_droptest_budgets.py (MESHFLOW_BUDGET_LOG)
or solver_experiment.py (--out); drops that blew up or ran fewer frames than 2K are skipped.
"""
import argparse
import importlib.util
import json
import os
import statistics

HERE = os.path.dirname(os.path.abspath(__file__))
spec = importlib.util.spec_from_file_location("cost", os.path.join(HERE, "..", "..", "addon", "droptest", "cost.py"))
cost = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cost)


def rows_of(paths):
    for path in paths:
        for line in open(path, encoding="utf-8"):
            if line.strip():
                row = json.loads(line)
                row["_file"] = path.rsplit("/", 1)[-1]
                yield row


def early_and_whole(row, k, skip):
    cpu, wall = row["frame_cpu_seconds"][1:], row["frame_seconds"][1:]
    if len(cpu) < 2 * (k + skip) or row.get("status") is None or row.get("exploded") or "blew up" in row.get("reason", ""):
        return None
    cpu_window, wall_window = cpu[skip:skip + k], wall[skip:skip + k]
    early_cpu, early_wall = sum(cpu_window) / k, sum(wall_window) / k
    return {"early_cpu": early_cpu, "early_share": sum(cpu_window) / sum(wall_window),
            "whole_cpu": sum(cpu) / len(cpu), "whole_wall": sum(wall) / len(wall), "early_wall": early_wall}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--frames", type=int, default=cost.BODY_WARMUP_FRAMES,
                        help="integrated frames measured for the estimate (K; default cost.BODY_WARMUP_FRAMES)")
    parser.add_argument("--skip", type=int, default=cost.BODY_WARMUP_SKIP,
                        help="integrated frames left out before them (default cost.BODY_WARMUP_SKIP)")
    parser.add_argument("--factor", type=float, help="use this landing factor instead of fitting one")
    parser.add_argument("--fit-bodies", nargs="+", default=["uv", "uv_sphere"])
    args = parser.parse_args()
    rows = []
    for row in rows_of(args.runs):
        measured = early_and_whole(row, args.frames, args.skip)
        if measured is not None:
            row.update(measured)
            rows.append(row)
    fit = [r for r in rows if r["body"] in args.fit_bodies]
    if not fit:
        raise SystemExit("no drop of the fit bodies to fit the landing factor on")
    fitted = statistics.median(r["whole_cpu"] / r["early_cpu"] for r in fit)
    factor = args.factor or fitted
    print(f"landing factor used {factor:.3f}; fitted {fitted:.3f}: median of whole / frames-{args.skip + 2}-to-{args.skip + args.frames + 1} CPU seconds per frame over "
          f"{len(fit)} drops of {', '.join(args.fit_bodies)} (range "
          f"{min(r['whole_cpu'] / r['early_cpu'] for r in fit):.2f}-{max(r['whole_cpu'] / r['early_cpu'] for r in fit):.2f})\n")
    print("| file | body | vertices | frames | point mass (kg) | CPU s / frame, first frames | whole drop | estimate (s/frame) | "
          "measured (s/frame) | estimate / measured | CPU estimate / CPU measured | share first frames / whole |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    ratios, cpu_ratios = [], []
    for r in rows:
        estimate = r["early_cpu"] * factor / r["early_share"]
        ratio = estimate / r["whole_wall"]
        fitted = r["body"] in args.fit_bodies
        cpu_ratio = r["early_cpu"] * factor / r["whole_cpu"]
        if not fitted:
            ratios.append(ratio)
            cpu_ratios.append(cpu_ratio)
        mass = r.get("point_mass_kg") or (r.get("solver") or {}).get("mass") or 1.0
        print(f"| {r['_file']} | {r['body']}{' (fit)' if fitted else ''} | {r['vertices']:,} | {len(r['frame_seconds'])} | "
              f"{mass:.3g} | {r['early_cpu']:.3g} | {r['whole_cpu']:.3g} | {estimate:.3g} | {r['whole_wall']:.3g} | "
              f"**{ratio:.2f}** | {cpu_ratio:.2f} | {r['early_share']:.2f} / {r['whole_cpu'] / r['whole_wall']:.2f} |")
    if ratios:
        inside = sum(0.7 <= x <= 1.3 for x in ratios)
        cpu_inside = sum(0.7 <= x <= 1.3 for x in cpu_ratios)
        print(f"\n{inside} of {len(ratios)} drops not fitted on within +-30% of the measured wall time per frame "
              f"(range {min(ratios):.2f}-{max(ratios):.2f}); in CPU seconds {cpu_inside} of {len(cpu_ratios)} "
              f"({min(cpu_ratios):.2f}-{max(cpu_ratios):.2f})")


if __name__ == "__main__":
    main()
