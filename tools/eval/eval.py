"""Helpers of tools/eval/run.sh (the paper's evaluation on the test split). Subcommands:

  noisy    write the noisy sparse inputs: per test shape 2,500 of its points (without
           replacement) plus Gaussian noise of sigma = 0.5% of its radius, seeded by the id
  poisson  screened Poisson (Open3D) per shape, resumable, with the seconds per shape
  alpha-wrap  CGAL 3D Alpha Wrapping per shape (tools/eval/alpha_wrap/, built into .cache/ by its
           build.sh), resumable, with the seconds per shape (spacing + wrap, as the driver reports)
  fit      `meshflow reconstruct --mode fit --json` per shape (the whole split, or --ids), resumable;
           several workers may share one output folder; per-shape statistics in fit.jsonl
  subset   a stratified subset of the split (first shapes of each category), for a quick fit run
  save     copy the per-shape results into tools/eval/results/ (committed)
  tables   the Markdown tables and goal verdicts from the JSONL results
  card     put RESULTS.md's tables into models/MODEL_CARD.md "Evaluation"

Every method sees the same inputs: the data set's 10,000 points (clean) or the noisy set;
the ground truth is always the clean 10,000 points with normals (meshflow eval).
"""
import argparse
import collections
import csv
import json
import os
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np

NOISE_POINTS = 2500
NOISE_SIGMA = 0.005  # of the radius


def split_ids(data, split):
    return [l.strip() for l in open(Path(data) / "splits" / f"{split}.txt") if l.strip()]


def manifest(data):
    with open(Path(data) / "manifest.csv") as f:
        return {r["id"]: r for r in csv.DictReader(f)}


def load_points(data, sid):
    a = np.load(Path(data) / "points" / f"{sid}.npy").astype(np.float32)
    return a[:, :3], a[:, 3:6]


def cmd_noisy(args):
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for sid in split_ids(args.data, args.split):
        path = out / f"{sid}.npy"
        if path.is_file():
            continue
        xyz, _ = load_points(args.data, sid)
        rng = np.random.default_rng(zlib.crc32(sid.encode()) ^ args.seed)
        radius = np.linalg.norm(xyz - xyz.mean(0), axis=1).max()
        pick = rng.choice(len(xyz), size=min(NOISE_POINTS, len(xyz)), replace=False)
        noisy = xyz[pick] + rng.normal(0.0, NOISE_SIGMA * radius, size=(len(pick), 3))
        tmp = out / f"{sid}.tmp.npy"
        np.save(tmp, noisy.astype(np.float32))
        os.replace(tmp, path)


def poisson_mesh(xyz, normals, depth):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    if normals is None:
        # Estimated normals, oriented consistently over a k-NN graph (no GT for noisy scans).
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.05, max_nn=30))
        pcd.orient_normals_consistent_tangent_plane(15)
    else:
        pcd.normals = o3d.utility.Vector3dVector(normals.astype(np.float64))
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth)
    return mesh


def peer_ids_and_times(args, out):
    """The shapes a peer stage runs on (the split, filtered by --ids, cut by --limit) and the
    seconds already recorded in out/times.json, so that an interrupted run resumes."""
    times_path = out / "times.json"
    times = json.loads(times_path.read_text()) if times_path.is_file() else {}
    ids = split_ids(args.data, args.split)
    if args.ids:
        wanted = {l.strip() for l in open(args.ids) if l.strip()}
        ids = [s for s in ids if s in wanted]
    if args.limit:
        ids = ids[: args.limit]
    return ids, times


def save_times(out, times):
    """Writes out/times.json whole (through a temporary file, so a kill never leaves half)."""
    tmp = out / "times.json.tmp"
    tmp.write_text(json.dumps(times))
    os.replace(tmp, out / "times.json")


def cmd_poisson(args):
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ids, times = peer_ids_and_times(args, out)
    for k, sid in enumerate(ids):
        if (out / f"{sid}.ply").is_file() and sid in times:
            continue
        if args.inputs:
            xyz, normals = np.load(Path(args.inputs) / f"{sid}.npy")[:, :3], None
        else:
            xyz, normals = load_points(args.data, sid)
        start = time.perf_counter()
        mesh = poisson_mesh(xyz, normals, args.depth)
        seconds = time.perf_counter() - start
        o3d.io.write_triangle_mesh(str(out / f"{sid}.ply"), mesh)
        times[sid] = seconds
        save_times(out, times)
        print(f"poisson [{k + 1}/{len(ids)}] {sid}: {len(mesh.triangles)} faces {seconds:.2f}s", file=sys.stderr)


def cmd_alpha_wrap(args):
    """The CGAL 3D Alpha Wrapping driver per shape: alpha = A x d, offset = O x d, d the cloud's
    mean spacing over K neighbours (driver defaults: K = 6, A = 6, O = 0.5). The driver's JSON
    (setting, faces, seconds) is kept per shape in wraps.jsonl; times.json holds the seconds."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ids, times = peer_ids_and_times(args, out)
    if not Path(args.binary).is_file():
        sys.exit(f"eval.py alpha-wrap: {args.binary} missing (build it: tools/eval/alpha_wrap/build.sh)")
    setting = ["--k", str(args.k), "--alpha-factor", str(args.alpha_factor), "--offset-factor", str(args.offset_factor)]
    for k, sid in enumerate(ids):
        if (out / f"{sid}.obj").is_file() and sid in times:
            continue
        xyz = np.load(Path(args.inputs) / f"{sid}.npy")[:, :3] if args.inputs else load_points(args.data, sid)[0]
        tmp_in = out / f"{sid}.input.xyz"
        np.savetxt(tmp_in, xyz.astype(np.float32), fmt="%.9g")
        tmp_out = out / f"{sid}.tmp.obj"
        run = subprocess.run([args.binary, str(tmp_in), str(tmp_out), *setting], capture_output=True, text=True)
        tmp_in.unlink(missing_ok=True)
        if run.returncode != 0:
            print(f"alpha-wrap {sid}: exit {run.returncode}: {run.stderr.strip()[-300:]}", file=sys.stderr)
            continue
        report = json.loads(run.stdout.strip().splitlines()[-1])
        os.replace(tmp_out, out / f"{sid}.obj")
        with open(out / "wraps.jsonl", "a") as f:
            f.write(json.dumps({"id": sid, **report}) + "\n")
        times[sid] = report["seconds"]
        save_times(out, times)
        print(f"alpha-wrap [{k + 1}/{len(ids)}] {sid}: {report['faces']} faces {report['seconds']:.2f}s", file=sys.stderr)


def cmd_calibrate(args):
    """Face counts of Poisson at each depth on the first shapes (to match NMF's 5120)."""
    for depth in args.depths:
        faces = []
        for sid in split_ids(args.data, args.split)[: args.limit]:
            xyz, normals = load_points(args.data, sid)
            faces.append(len(poisson_mesh(xyz, normals, depth).triangles))
        print(json.dumps({"depth": depth, "median_faces": float(np.median(faces)), "mean_faces": float(np.mean(faces))}))


def stratified_subset(data, split, per_category, total):
    """Up to `per_category` shapes of each category (in split order), then capped at `total`."""
    info = manifest(data)
    taken = collections.Counter()
    picked = []
    for sid in split_ids(data, split):
        c = info.get(sid, {}).get("category", "")
        if taken[c] < per_category:
            taken[c] += 1
            picked.append(sid)
    return picked[:total]


def round_robin_by_category(data, ids):
    """`ids` interleaved by category in proportion to each category's size (the k-th of n shapes
    of a category is placed at (k + 1/2) / n), so that a run stopped part-way has covered every
    category in the split's proportions."""
    info = manifest(data)
    groups = collections.OrderedDict()
    for sid in ids:
        groups.setdefault(info.get(sid, {}).get("category", ""), []).append(sid)
    keyed = [((k + 0.5) / len(g), gi, sid) for gi, g in enumerate(groups.values()) for k, sid in enumerate(g)]
    return [sid for _, _, sid in sorted(keyed)]


def cmd_subset(args):
    Path(args.out).write_text("\n".join(stratified_subset(args.data, args.split, args.per_category, args.total)) + "\n")


def _locked(path):
    """An exclusive flock on `path` (created), or None when another process holds it."""
    import fcntl

    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def _unlock(fd):
    import fcntl

    fcntl.flock(fd, fcntl.LOCK_UN)
    os.close(fd)


def fit_records(out):
    """The per-shape fit records (fit.jsonl in the fit's mesh folder, or the committed copy
    <condition>/nmf-fit-stats.jsonl beside it), the last one per id."""
    path = Path(out) / "fit.jsonl"
    if not path.is_file():
        path = Path(out).parent / "nmf-fit-stats.jsonl"
    recs = {}
    if path.is_file():
        for line in open(path):
            if line.strip():
                r = json.loads(line)
                recs[r["id"]] = r
    return recs


def write_fit_index(out, ids):
    """times.json ({id: CPU seconds of the fit process}, for `meshflow eval --times`) and
    done.txt (the fitted ids in split order, for `meshflow eval --ids`) from fit.jsonl."""
    out = Path(out)
    recs = fit_records(out)
    done = [s for s in ids if s in recs and (out / f"{s}.obj").is_file()]
    for name, text in [
        ("times.json", json.dumps({s: recs[s]["cpu_seconds"] for s in done})),
        ("done.txt", "".join(f"{s}\n" for s in done)),
    ]:
        tmp = out / f"{name}.{os.getpid()}.tmp"
        tmp.write_text(text)
        os.replace(tmp, out / name)
    return done


def cmd_fit(args):
    """`meshflow reconstruct --mode fit --json` per shape, resumable and shared: any number of
    these processes may run on the same --out at once (each shape is claimed with a flock on
    locks/<id>.lock, released when its process ends, so a killed run leaves nothing stale).
    One JSON line per shape goes to fit.jsonl: the CLI's fit statistics (iterations,
    fitting seconds, Chamfer before/after in the input's unit sphere, ...) plus the process's
    wall and CPU seconds (CPU seconds do not count time the process was stopped, e.g. by
    SIGSTOP, or waiting for a shared core)."""
    out = Path(args.out)
    (out / "locks").mkdir(parents=True, exist_ok=True)
    all_ids = split_ids(args.data, args.split)
    ids = [l.strip() for l in open(args.ids) if l.strip()] if args.ids else all_ids
    if args.order == "stratified":
        ids = round_robin_by_category(args.data, ids)
    if args.limit:
        ids = ids[: args.limit]
    done_before = fit_records(out)
    for k, sid in enumerate(ids):
        if sid in done_before and (out / f"{sid}.obj").is_file():
            continue
        lock = _locked(out / "locks" / f"{sid}.lock")
        if lock is None:
            continue  # another worker has it
        try:
            if sid in fit_records(out) and (out / f"{sid}.obj").is_file():
                continue
            if args.inputs:
                source = Path(args.inputs) / f"{sid}.npy"
                tmp_in = None
            else:
                # The data set stores float16 (N, 6); the CLI reads float32 .npy.
                tmp_in = out / f"{sid}.input.npy"
                np.save(tmp_in, load_points(args.data, sid)[0])
                source = tmp_in
            cmd = [args.meshflow, "reconstruct", str(source), "-o", str(out / f"{sid}.obj"), "--mode", "fit", "--json"]
            cmd += args.extra
            load1 = os.getloadavg()[0]
            start = time.perf_counter()
            with open(out / f"{sid}.stdout.tmp", "w+") as so, open(out / f"{sid}.stderr.tmp", "w+") as se:
                p = subprocess.Popen(cmd, stdout=so, stderr=se)
                _, status, usage = os.wait4(p.pid, 0)
                p.returncode = os.waitstatus_to_exitcode(status)
                wall = time.perf_counter() - start
                so.seek(0)
                se.seek(0)
                stdout, stderr = so.read(), se.read()
            os.unlink(so.name)
            os.unlink(se.name)
            if tmp_in is not None:
                tmp_in.unlink(missing_ok=True)
            if p.returncode != 0:
                print(f"fit {sid}: exit {p.returncode}: {stderr.strip()[-300:]}", file=sys.stderr)
                continue
            report = json.loads(stdout.strip().splitlines()[-1])
            fit = report.get("fit") or {}
            rec = {
                "id": sid,
                "iterations": fit.get("iterations"),
                "fit_seconds": fit.get("seconds"),
                "chamfer_before_x1e3": fit["chamfer_before"] * 1e3 if fit.get("chamfer_before") is not None else None,
                "chamfer_after_x1e3": fit["chamfer_after"] * 1e3 if fit.get("chamfer_after") is not None else None,
                "improvement_x1e3_per_second": fit["improvement_per_second"] * 1e3
                if fit.get("improvement_per_second") is not None
                else None,
                "stopped_by": fit.get("stopped_by"),
                "skipped_steps": fit.get("skipped_steps"),
                "loss_first": fit.get("loss_first"),
                "loss_last": fit.get("loss_last"),
                "fit_total_seconds": fit.get("total_seconds"),
                "certified": report.get("certified"),
                "certification_rounds": report.get("certification_rounds"),
                "faces": report.get("faces"),
                "wall_seconds": wall,
                "cpu_seconds": usage.ru_utime + usage.ru_stime,
                "load1_at_start": load1,
                "args": args.extra,
                "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            }
            index_lock = None
            while index_lock is None:
                index_lock = _locked(out / "locks" / "index.lock")
                if index_lock is None:
                    time.sleep(0.05)
            try:
                with open(out / "fit.jsonl", "a") as f:
                    f.write(json.dumps(rec) + "\n")
                n = len(write_fit_index(out, all_ids))
            finally:
                _unlock(index_lock)
            if args.eval_out:
                # Score the shape at once (the same `meshflow eval --method meshes` as run.sh's
                # pass over the folder, which then skips it), in this worker's slot.
                one = out / "locks" / f"{sid}.ids"
                one.write_text(sid + "\n")
                ev = [args.meshflow, "eval", "--data", args.data, "--split", args.split, "--method", "meshes",
                      "--meshes", str(out), "--times", str(out / "times.json"), "--ids", str(one),
                      "--label", args.label, "--out", args.eval_out]
                if args.inputs:
                    ev += ["--inputs", args.inputs]
                e = subprocess.run(ev, capture_output=True, text=True)
                one.unlink(missing_ok=True)
                if e.returncode != 0:
                    print(f"fit {sid}: meshflow eval exit {e.returncode}: {e.stderr.strip()[-300:]}", file=sys.stderr)
            print(
                f"fit [{n} done; {k + 1}/{len(ids)}] {sid}: {rec['iterations']} it, fit {rec['fit_seconds']:.1f} s, "
                f"cpu {rec['cpu_seconds']:.1f} s, wall {wall:.1f} s, Chamfer x1e3 "
                f"{rec['chamfer_before_x1e3']:.2f} -> {rec['chamfer_after_x1e3']:.2f}",
                file=sys.stderr,
            )
        finally:
            _unlock(lock)
    write_fit_index(out, all_ids)


def cmd_save(args):
    """Copy the per-shape results (.cache/eval/<condition>/*.jsonl and the fit statistics) into
    the committed folder; a file replaces its committed copy only when it has at least as many
    shapes, so a partial rerun never overwrites a complete committed one."""
    src, dst = Path(args.root), Path(args.to)
    for cond in ["clean", "noisy"]:
        files = {p.name: p for p in sorted((src / cond).glob("*.jsonl"))}
        if (src / cond / "fit-meshes" / "fit.jsonl").is_file():
            files["nmf-fit-stats.jsonl"] = src / cond / "fit-meshes" / "fit.jsonl"
        for name, path in files.items():
            if path.name.endswith(".summary.jsonl"):
                continue
            target = dst / cond / name
            new = len({json.loads(l)["id"] for l in open(path) if l.strip()})
            old = len({json.loads(l)["id"] for l in open(target) if l.strip()}) if target.is_file() else -1
            if new >= old:
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text(open(path).read())
                print(f"save: {cond}/{name}: {new} shapes", file=sys.stderr)
            else:
                print(f"save: {cond}/{name}: kept the committed copy ({old} shapes > {new})", file=sys.stderr)


def cmd_laplace_inputs(args):
    """times.json for the saved pretrained meshes ({id: NMF seconds} from nmf.jsonl); exit 1
    when some scored shape has no saved mesh (then run.sh runs NMF again for the Laplace row)."""
    rows = [r for r in read_rows(args.jsonl) if "error" not in r]
    meshes = Path(args.meshes)
    if not rows or any(not (meshes / f"{r['id']}.obj").is_file() for r in rows):
        sys.exit(1)
    (meshes / "times.json").write_text(json.dumps({r["id"]: r["seconds"] for r in rows}))


def cmd_fit_index(args):
    print(len(write_fit_index(args.out, split_ids(args.data, args.split))))


# ---------------------------------------------------------------- tables

COLUMNS = [
    ("CD×10³", "chamfer_x1e3", "{:.2f}"),
    ("NC", "normal_consistency", "{:.3f}"),
    ("F@1%", "fscore", "{:.3f}"),
    ("NM-V ×10⁵", "nm_vertices_1e5", "{:.1f}"),
    ("NM-E ×10⁵", "nm_edges_1e5", "{:.1f}"),
    ("NM-F %", "nm_faces_percent", "{:.3f}"),
    ("SI %", "self_intersection_percent", "{:.3f}"),
]


def read_rows(path):
    """The rows of a results file, one per shape (the last, should two runs have appended one)."""
    if not Path(path).is_file():
        return []
    rows = {}
    for l in open(path):
        if l.strip():
            r = json.loads(l)
            rows[r["id"]] = r
    return list(rows.values())


def mean(rows, key):
    v = [r[key] for r in rows if isinstance(r.get(key), (int, float)) and np.isfinite(r[key])]
    return float(np.mean(v)) if v else None


def row_cells(rows, expected):
    ok = [r for r in rows if "error" not in r]
    cells = [f"{len(ok)}/{expected}" + ("" if len(rows) >= expected else " (partial)")]
    for _, key, fmt in COLUMNS:
        m = mean(ok, key)
        cells.append(fmt.format(m) if m is not None else "–")
    closed = sum(1 for r in ok if r.get("single_closed_shell"))
    cells.append(f"{100 * closed / len(rows):.1f}" if rows else "–")
    faces = mean(ok, "faces")
    cells.append(f"{faces:.0f}" if faces is not None else "–")
    t = mean(ok, "seconds")
    cells.append(f"{t:.2f}" if t is not None else "–")
    return cells


HEADER = ["method", "input", "shapes", *[c[0] for c in COLUMNS], "single closed shell %", "faces", "s/shape"]


def genus_class(info, sid):
    g = info[sid]["genus"]
    return "genus 0" if g == "0" else "genus > 0" if g else "genus unknown"


def cmd_tables(args):
    root = Path(args.root)
    all_ids = split_ids(args.data, args.split)
    info = manifest(args.data)
    # The shapes fitting was asked to cover: a stratified subset (fit_subset.txt) or the split.
    fit_target = [l.strip() for l in open(root / "fit_subset.txt") if l.strip()] if (root / "fit_subset.txt").is_file() else all_ids
    iters = sorted({str(r.get("iterations")) for c in ["clean", "noisy"] for r in fit_records(root / c / "fit-meshes").values()})
    fit_label = "NMF fit" + (f" ({'/'.join(iters)} steps)" if iters else "")
    methods = [
        ("NMF pretrained", "nmf"),
        ("NMF + 3 Laplace", "nmf-laplace3"),
        ("MLP baseline (not certified)", "mlp"),
        ("Poisson depth 5 (NMF's face budget)", "poisson-d5"),
        ("Poisson depth 6", "poisson-d6"),
        (fit_label, "nmf-fit"),
        ("NMF pretrained (on the fitted shapes)", "nmf-fitted"),
    ]
    classes = collections.Counter(genus_class(info, s) for s in all_ids)
    fit_classes = collections.Counter(genus_class(info, s) for s in fit_target)

    entries = []
    for condition in ["clean", "noisy"]:
        fitted = {r["id"] for r in read_rows(root / condition / "nmf-fit.jsonl") if "error" not in r}
        for label, name in methods:
            if name == "nmf-fitted":
                # Only needed while fitting has not covered every shape the other rows cover.
                if len(fitted) == len(all_ids):
                    continue
                rows = [r for r in read_rows(root / condition / "nmf.jsonl") if r["id"] in fitted]
                expected = (lambda n: (lambda group: n if group is None else None))(len(fitted))
            else:
                rows = read_rows(root / condition / f"{name}.jsonl")
                target = fit_target if name == "nmf-fit" else all_ids
                counts = fit_classes if name == "nmf-fit" else classes
                expected = (lambda t, c: (lambda group: len(t) if group is None else c[group]))(target, counts)
            if not rows:
                continue  # a method not run (the notes say why)
            entries.append((label, condition, name, rows, expected))
    lines = [
        f"Test split: {len(all_ids)} shapes ({classes['genus 0']} genus 0, {classes['genus > 0']} genus > 0, "
        f"{classes['genus unknown']} of unknown genus: the source mesh is not a closed manifold). "
        "Rows marked (partial) did not finish; their means are over the shapes done.",
        "",
        "### All test shapes",
        "",
    ]
    table(lines, entries)
    for group in ["genus 0", "genus > 0", "genus unknown"]:
        lines += ["", f"### {group} (ground truth {group})", ""]
        table(lines, entries, group)
    lines += ["", "## Fidelity, topology and triangle quality against Poisson and Alpha Wrap", ""]
    lines += fidelity_tables(root, all_ids)
    lines += ["", "### Goals of the default path (same shapes; when each row was run: see 'What the fidelity tables say')", ""]
    lines += fidelity_goals(root, all_ids)
    lines += ["", "### Per-shape fitting on the test split", ""]
    lines += fit_table(root)
    lines += ["", "### Goals (held-out shapes)", ""]
    lines += goals(entries, len(all_ids), root)
    text = "\n".join(lines) + "\n"
    if args.notes and Path(args.notes).is_file():
        text = Path(args.notes).read_text().replace("{{TABLES}}", text)
    Path(args.out).write_text(text)
    print(text)


def table(lines, entries, group=None):
    lines.append("| " + " | ".join(HEADER) + " |")
    lines.append("|" + "---|" * len(HEADER))
    for label, condition, _, rows, expected in entries:
        if group:
            rows = [r for r in rows if r.get("genus_class") == group]
        n = expected(group)
        lines.append("| " + " | ".join([label, condition, *row_cells(rows, len(rows) if n is None else n)]) + " |")


def fit_table(root):
    """The fit's own statistics per condition (fit.jsonl) beside the evaluation's Chamfer."""
    out = [
        "`meshflow reconstruct --mode fit --json` per shape (fit.jsonl). \"Fit frame\" is the CLI's "
        "Chamfer-L2 ×10³ of the certified mesh against the input cloud in the input's unit sphere, "
        "before (pretrained) and after fitting; \"eval\" is the table's Chamfer against the clean "
        "ground truth after the official re-normalisation. CPU s is the 1-thread process's user+system "
        "time (pretrained solve, fitting, certified solve; not counting time it was paused or waiting "
        "for a core); wall s includes both.",
        "",
        "| input | shapes | steps | certified | CPU s/shape mean (median) | fit wall s median | "
        "fit frame: CD before → after (mean change) | improved | CD gain ×10³ per CPU s "
        "(mean of shapes) | CLI's gain ×10³ per fitting wall s (median) | eval CD pretrained → fit | eval: improved |",
        "|---|---:|---|---:|---|---:|---|---:|---:|---:|---|---:|",
    ]
    for cond in ["clean", "noisy"]:
        recs = list(fit_records(root / cond / "fit-meshes").values())
        if not recs:
            out.append(f"| {cond} | 0 | – | – | – | – | – | – | – | – | – | – |")
            continue
        steps = sorted({r["iterations"] for r in recs})
        cpu = np.array([r["cpu_seconds"] for r in recs])
        wall = np.array([r["fit_seconds"] for r in recs])
        before = np.array([r["chamfer_before_x1e3"] for r in recs])
        after = np.array([r["chamfer_after_x1e3"] for r in recs])
        change = 100 * np.mean((after - before) / before)
        per_cpu = np.mean((before - after) / cpu)
        cert = sum(1 for r in recs if r.get("certified"))
        pre = {r["id"]: r["chamfer_x1e3"] for r in read_rows(root / cond / "nmf.jsonl") if "error" not in r}
        fit = {r["id"]: r["chamfer_x1e3"] for r in read_rows(root / cond / "nmf-fit.jsonl") if "error" not in r}
        both = [s for s in fit if s in pre]
        ev = (
            f"{np.mean([pre[s] for s in both]):.2f} → {np.mean([fit[s] for s in both]):.2f} ({len(both)} shapes)"
            if both
            else "–"
        )
        ev_better = f"{sum(1 for s in both if fit[s] < pre[s])}/{len(both)}" if both else "–"
        out.append(
            f"| {cond} | {len(recs)} | {', '.join(map(str, steps))} | {cert}/{len(recs)} | "
            f"{cpu.mean():.1f} ({np.median(cpu):.1f}) | {np.median(wall):.1f} | "
            f"{before.mean():.2f} → {after.mean():.2f} ({change:+.1f}%) | {int(np.sum(after < before))}/{len(recs)} | "
            f"{per_cpu:.3f} | {np.median([r['improvement_x1e3_per_second'] for r in recs]):.3f} | {ev} | {ev_better} |"
        )
    out += [
        "",
        "By source (fit frame; gain per CPU s as above; eval = the table's Chamfer, pretrained → fit):",
        "",
        "| input | source | shapes | fit frame: CD before → after (mean change) | improved | CD gain ×10³ per CPU s | eval CD pretrained → fit |",
        "|---|---|---:|---|---:|---:|---|",
    ]
    for cond in ["clean", "noisy"]:
        recs = list(fit_records(root / cond / "fit-meshes").values())
        pre = {r["id"]: r["chamfer_x1e3"] for r in read_rows(root / cond / "nmf.jsonl") if "error" not in r}
        fit = {r["id"]: r["chamfer_x1e3"] for r in read_rows(root / cond / "nmf-fit.jsonl") if "error" not in r}
        by_source = collections.defaultdict(list)
        for r in recs:
            by_source[r["id"].split("-")[0]].append(r)
        for source, rs in sorted(by_source.items()):
            before = np.array([r["chamfer_before_x1e3"] for r in rs])
            after = np.array([r["chamfer_after_x1e3"] for r in rs])
            cpu = np.array([r["cpu_seconds"] for r in rs])
            both = [r["id"] for r in rs if r["id"] in fit and r["id"] in pre]
            ev = f"{np.mean([pre[s] for s in both]):.2f} → {np.mean([fit[s] for s in both]):.2f}" if both else "–"
            out.append(
                f"| {cond} | {source} | {len(rs)} | {before.mean():.2f} → {after.mean():.2f} "
                f"({100 * np.mean((after - before) / before):+.1f}%) | {int(np.sum(after < before))}/{len(rs)} | "
                f"{np.mean((before - after) / cpu):.3f} | {ev} |"
            )
    return out


# The methods of the fidelity tables: (label, results name). The default path's rows are read
# from DEFAULT_PATH_ROWS (its `meshflow eval` label); a method without rows is left out.
PEERS = [("Poisson depth 5", "poisson-d5"), ("Alpha Wrap (α = 6d, offset d/2)", "alpha-wrap")]
PEER_SHORT = {"poisson-d5": "Poisson d5", "alpha-wrap": "Alpha Wrap"}
DEFAULT_PATH_ROWS = os.environ.get("DEFAULT_PATH_ROWS", "surface")
OURS = [
    ("NMF pretrained (preview)", "nmf"),
    ("NMF fit (40 steps)", "nmf-fit"),
    ("default path (topology auto)", DEFAULT_PATH_ROWS),
    ("default path, topology sphere", "surface-sphere"),
]
FIDELITY_METHODS = [*OURS, *PEERS]
GROUPS = ["genus 0", "genus > 0", "genus unknown"]


def valid_output(r):
    """What the project certifies: one closed manifold shell without self-intersections."""
    return bool(r.get("single_closed_shell")) and not r.get("self_intersecting_pairs")


def fidelity_cells(rows):
    """The fidelity table's cells for one method and group (failed rows count against it)."""
    ok = [r for r in rows if "error" not in r]
    judged = [r for r in rows if r.get("gt_closed") and r.get("gt_shells") == 1 and r.get("gt_genus") is not None]
    right = sum(1 for r in judged if r.get("right_topology"))
    fmt = lambda v, f: f.format(v) if v is not None else "–"
    med = lambda key: float(np.median([r[key] for r in ok if isinstance(r.get(key), (int, float))])) if any(
        isinstance(r.get(key), (int, float)) for r in ok) else None
    has_quality = [r for r in ok if "under_10_deg_percent" in r]
    return [
        f"{len(ok)}/{len(rows)}",
        fmt(mean(ok, "chamfer_x1e3"), "{:.2f}"),
        fmt(med("chamfer_x1e3"), "{:.2f}"),
        fmt(mean(ok, "fscore"), "{:.3f}"),
        fmt(mean(ok, "faces"), "{:.0f}"),
        f"{100 * right / len(judged):.1f} ({right}/{len(judged)})" if judged else "–",
        f"{100 * sum(1 for r in ok if valid_output(r)) / len(rows):.1f}" if rows else "–",
        fmt(mean(has_quality, "under_10_deg_percent"), "{:.2f}"),
        fmt(mean(has_quality, "min_angle_median_deg"), "{:.1f}"),
        fmt(med("seconds"), "{:.2f}"),
    ]


FIDELITY_HEADER = ["method", "input", "group", "shapes", "CD×10³ mean", "CD×10³ median", "F@1%", "faces",
                   "right topology % (judged)", "closed, 1 shell, no SI %", "faces < 10° %", "median min angle °",
                   "s/shape (median)"]


def fidelity_tables(root, all_ids):
    """Every method on the same shapes, per genus group: Chamfer, topology, validity, triangle
    quality and time; then each method's Chamfer as a ratio to the better peer on the same shapes."""
    ids = set(all_ids)
    data = {}
    for cond in ["clean", "noisy"]:
        for label, name in FIDELITY_METHODS:
            rows = [r for r in read_rows(root / cond / f"{name}.jsonl") if r["id"] in ids]
            if rows:
                data[(cond, name)] = (label, rows)
    out = [
        "Rows from `meshflow eval` (the columns below). **Right topology**: the output is one closed "
        "manifold shell of the ground truth's genus, judged where the ground truth is one closed shell "
        "(its genus is then known; several closed shells have a summed genus and open sources none). "
        "**closed, 1 shell, no SI**: what the project certifies (one closed manifold shell, no "
        "self-intersecting faces), over all shapes. **faces < 10°**: share of a mesh's triangles with an "
        "angle under 10°, mean over shapes; **median min angle**: each mesh's median of its faces' minimum "
        "angles, mean over shapes. s/shape: median seconds of the method (1 thread, niced, shared machine).",
        "",
        "| " + " | ".join(FIDELITY_HEADER) + " |",
        "|" + "---|" * len(FIDELITY_HEADER),
    ]
    for cond in ["clean", "noisy"]:
        for _, name in FIDELITY_METHODS:
            if (cond, name) not in data:
                continue
            label, rows = data[(cond, name)]
            for group in ["all", *GROUPS]:
                sel = rows if group == "all" else [r for r in rows if r.get("genus_class") == group]
                if sel:
                    out.append("| " + " | ".join([label, cond, group, *fidelity_cells(sel)]) + " |")
    out += [
        "",
        "Same-shape ratios: each method's mean Chamfer over the shapes that it and both peers scored, "
        "divided by the better peer's mean on those shapes (the peer with the lower mean in that group), "
        "and its mean face count over the larger of the two peers' means (goal: Chamfer ratio ≤ 1 at a "
        "face ratio ≤ 1.2).",
        "",
        "| method | input | group | shapes | CD×10³ | better peer | its CD×10³ | CD ratio | face ratio to the larger peer |",
        "|---|---|---|---:|---:|---|---:|---:|---:|",
    ]
    for cond in ["clean", "noisy"]:
        peer_rows = {name: {r["id"]: r for r in data.get((cond, name), ("", []))[1] if "error" not in r}
                     for _, name in PEERS}
        if not all(peer_rows.values()):
            continue
        for _, name in OURS:
            if (cond, name) not in data:
                continue
            label, rows = data[(cond, name)]
            for group in ["all", *GROUPS]:
                sel = [r for r in rows if "error" not in r and (group == "all" or r.get("genus_class") == group)
                       and all(r["id"] in p for p in peer_rows.values())]
                if not sel:
                    continue
                cd = float(np.mean([r["chamfer_x1e3"] for r in sel]))
                peer_cd = {n: float(np.mean([peer_rows[n][r["id"]]["chamfer_x1e3"] for r in sel])) for _, n in PEERS}
                peer_faces = {n: float(np.mean([peer_rows[n][r["id"]]["faces"] for r in sel])) for _, n in PEERS}
                best = min(peer_cd, key=peer_cd.get)
                faces = float(np.mean([r["faces"] for r in sel]))
                out.append(f"| {label} | {cond} | {group} | {len(sel)} | {cd:.2f} | {PEER_SHORT[best]} | {peer_cd[best]:.2f} | "
                           f"{cd / peer_cd[best]:.2f} | {faces / max(peer_faces.values()):.2f} |")
    return out


def fidelity_goals(root, all_ids, name=None):
    """The default path's goals, each judged on the shapes it and both peers scored in this run:
    a Markdown table (goal, input, group, ours, Poisson d5, Alpha Wrap, verdict)."""
    name = name or DEFAULT_PATH_ROWS
    ids = set(all_ids)
    out = ["| goal | input | group | default path | Poisson d5 | Alpha Wrap | verdict |", "|---|---|---|---|---|---|---|"]
    verdict = lambda ok: "**met**" if ok else "**missed**"
    any_rows = False
    for cond in ["clean", "noisy"]:
        ours = {r["id"]: r for r in read_rows(root / cond / f"{name}.jsonl") if r["id"] in ids}
        peers = {n: {r["id"]: r for r in read_rows(root / cond / f"{n}.jsonl") if "error" not in r} for _, n in PEERS}
        if not ours or not all(peers.values()):
            continue
        any_rows = True
        shapes = [s for s in ours if all(s in p for p in peers.values())]
        failed = [s for s in shapes if "error" in ours[s]]
        ok = [s for s in shapes if "error" not in ours[s]]
        for group in ["genus 0", "genus > 0"]:
            sel = [s for s in ok if ours[s].get("genus_class") == group]
            if not sel:
                continue
            cd = float(np.mean([ours[s]["chamfer_x1e3"] for s in sel]))
            pcd = {n: float(np.mean([peers[n][s]["chamfer_x1e3"] for s in sel])) for _, n in PEERS}
            faces = float(np.mean([ours[s]["faces"] for s in sel]))
            pf = {n: float(np.mean([peers[n][s]["faces"] for s in sel])) for _, n in PEERS}
            best = min(pcd.values())
            face_ok = faces <= 1.2 * max(pf.values())
            out.append(f"| Chamfer ≤ better peer, faces ≤ 1.2× larger peer's | {cond} | {group} ({len(sel)} shapes) | "
                       f"{cd:.2f} ({faces:.0f} faces) | {pcd['poisson-d5']:.2f} ({pf['poisson-d5']:.0f}) | "
                       f"{pcd['alpha-wrap']:.2f} ({pf['alpha-wrap']:.0f}) | {verdict(cd <= best and face_ok)}: "
                       f"{cd / best:.2f}× the better peer{'' if face_ok else ', too many faces'} |")
        for group, need in [("genus 0", 98.0), ("genus > 0", 95.0)]:
            judged = [s for s in shapes if ours[s].get("genus_class") == group and ours[s].get("gt_closed")
                      and ours[s].get("gt_shells") == 1 and ours[s].get("gt_genus") is not None]
            if not judged:
                continue
            pct = lambda rows: 100 * sum(1 for s in judged if rows.get(s, {}).get("right_topology")) / len(judged)
            mine = pct(ours)
            out.append(f"| right topology ≥ {need:.0f}% | {cond} | {group} ({len(judged)} judged) | {mine:.1f}% | "
                       f"{pct(peers['poisson-d5']):.1f}% | {pct(peers['alpha-wrap']):.1f}% | {verdict(mine >= need)} |")
        cert = [s for s in ok if ours[s].get("certified") and valid_output(ours[s])]
        out.append(f"| 100% certified (1 closed shell, 0 NM, 0 SI) | {cond} | all ({len(shapes)} shapes) | "
                   f"{len(cert)}/{len(ok)} outputs; {len(failed)} shapes with no output | "
                   f"{100 * sum(1 for s in shapes if valid_output(peers['poisson-d5'][s])) / len(shapes):.1f}% valid | "
                   f"{100 * sum(1 for s in shapes if valid_output(peers['alpha-wrap'][s])) / len(shapes):.1f}% valid | "
                   f"{verdict(len(cert) == len(ok) and not failed)} |")
        q = [s for s in ok if "under_10_deg_percent" in ours[s]]
        if q:
            mine = float(np.mean([ours[s]["under_10_deg_percent"] for s in q]))
            aw = float(np.mean([peers["alpha-wrap"][s]["under_10_deg_percent"] for s in q]))
            po = float(np.mean([peers["poisson-d5"][s]["under_10_deg_percent"] for s in q]))
            out.append(f"| faces under 10° ≤ Alpha Wrap's | {cond} | all ({len(q)} shapes) | {mine:.2f}% | {po:.2f}% | "
                       f"{aw:.2f}% | {verdict(mine <= aw)} |")
        secs = [ours[s]["seconds"] for s in ok]
        if secs:
            med, top = float(np.median(secs)), float(np.max(secs))
            out.append(f"| ≤ 10 s per shape | {cond} | all ({len(ok)} shapes) | median {med:.1f} s, max {top:.1f} s | "
                       f"median {np.median([peers['poisson-d5'][s]['seconds'] for s in ok]):.2f} s | "
                       f"median {np.median([peers['alpha-wrap'][s]['seconds'] for s in ok]):.2f} s | {verdict(top <= 10.0)} |")
    return out if any_rows else ["The default path has no rows yet."]


def cmd_plot(args):
    """Time to quality: mean Chamfer against median seconds per shape, one panel per input, one
    marker per method (a line through a method's settings where it has several, e.g. Poisson
    depths), over the shapes every plotted method of that panel scored."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(args.root)
    series = [
        ("NMF pretrained (preview)", ["nmf"], "o", "tab:blue"),
        ("NMF fit, 40 steps", ["nmf-fit"], "s", "tab:cyan"),
        ("default path (topology auto)", [DEFAULT_PATH_ROWS], "*", "tab:red"),
        ("default path, topology sphere", ["surface-sphere"], "P", "tab:orange"),
        ("Screened Poisson depth 5 (and 6 where run)", ["poisson-d5", "poisson-d6"], "^", "tab:green"),
        # alpha = 12 d, 6 d (the tables' setting), 3 d: coarse to fine.
        ("CGAL Alpha Wrap α = 12d, 6d, 3d", ["alpha-wrap-a12", "alpha-wrap", "alpha-wrap-a3"], "D", "tab:purple"),
    ]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax, cond in zip(axes, ["clean", "noisy"]):
        rows = {n: {r["id"]: r for r in read_rows(root / cond / f"{n}.jsonl") if "error" not in r}
                for _, names, _, _ in series for n in names}
        rows = {n: r for n, r in rows.items() if r}
        if not rows:
            continue
        # The shapes every method with rows scored (NMF fit or the default path may cover fewer:
        # then they set the set).
        # Rows that cover fewer shapes (the 2026-12-17 fit, the sphere-topology subset) are drawn
        # on their part of that set, and say how many shapes that is.
        partial = {"nmf-fit", "surface-sphere"}
        common = set.intersection(*(set(r) for n, r in rows.items() if n not in partial))
        if not common:
            continue
        for label, names, marker, colour in series:
            pts, counts = [], set()
            for n in names:
                if n not in rows:
                    continue
                on = sorted(common & set(rows[n]))
                if not on:
                    continue
                counts.add(len(on))
                pts.append((float(np.median([rows[n][s]["seconds"] for s in on])),
                            float(np.mean([rows[n][s]["chamfer_x1e3"] for s in on]))))
            if not pts:
                continue
            if counts != {len(common)}:
                label += f" (on {'/'.join(map(str, sorted(counts)))} of them)"
            xs, ys = zip(*pts)
            ax.plot(xs, ys, marker=marker, color=colour, label=label, markersize=10 if marker == "*" else 7,
                    linestyle="-" if len(pts) > 1 else "none")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("seconds per shape (median, 1 thread)")
        ax.set_ylabel("Chamfer-L2 ×10³ (mean; lower is better)")
        ax.set_title(f"{cond} input, {len(common)} test shapes")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(args.title, fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"plot: wrote {args.out}", file=sys.stderr)


def fit_records_for(by, cond):
    root = by.get("root")
    return list(fit_records(Path(root) / cond / "fit-meshes").values()) if root else []


def goals(entries, n_all, root=None):
    by = {(name, c): rows for _, c, name, rows, _ in entries}
    by["root"] = root
    out = []

    def ok_rows(name, cond):
        return [r for r in by.get((name, cond), []) if "error" not in r]

    for cond in ["clean", "noisy"]:
        nmf = ok_rows("nmf", cond)
        if not nmf:
            out.append(f"- {cond}: NMF pretrained has no results yet.")
            continue
        nmv = sum(r["nm_vertices"] for r in nmf)
        nme = sum(r["nm_edges_open3d"] for r in nmf)
        si = mean(nmf, "self_intersection_percent")
        nmfp = mean(nmf, "nm_faces_percent")
        closed = 100 * sum(1 for r in nmf if r["single_closed_shell"]) / len(nmf)
        cert = 100 * sum(1 for r in nmf if r.get("certified")) / len(nmf)
        verdict = lambda b: "**met**" if b else "**missed**"
        out.append(f"- {cond}, NMF pretrained ({len(nmf)} shapes, {cert:.1f}% certified):")
        out.append(f"  - 0 NM-vertices and 0 NM-edges: {nmv} / {nme} in total → {verdict(nmv == 0 and nme == 0)}")
        out.append(f"  - 0.00% self-intersections after certification: {si:.3f}% → {verdict(si == 0)}")
        out.append(f"  - NM-Faces below 0.71%: {nmfp:.3f}% → {verdict(nmfp < 0.71)}")
        out.append(f"  - 100% single closed shells: {closed:.1f}% → {verdict(closed == 100)}")
        fit = ok_rows("nmf-fit", cond)
        base = {r["id"]: r for r in nmf}
        pairs = [(r["chamfer_x1e3"], base[r["id"]]["chamfer_x1e3"]) for r in fit if r["id"] in base]
        if pairs:
            f, p = np.mean([a for a, _ in pairs]), np.mean([b for _, b in pairs])
            better = sum(1 for a, b in pairs if a < b)
            cover = "all" if len(pairs) == n_all else f"only {len(pairs)} of the {n_all}"
            out.append(
                f"  - fitting beats pretrained on Chamfer: {f:.2f} vs {p:.2f} on the same {len(pairs)} shapes "
                f"({cover} test shapes; {better} of them improved) → {verdict(f < p)}"
                + ("" if len(pairs) == n_all else " (on the shapes covered)")
            )
            stats = fit_records_for(by, cond)
            if stats:
                cert = sum(1 for r in stats if r.get("certified"))
                si_shapes = sum(1 for r in fit if r.get("self_intersecting_pairs"))
                out.append(
                    f"  - fitted outputs certified by `reconstruct --mode fit`: {cert}/{len(stats)}; fitted meshes with "
                    f"self-intersections: {si_shapes}/{len(fit)} (SI {mean(fit, 'self_intersection_percent'):.4f}%), "
                    f"NM-vertices/edges {sum(r['nm_vertices'] for r in fit)} / {sum(r['nm_edges_open3d'] for r in fit)}, "
                    f"single closed shells {100 * sum(1 for r in fit if r['single_closed_shell']) / len(fit):.1f}%"
                )
        else:
            out.append("  - fitting beats pretrained on Chamfer: **not measured** (no fitting results)")
        poisson = {r["id"]: r for r in ok_rows("poisson-d5", cond)}
        pairs = [(r["chamfer_x1e3"], poisson[r["id"]]["chamfer_x1e3"]) for r in nmf if r["id"] in poisson]
        if pairs:
            a, b = np.mean([x for x, _ in pairs]), np.mean([y for _, y in pairs])
            out.append(
                f"  - pretrained within 1.5× of Poisson's Chamfer: {a:.2f} vs {b:.2f} = {a / b:.2f}× "
                f"on {len(pairs)} shapes, Poisson at depth 5 (mean faces in the table) → {verdict(a <= 1.5 * b)}"
            )
            fpairs = [(r["chamfer_x1e3"], poisson[r["id"]]["chamfer_x1e3"]) for r in fit if r["id"] in poisson]
            if fpairs:
                a, b = np.mean([x for x, _ in fpairs]), np.mean([y for _, y in fpairs])
                out.append(
                    f"  - (for reference, not the goal: NMF *with fitting* against the same Poisson: {a:.2f} vs {b:.2f} "
                    f"= {a / b:.2f}× on the {len(fpairs)} fitted shapes)"
                )
        else:
            out.append("  - pretrained within 1.5× of Poisson's Chamfer: **not measured** (no Poisson results)")
    return out


BEGIN, END = "<!-- evaluation:begin (tools/eval/eval.py card) -->", "<!-- evaluation:end -->"


def cmd_card(args):
    """Put RESULTS.md's tables and goals into the model card's "Evaluation" section."""
    results = Path(args.results).read_text()
    body = results.split("## Results", 1)[1].strip()
    section = (
        f"{BEGIN}\n## Evaluation\n\n"
        "The paper's table on the held-out test split, clean and noisy sparse inputs "
        "(method details and metric definitions: `tools/eval/RESULTS.md`; rerun: `tools/eval/run.sh`).\n\n"
        + (Path(args.preface).read_text().strip() + "\n\n" if args.preface and Path(args.preface).is_file() else "")
        + body.replace("\n### ", "\n#### ").replace("\n## ", "\n### ")
        + f"\n{END}\n"
    )
    card = Path(args.card).read_text()
    if BEGIN in card and END in card:
        a = card.index(BEGIN)
        b = card.index(END) + len(END) + 1
        card = card[:a] + section + card[b:]
    else:
        card = card.rstrip("\n") + "\n\n" + section
    Path(args.card).write_text(card)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=".cache/data")
    p.add_argument("--split", default="test")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("noisy")
    s.add_argument("--out", required=True)
    s.add_argument("--seed", type=int, default=0)
    s = sub.add_parser("poisson")
    s.add_argument("--out", required=True)
    s.add_argument("--inputs")
    s.add_argument("--depth", type=int, default=6)
    s.add_argument("--ids", help="only these shape ids (one a line)")
    s.add_argument("--limit", type=int)
    s = sub.add_parser("alpha-wrap")
    s.add_argument("--out", required=True)
    s.add_argument("--inputs")
    s.add_argument("--ids", help="only these shape ids (one a line)")
    s.add_argument("--limit", type=int)
    s.add_argument("--binary", default=".cache/alpha-wrap/alpha_wrap")
    s.add_argument("--k", type=int, default=6, help="neighbours of the mean spacing d")
    s.add_argument("--alpha-factor", type=float, default=6.0, help="alpha = this x d")
    s.add_argument("--offset-factor", type=float, default=0.5, help="offset = this x d")
    s = sub.add_parser("calibrate")
    s.add_argument("--depths", type=int, nargs="+", default=[5, 6, 7])
    s.add_argument("--limit", type=int, default=12)
    s = sub.add_parser("subset")
    s.add_argument("--out", required=True)
    s.add_argument("--per-category", type=int, default=2)
    s.add_argument("--total", type=int, default=40)
    s = sub.add_parser("fit")
    s.add_argument("--out", required=True)
    s.add_argument("--ids", help="only these shape ids (one a line, e.g. a `subset` file); default the whole split")
    s.add_argument("--limit", type=int, help="at most this many shapes")
    s.add_argument("--order", choices=["stratified", "split"], default="stratified",
                   help="stratified (default): one shape of each category in turn, so a partial run is a stratified sample")
    s.add_argument("--inputs")
    s.add_argument("--meshflow", default="target/release/meshflow")
    s.add_argument("--eval-out", help="score each fitted mesh at once into this JSONL (meshflow eval --method meshes)")
    s.add_argument("--label", default="nmf-fit", help="the method name in --eval-out's rows")
    s.add_argument("extra", nargs="*", help="extra `meshflow reconstruct` arguments (after --)")
    s = sub.add_parser("save")
    s.add_argument("--root", default=".cache/eval")
    s.add_argument("--to", default="tools/eval/results")
    s = sub.add_parser("laplace-inputs")
    s.add_argument("--jsonl", required=True)
    s.add_argument("--meshes", required=True)
    s = sub.add_parser("fit-index")
    s.add_argument("--out", required=True)
    s = sub.add_parser("tables")
    s.add_argument("--root", default=".cache/eval")
    s.add_argument("--out", required=True)
    s.add_argument("--notes", help="Markdown with a {{TABLES}} line: the tables are put there")
    s = sub.add_parser("plot")
    s.add_argument("--root", default="tools/eval/results")
    s.add_argument("--out", default="docs/images/time-to-quality.png")
    s.add_argument("--title", default="Time to quality on the test split (this machine, 1 thread per method)")
    s = sub.add_parser("card")
    s.add_argument("--results", default="tools/eval/RESULTS.md")
    s.add_argument("--card", default="models/MODEL_CARD.md")
    s.add_argument("--preface", help="Markdown put before the tables (notes on this run)")
    args = p.parse_args()
    {"noisy": cmd_noisy, "poisson": cmd_poisson, "alpha-wrap": cmd_alpha_wrap, "plot": cmd_plot, "calibrate": cmd_calibrate, "subset": cmd_subset, "fit": cmd_fit, "fit-index": cmd_fit_index, "laplace-inputs": cmd_laplace_inputs, "save": cmd_save, "tables": cmd_tables, "card": cmd_card}[
        args.cmd
    ](args)


if __name__ == "__main__":
    main()
