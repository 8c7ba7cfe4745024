"""End-to-end timing, peak memory and fidelity of the default reconstruction on
2,000,000-point clouds drawn from real meshes of the data set.

For each shape: the original mesh is taken from the data set's source archive (the
Sweet Home 3D furniture libraries the data set was built from), `dense_cloud` draws N
points from its surface (optionally with Gaussian noise), and then, R times each:

- `meshflow reconstruct CLOUD -o OUT.obj --json` (default surface mode) under
  `/usr/bin/time -v`: wall, CPU (user + system), peak resident memory, the reader's own
  time (`read_ms`) and the reconstruction's stage timings;
- `meshflow_native.reconstruct(points)` in a fresh Python process (the points loaded with
  numpy first, timed apart), same measures;
- optionally a second `meshflow` binary (`--baseline`), e.g. a build without thinning.

Fidelity: Chamfer-L2 ×10³ between the output and the *full* input cloud, both scaled into
the unit sphere of the cloud (centre on the mean, divide by the largest distance):
mean squared distance from 100,000 area-uniform samples of the output to the nearest
input point, plus from 100,000 input points (fixed-seed subset) to the nearest output
sample. Needs numpy, scipy and trimesh (the evaluation venv).

python bench/surface/large_clouds.py --meshflow target/release/meshflow \
    --dense-cloud target/release/examples/dense_cloud --pythonpath DIR_WITH_meshflow_native \
    --out /tmp/large --repeat 3
"""
import argparse
import json
import os
import re
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

DATA = Path(os.environ.get("MESHFLOW_DATA", Path(__file__).resolve().parents[2] / ".cache" / "data"))
FURNITURE = "extracted/sh3d/usr/share/sweethome3d/furniture"

# (name, archive, member, noise as a fraction of the radius): the test split's stone
# lantern (genus 7), fork (genus 0, thin tines), vase (genus 0) and rock (genus 0), clean;
# the rock again with the evaluation's noise (sigma = 0.5% of the radius).
SHAPES = [
    ("stonelantern", "BlendSwap-CC-0.sh3f", "blendswap-cc-0/stoneLantern/stoneLantern.obj", 0.0),
    ("fork", "BlendSwap-CC-BY.sh3f", "blendswap-cc-by/fork/fork.obj", 0.0),
    ("vase1", "Scopia.sh3f", "scopia/vase1/vase1.obj", 0.0),
    ("rock3", "BlendSwap-CC-0.sh3f", "blendswap-cc-0/rock3/rock3.obj", 0.0),
    ("rock3-noisy", "BlendSwap-CC-0.sh3f", "blendswap-cc-0/rock3/rock3.obj", 0.005),
]

TIME_FIELDS = {
    "wall": r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (.+)",
    "user": r"User time \(seconds\): ([\d.]+)",
    "sys": r"System time \(seconds\): ([\d.]+)",
    "rss_kb": r"Maximum resident set size \(kbytes\): (\d+)",
}

PY_RUN = """
import json, sys, time
import numpy as np
t = time.perf_counter(); pts = np.load(sys.argv[1]); read = time.perf_counter() - t
import meshflow_native
t = time.perf_counter(); r = meshflow_native.reconstruct(pts); total = time.perf_counter() - t
np.save(sys.argv[2], r["vertices"]); np.save(sys.argv[3], r["faces"])
print(json.dumps({"read_ms": read * 1e3, "call_ms": total * 1e3, "certified": r["certified"],
                  "faces": len(r["faces"]), "surface": r["surface"]}))
"""


def timed(cmd, env=None):
    """Runs cmd under /usr/bin/time -v; its stdout, and wall/cpu/peak-memory."""
    p = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True, env=env)
    if p.returncode != 0:
        raise RuntimeError(f"{cmd[0]} failed ({p.returncode}): {p.stderr[-2000:]}")
    got = {k: re.search(v, p.stderr).group(1) for k, v in TIME_FIELDS.items()}
    parts = [float(x) for x in got["wall"].split(":")]
    wall = parts[-1] + 60 * parts[-2] + (3600 * parts[-3] if len(parts) > 2 else 0)
    return p.stdout, {"wall_s": wall, "cpu_s": float(got["user"]) + float(got["sys"]), "peak_mib": int(got["rss_kb"]) / 1024}


def chamfer(vertices, faces, cloud, seed=0, n=100_000):
    """Chamfer-L2 x 1e3 of a mesh against a cloud, in the cloud's unit sphere (see above)."""
    centre = cloud.mean(axis=0)
    scale = np.linalg.norm(cloud - centre, axis=1).max()
    mesh = trimesh.Trimesh((vertices - centre) / scale, faces, process=False)
    samples, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    rng = np.random.default_rng(seed)
    sub = (cloud[rng.choice(len(cloud), min(n, len(cloud)), replace=False)] - centre) / scale
    full = (cloud - centre) / scale
    d_out, _ = cKDTree(full).query(samples)
    d_in, _ = cKDTree(samples).query(sub)
    return 1e3 * (np.mean(d_out**2) + np.mean(d_in**2))


def read_obj(path):
    m = trimesh.load(path, process=False, force="mesh")
    return np.asarray(m.vertices), np.asarray(m.faces)


def median(values):
    v = sorted(values)
    return v[len(v) // 2]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--meshflow", required=True)
    ap.add_argument("--baseline", help="a second meshflow binary to time the same way")
    ap.add_argument("--dense-cloud", required=True)
    ap.add_argument("--pythonpath", help="directory holding meshflow_native (skip the Python runs without it)")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--points", type=int, default=2_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--shapes", nargs="*", help="names of SHAPES to run (default all)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, archive, member, noise in SHAPES:
        if args.shapes and name not in args.shapes:
            continue
        src = args.out / f"{Path(member).stem.lower()}.obj"
        if not src.exists():
            src.write_bytes(zipfile.ZipFile(DATA / FURNITURE / archive).read(member))
        cloud_path = args.out / f"{name}-{args.points}.npy"
        if not cloud_path.exists():
            cmd = [args.dense_cloud, str(src), str(cloud_path), str(args.points)]
            subprocess.run(cmd + (["--noise", str(noise)] if noise else []), check=True, capture_output=True)
        cloud = np.load(cloud_path).astype(np.float64)
        runs = {}
        binaries = [("cli", args.meshflow)] + ([("baseline", args.baseline)] if args.baseline else [])
        for label, binary in binaries:
            out = args.out / f"{name}-{label}.obj"
            for r in range(args.repeat):
                stdout, t = timed([binary, "reconstruct", str(cloud_path), "-o", str(out), "--json"])
                j = json.loads(stdout.strip().splitlines()[-1])
                t.update(read_ms=j.get("read_ms"), total_ms=j["surface"]["timings"]["total_ms"],
                         timings=j["surface"]["timings"], certified=j["certified"], faces=j["faces"],
                         genus=j["surface"]["genus"], shells=j["surface"]["shells"],
                         thinning=j["surface"].get("thinning"),
                         template_ms=(j["surface"].get("template") or {}).get("timings_ms"))
                runs.setdefault(label, []).append(t)
                print(name, label, r, json.dumps({k: v for k, v in t.items() if k != "template_ms"}), flush=True)
            runs[label + "_chamfer"] = chamfer(*read_obj(out), cloud)
        if args.pythonpath:
            env = dict(os.environ, PYTHONPATH=args.pythonpath)
            for r in range(args.repeat):
                v, f = args.out / f"{name}-py-v.npy", args.out / f"{name}-py-f.npy"
                stdout, t = timed([sys.executable, "-c", PY_RUN, str(cloud_path), str(v), str(f)], env=env)
                j = json.loads(stdout.strip().splitlines()[-1])
                t.update(read_ms=j["read_ms"], call_ms=j["call_ms"], certified=j["certified"], faces=j["faces"],
                         genus=j["surface"]["genus"])
                runs.setdefault("python", []).append(t)
                print(name, "python", r, json.dumps(t), flush=True)
            runs["python_chamfer"] = chamfer(np.load(v), np.load(f), cloud)
        rows.append({"shape": name, "points": args.points, "noise": noise, "runs": runs})
        (args.out / "results.json").write_text(json.dumps(rows, indent=1))
    print("\n| shape | path | wall s | CPU s | read s | peak MiB | faces | genus | certified | Chamfer x1e3 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        for label in ("cli", "baseline", "python"):
            rs = row["runs"].get(label)
            if not rs:
                continue
            print(f"| {row['shape']} | {label} | {median([r['wall_s'] for r in rs]):.1f} | "
                  f"{median([r['cpu_s'] for r in rs]):.1f} | {median([r['read_ms'] or 0 for r in rs]) / 1e3:.2f} | "
                  f"{median([r['peak_mib'] for r in rs]):.0f} | {rs[-1]['faces']} | {rs[-1]['genus']} | "
                  f"{all(r['certified'] for r in rs)} | {row['runs'][label + '_chamfer']:.3f} |")


if __name__ == "__main__":
    main()
