"""Summarise bench/train/speed.sh output: per (size, variant) the median on-CPU time per
step over every timed step of every round, samples per CPU-second (per core), the ratio to
the trainer's candle-autograd RK4 x 2 step (overall medians and per round), the GFLOP/s
sustained over a whole sample (FLOPs counted by bench/fit/roofline.py for that scheme) and
its fraction of the FMA peak, and for the engine loop the phases of a step.

    python3 bench/train/summarize.py RESULTS.jsonl [--peak bench/fit/results/fma-peak-*.jsonl]
"""
import argparse
import json
import os
import statistics
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "fit"))
import roofline  # noqa: E402

STAGES = {"rk4": 4, "midpoint": 2, "euler": 1}


def key(line):
    return f"{line['via']}:{line['backend']}:{line['scheme']}:{line['steps_per_solve']}"


def sample_gflop(line):
    s = roofline.SIZES[line["size"]]
    parts = roofline.step_flops(s, line["template_level"], line["input_points"], line["surface_samples"],
                                line["steps_per_solve"], STAGES[line["scheme"]])
    return (sum(parts.values()) + roofline.encoder_flops(s, line["input_points"])) / 1e9


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("results")
    ap.add_argument("--peak", default=None)
    a = ap.parse_args()
    lines = [json.loads(l) for l in open(a.results) if l.strip().startswith("{")]
    lines = [l for l in lines if l.get("mode") == "speed"]
    peak = None
    if a.peak:
        peaks = [json.loads(l) for l in open(a.peak) if l.strip().startswith("{")]
        peak = statistics.median(p["fma_peak_gflops"] for p in peaks)
    base = "trainer:autograd:rk4:2"
    for size in dict.fromkeys(l["size"] for l in lines):
        rows = [l for l in lines if l["size"] == size]
        batch = rows[0]["batch"]
        print(f"## {size} ({rows[0]['parameters']:,} parameters), batch {batch}, {rows[0]['threads']} thread\n")
        print("| variant | steps | CPU ms / step (median) | samples / CPU-s | × autograd RK4 × 2 (medians) | per round | GFLOP / sample | GFLOP/s sustained | of FMA peak |")
        print("|---|---:|---:|---:|---:|---|---:|---:|---:|")
        by_round = {}
        for l in rows:
            by_round.setdefault(l["round"], {})[key(l)] = statistics.median(l["cpu_ms"])
        medians = {}
        for k in dict.fromkeys(key(l) for l in rows):
            cpu = [c for l in rows if key(l) == k for c in l["cpu_ms"]]
            medians[k] = statistics.median(cpu)
        for k, med in medians.items():
            l = next(x for x in rows if key(x) == k)
            cpu = [c for x in rows if key(x) == k for c in x["cpu_ms"]]
            rate = batch / (med / 1e3)
            ratio = medians[base] / med if base in medians else float("nan")
            per_round = [r[base] / r[k] for r in by_round.values() if base in r and k in r]
            g = sample_gflop(l)
            sustained = g * rate
            frac = f"{100 * sustained / peak:.0f}%" if peak else ""
            print(f"| {k} | {len(cpu)} | {med:.0f} | {rate:.2f} | {ratio:.2f} | {', '.join(f'{x:.2f}' for x in per_round)} | "
                  f"{g:.2f} | {sustained:.1f} | {frac} |")
        print()
        phased = [l for l in rows if l.get("phases")]
        for k in dict.fromkeys(key(l) for l in phased):
            # Phases are timed on the wall clock; scaled by each step's on-CPU / wall ratio
            # (1 thread, so a loaded machine stretches every phase alike).
            ph = [{n: v * c / w for n, v in p.items()}
                  for l in phased if key(l) == k for p, c, w in zip(l["phases"], l["cpu_ms"], l["wall_ms"])]
            names = list(ph[0])
            med = {n: statistics.median(p[n] for p in ph) / batch for n in names}
            total = sum(med.values())
            print(f"- {k} phases (on-CPU ms per sample, medians of {len(ph)} steps; sum {total:.1f}): "
                  + ", ".join(f"{n[:-3]} {v:.1f} ({100 * v / total:.0f}%)" for n, v in med.items()))
        print()
        loads = [l["load_before"].split()[0] for l in rows] + [l["load_after"].split()[0] for l in rows]
        print(f"load average (1 min) over the runs: {min(map(float, loads)):.1f}–{max(map(float, loads)):.1f}\n")


if __name__ == "__main__":
    main()
