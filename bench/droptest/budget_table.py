"""The budget drops as a Markdown table: no Blender.

    python bench/droptest/budget_table.py RUNS.jsonl [RUNS.jsonl ...]

Each file holds the JSON lines `tests/test_droptest_budgets.py` writes with MESHFLOW_BUDGET_LOG
or `solver_experiment.py` writes with --out (one per drop). One row per drop, in the order given: the verdict and what decided it, the
landing and settling frames, the volume, and the solver's CPU seconds per frame (frame 1, the
point cache's start frame, left out) with the share of the CPU it had.
"""
import json
import sys


def main():
    print("| body | budget | vertices | frames | self collision | result | contact | settled from | min / final volume | "
          "max penetration | CPU s / frame | CPU share | wall (s) | UTC | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for path in sys.argv[1:]:
        for line in open(path, encoding="utf-8"):
            if not line.strip():
                continue
            r = json.loads(line)
            # solver_experiment.py's names for the same fields.
            for name, alias in (("contact_frame", "contact"), ("settle_frame", "settle"),
                                ("min_volume_ratio", "min_volume"), ("final_volume_ratio", "final_volume")):
                r.setdefault(name, r.get(alias))
            r.setdefault("self_collision", False)
            cpu = r["frame_cpu_seconds"][1:]
            wall = r["frame_seconds"][1:]
            if r["status"] == "PASS":
                result = "PASS"
            elif r["status"] == "INCONCLUSIVE":
                result = "INCONCLUSIVE: " + ("no floor contact" if r["contact_frame"] is None else
                                             f"not settled by frame {r['frames']}")
            else:
                result = f"{r['status']}: {', '.join(r['failed']) or r['reason']}"
            final = r.get("final_volume_ratio")
            print(f"| {r['body']} | {r['budget']:,} | {r['vertices']:,} | {r['frames']} | {'on' if r['self_collision'] else 'off'} | "
                  f"**{result}** | {r['contact_frame']} | {r['settle_frame'] if r['settle_frame'] is not None else '-'} | "
                  f"{r['min_volume_ratio']:.2f} / {final if final is not None else float('nan'):.2f} | {r['max_penetration'] if r['max_penetration'] is not None else float('nan'):.3f} | {sum(cpu) / len(cpu):.3g} | "
                  f"{sum(cpu) / sum(wall):.2f} | {r['wall_s']:.0f} | {r['utc'][11:]} | {r['load']:.0f} |")


if __name__ == "__main__":
    main()
