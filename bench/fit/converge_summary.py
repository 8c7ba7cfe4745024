"""Summary of fit_converge JSON lines (bench/fit/converge.sh): per variant, over the clouds
that it and the reference variant (`plain`, or `--reference NAME`) both finished, the median and mean ratio of the certified
output's Chamfer to plain's, how often it beat plain, and the medians of the rest."""
import collections
import json
import statistics as st
import sys

args = sys.argv[1:]
reference = "plain"
if "--reference" in args:
    i = args.index("--reference")
    reference = args[i + 1]
    del args[i:i + 2]
rows = [json.loads(line) for path in args for line in open(path)]
by = collections.defaultdict(dict)
for r in rows:
    by[r["cloud"].split("/")[-1]][r["variant"]] = r
variants = list(dict.fromkeys(r["variant"] for r in rows))
print(f"| variant | clouds | Chamfer / {reference} (median) | (mean) | beats {reference} | Chamfer ×10³ (median) | steps where the loss rose (median share) | certified | faces < 10° % (mean) | fit seconds (median) |")
print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
for v in variants:
    done = [d for d in by.values() if v in d and reference in d]
    if not done:
        continue
    ratios = [d[v]["chamfer_after"] / d[reference]["chamfer_after"] for d in done]
    wins = sum(d[v]["chamfer_after"] < d[reference]["chamfer_after"] for d in done)
    mine = [d[v] for d in done]
    climbs = [r["climbs"] / max(1, r["iterations"] - 1) for r in mine]
    print(f"| {v} | {len(done)} | {st.median(ratios):.3f} | {st.mean(ratios):.3f} | {wins}/{len(done)} | "
          f"{st.median(r['chamfer_after'] for r in mine) * 1e3:.2f} | {st.median(climbs):.2f} | "
          f"{sum(r['certified'] for r in mine)}/{len(mine)} | {st.mean(r['faces_under_10'] for r in mine):.2f} | {st.median(r['seconds'] for r in mine):.2f} |")
