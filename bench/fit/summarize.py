"""Medians per backend and thread count of the fit_step / tools/parity/torch_fit_step.py JSON lines
(bench/fit/run.sh). The first step of each round is left out (it pays the first-touch of
fresh buffers, and PyTorch's first-call set-up)."""
import json
import statistics
import sys
from collections import defaultdict

rows = [json.loads(line) for line in open(sys.argv[1]) if line.startswith("{")]
checks = [r for r in rows if "check" in r]
steps = [r for r in rows if "check" not in r]
groups = defaultdict(list)
for r in steps:
    if r["step"] > 0:
        groups[(r["threads"], r["backend"])].append(r)
phases = ["forward", "sampling", "chamfer", "backward", "adam", "total"]
# CPU seconds per step (process, all threads), where the lines have them.
if all("cpu" in r for r in steps):
    phases.append("cpu")
print("| threads | backend | steps | " + " | ".join(f"{p} (ms)" for p in phases) + " |")
print("|---|---|---:|" + "---:|" * len(phases))
order = {"autograd": 0, "engine-portable": 1, "engine": 2, "pytorch": 3}
medians = {}
for (threads, backend), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 9))):
    m = {p: statistics.median(r[p] for r in rs) * 1e3 for p in phases}
    m["dynamics"] = statistics.median((r["forward"] + r["backward"]) for r in rs) * 1e3
    medians[(threads, backend)] = m
    print(f"| {threads} | {backend} | {len(rs)} | " + " | ".join(f"{m[p]:.1f}" for p in phases) + " |")
print()


def same_round_ratios(threads, slow, fast, key="total"):
    """Ratio of the medians of each round (slow / fast), then their median."""
    ratios = []
    for rnd in sorted({r["round"] for r in steps}):
        pick = lambda b: [r[key] if key != "dynamics" else r["forward"] + r["backward"]
                          for r in steps if r["threads"] == threads and r["backend"] == b and r["round"] == rnd and r["step"] > 0]
        s, f = pick(slow), pick(fast)
        if s and f:
            ratios.append(statistics.median(s) / statistics.median(f))
    return ratios


for threads in sorted({t for t, _ in groups}):
    for slow in ["autograd", "engine-portable", "pytorch"]:
        if (threads, slow) in medians and (threads, "engine") in medians:
            a, e = medians[(threads, slow)]["total"], medians[(threads, "engine")]["total"]
            rr = same_round_ratios(threads, slow, "engine")
            line = (f"threads {threads}: engine step {a / e:.2f}x faster than {slow} ({a:.0f} -> {e:.0f} ms); "
                    f"per-round ratios {[round(x, 2) for x in rr]}")
            if slow == "pytorch":
                d = same_round_ratios(threads, slow, "engine", "dynamics")
                line += f"; forward + backward only {[round(x, 2) for x in d]}"
            if "cpu" in phases:
                c = same_round_ratios(threads, slow, "engine", "cpu")
                line += f"; CPU time per step {[round(x, 2) for x in c]}"
            print(line)
# Same draws: the losses of the candle and engine backends agree step by step.
by = defaultdict(dict)
for r in steps:
    by[(r["threads"], r["round"], r["step"])][r["backend"]] = r["loss"]
for other in ["engine", "engine-portable"]:
    diffs = [abs(v[other] - v["autograd"]) / v["autograd"] for v in by.values() if other in v and "autograd" in v]
    if diffs:
        print(f"loss agreement {other} vs autograd: max relative difference {max(diffs):.2e} over {len(diffs)} steps")
first = [v for k, v in by.items() if k[2] == 0 and "pytorch" in v and "engine" in v]
if first:
    print(f"step-0 loss: engine {first[0]['engine']:.6f}, pytorch {first[0]['pytorch']:.6f} (different surface draws)")
if checks:
    worst = max(c["max_abs_diff_vs_engine"] for c in checks)
    print(f"PyTorch flow vs engine (M_p0 of the first forward): max abs difference {worst:.1e} "
          f"(magnitude {checks[0]['magnitude']:.2f}), torch {checks[0]['torch']}")
