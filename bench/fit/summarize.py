"""Medians per backend and thread count of the fit_step JSON lines (bench/fit/run.sh).
The first step of each round is left out (it pays the first-touch of fresh buffers)."""
import json
import statistics
import sys
from collections import defaultdict

rows = [json.loads(line) for line in open(sys.argv[1]) if line.startswith("{")]
groups = defaultdict(list)
for r in rows:
    if r["step"] > 0:
        groups[(r["threads"], r["backend"])].append(r)
phases = ["forward", "sampling", "chamfer", "backward", "adam", "total"]
print("| threads | backend | steps | " + " | ".join(f"{p} (ms)" for p in phases) + " |")
print("|---|---|---:|" + "---:|" * len(phases))
medians = {}
for (threads, backend), rs in sorted(groups.items()):
    m = {p: statistics.median(r[p] for r in rs) * 1e3 for p in phases}
    medians[(threads, backend)] = m["total"]
    print(f"| {threads} | {backend} | {len(rs)} | " + " | ".join(f"{m[p]:.1f}" for p in phases) + " |")
for threads in sorted({t for t, _ in groups}):
    a, e = medians.get((threads, "autograd")), medians.get((threads, "engine"))
    if a and e:
        print(f"threads {threads}: engine step {a / e:.2f}x faster than autograd ({a:.0f} -> {e:.0f} ms)")
# Same draws: the losses of the two backends agree step by step.
by = defaultdict(dict)
for r in rows:
    by[(r["threads"], r["round"], r["step"])][r["backend"]] = r["loss"]
diffs = [abs(v["engine"] - v["autograd"]) / v["autograd"] for v in by.values() if len(v) == 2]
if diffs:
    print(f"loss agreement engine vs autograd: max relative difference {max(diffs):.2e} over {len(diffs)} steps")
