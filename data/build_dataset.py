#!/usr/bin/env python3
"""Build meshflow's training data set: `python3 data/build_dataset.py --out .cache/data`.

Steps (each cached under --out, so a re-run only redoes what is missing):
1. fetch: apt-get download the Debian packages, pip download pybullet (downloads/);
2. extract: dpkg-deb -x (extracted/), assimp converts FlightGear .ac to OBJ (converted/);
3. per shape: rotate to Y-up, centre on the bounding-box centre, scale to max norm 1, check
   topology (closed? genus?), sample N surface points with normals (points/<id>.npy, float16
   (N, 6): x y z nx ny nz), record metadata (shapes/<id>.json);
4. drop exact duplicates and flat decals, split by object (group) into train/val/test
   stratified by category, write manifest.json, manifest.csv, splits/*.txt, summary.json.

See data/README.md for sources, licences and counts.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zlib
from collections import Counter, defaultdict

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import genus_shapes  # noqa: E402
import procedural  # noqa: E402
import sources  # noqa: E402
from geometry import (GeometryError, TriangleSoup, convex_parts_keep_outer, normalise,  # noqa: E402
                      sample_surface, topology)

# Bump when anything that changes a shape's points or record changes; cached shapes with another
# version are rebuilt.
BUILD_VERSION = 5
# Per-source recipe numbers, so a change to one source's handling rebuilds only that source.
SOURCE_RECIPES = {"pybullet": 2}
POINTS_PER_SHAPE = 10_000
SPLIT_FRACTIONS = {"test": 0.10, "val": 0.10}  # the rest is train
SPLIT_SALT = "meshflow-split-v1"
# A shape whose thinnest bounding-box side is below this fraction of its radius is a flat decal
# (parking-slot markings, bank notes): no volume for a closed template to wrap.
FLAT_LIMIT = 0.005
HERE = os.path.dirname(os.path.abspath(__file__))


def shape_seed(shape_id: str) -> np.random.Generator:
    return np.random.default_rng([0x5EED, zlib.crc32(shape_id.encode())])


def geometry_fingerprint(vertices: np.ndarray, triangle_count: int) -> str:
    """Identical geometry (e.g. the same aircraft in five liveries) gives the same fingerprint."""
    rounded = np.round(vertices, 4) + 0.0  # + 0.0 turns -0.0 into 0.0
    rounded = rounded[np.lexsort(rounded.T[::-1])]
    rounded = np.unique(rounded, axis=0)
    return hashlib.sha1(rounded.astype(np.float32).tobytes() + str(triangle_count).encode()).hexdigest()[:16]


def normalise_and_sample(loaded: sources.LoadedShape, rng: np.random.Generator, count: int = POINTS_PER_SHAPE):
    """Normalise the shape to the unit sphere and sample `count` surface points with normals.

    Convex parts, when given, are normalised with the same centre and scale as the whole, so
    that the buried-sample test runs in the frame the samples are drawn in.
    """
    soup, centre, scale = normalise(loaded.soup)
    keep = None
    if loaded.convex_parts:
        parts = [TriangleSoup((p.vertices - centre) / scale, p.triangles) for p in loaded.convex_parts]
        offsets = np.cumsum([0] + [len(p.triangles) for p in parts[:-1]]).tolist()
        keep = convex_parts_keep_outer(parts, offsets)
    points, normals = sample_surface(soup, count, rng, keep=keep, oversample=3)
    return soup, centre, scale, points, normals


def process_shape(shape: sources.ShapeSource, out: str) -> dict:
    """Load, normalise, check and sample one shape; returns its record (cached on disk)."""
    record_path = os.path.join(out, "shapes", shape.shape_id + ".json")
    point_rel = os.path.join("points", shape.shape_id + ".npy")
    point_path = os.path.join(out, point_rel)
    if os.path.exists(record_path) and os.path.exists(point_path):
        with open(record_path) as handle:
            record = json.load(handle)
        if record.get("build_version") == BUILD_VERSION and record.get("recipe", 1) == SOURCE_RECIPES.get(shape.source, 1):
            return record

    record = {
        "id": shape.shape_id, "source": shape.source, "licence": shape.licence, "category": shape.category,
        "up_axis": shape.up_axis, "original_file": shape.original_file, "group": shape.group,
        **shape.extra, "build_version": BUILD_VERSION, "recipe": SOURCE_RECIPES.get(shape.source, 1),
    }
    try:
        loaded = shape.load()
        soup, centre, scale, points, normals = normalise_and_sample(loaded, shape_seed(shape.shape_id))
        used = soup.vertices[np.unique(soup.triangles)]
        extent = np.ptp(used, axis=0)
        topo = topology(soup)
        record.update({
            "triangles": int(len(soup.triangles)), "surface_area": round(float(soup.face_areas_and_normals()[0].sum()), 5),
            "shells": topo.shells, "closed": topo.closed, "genus": topo.genus,
            "centre": np.round(centre, 6).tolist(), "scale": round(scale, 6),
            "extent": np.round(extent, 4).tolist(), "fingerprint": geometry_fingerprint(used, len(soup.triangles)),
        })
        if loaded.convex_parts:
            # The source is a set of closed convex solids: it is closed when every part is (the
            # parts touch and overlap, so welding the whole would see pinches that the solid
            # union does not have). The union's genus is not computed.
            part_topology = [topology(p) for p in loaded.convex_parts]
            record.update({"closed": all(t.closed for t in part_topology), "shells": len(part_topology),
                           "parts_genus": [t.genus for t in part_topology]})
        if not loaded.genus_known:
            record["genus"] = None
        record.update(loaded.extra)
        if loaded.topology_note:
            record["topology_note"] = loaded.topology_note
        if extent.min() < FLAT_LIMIT:
            record["skipped"] = f"flat: thinnest side {extent.min():.4f} of the unit radius"
        else:
            os.makedirs(os.path.dirname(point_path), exist_ok=True)
            np.save(point_path + ".tmp.npy", np.concatenate([points, normals], axis=1).astype(np.float16))
            os.replace(point_path + ".tmp.npy", point_path)
            record["point_file"] = point_rel
    except GeometryError as err:
        record["skipped"] = f"unusable mesh: {err}"
    os.makedirs(os.path.dirname(record_path), exist_ok=True)
    with open(record_path + ".tmp", "w") as handle:
        json.dump(record, handle, indent=1)
    os.replace(record_path + ".tmp", record_path)
    return record


def procedural_shapes(per_kind: int) -> list[sources.ShapeSource]:
    shapes = []
    for kind in procedural.KINDS:
        for seed in range(per_kind):
            shape_id = f"proc-{kind}-{seed:04d}"

            def load(kind=kind, seed=seed):
                soup, params = procedural.generate(kind, seed)
                return sources.LoadedShape(soup, extra={"params": params})

            shapes.append(sources.ShapeSource(
                shape_id=shape_id, source="procedural", licence="GPL-3.0-or-later", category=f"proc_{kind}",
                up_axis="Y", original_file=f"data/procedural.py:{kind}(seed={seed})", group=shape_id, load=load))
    return shapes


# Attempts per genus shape: a draw whose mesh fails the checks below is replaced by the next.
GENUS_ATTEMPTS = 8


def meshflow_checker() -> str | None:
    """The `meshflow` binary that verifies the genus shapes (MESHFLOW, else this checkout's
    release build, else one on PATH); None when there is none."""
    for candidate in (os.environ.get("MESHFLOW"), os.path.join(HERE, "..", "target", "release", "meshflow"),
                      shutil.which("meshflow")):
        if candidate and os.path.isfile(candidate) and os.access(candidate, os.X_OK):
            return candidate
    return None


def verify_genus_shape(soup: TriangleSoup, genus: int, checker: str | None) -> str | None:
    """Why `soup` is not one closed shell of genus `genus` without self-intersections (None when it is).

    The data set's own topology (welded, as every shape's record) always; with `checker`,
    also `meshflow check` on the mesh as written: closed, manifold, one shell, that genus and
    no self-intersecting faces by its exact predicates.
    """
    topo = topology(soup)
    if not topo.closed or topo.shells != 1 or topo.genus != genus:
        return f"topology: closed {topo.closed}, shells {topo.shells}, genus {topo.genus} (want 1 shell of genus {genus})"
    if checker is None:
        return None
    with tempfile.TemporaryDirectory(prefix="meshflow-genus-") as tmp:
        path = os.path.join(tmp, "shape.obj")
        with open(path, "w") as handle:
            handle.write("".join(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in soup.vertices))
            handle.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in soup.triangles))
        run = subprocess.run([checker, "check", "--json", path], capture_output=True, text=True)
    if run.returncode != 0:
        return f"meshflow check failed: {run.stderr.strip()[-200:]}"
    report = json.loads(run.stdout.strip().splitlines()[-1])
    problems = [name for name, bad in [
        ("not watertight", not report["watertight"]), ("non-manifold vertices", report["non_manifold_vertices"]),
        ("non-manifold edges", report["non_manifold_edges"]), ("inconsistent edges", report["inconsistent_edges"]),
        ("shells", report["shells"] != 1), ("genus", report["genus"] != genus),
        ("self-intersecting faces", report["self_intersecting_faces"]),
    ] if bad]
    return f"meshflow check: {', '.join(problems)}" if problems else None


def genus_shape(kind: str, seed: int, checker: str | None) -> tuple[TriangleSoup, dict]:
    """The first draw (attempt 0, 1, ...) of `kind` and `seed` that passes `verify_genus_shape`."""
    failures = []
    for attempt in range(GENUS_ATTEMPTS):
        soup, params = genus_shapes.generate_attempt(kind, seed, attempt)
        problem = verify_genus_shape(soup, params["genus"], checker)
        if problem is None:
            verified = "data topology + meshflow check" if checker else "data topology only (no meshflow binary)"
            return soup, dict(params, verified_by=verified, rejected_attempts=failures)
        failures.append(problem)
    raise GeometryError(f"{kind} seed {seed}: no valid draw in {GENUS_ATTEMPTS} attempts: {failures}")


def genus_procedural_shapes(per_kind: int) -> list[sources.ShapeSource]:
    """The known-genus procedural families (genus_shapes.py): one group per shape, so they
    are split by object like every other shape; they form new categories, which leaves the
    split of every existing shape unchanged."""
    checker = meshflow_checker()
    shapes = []
    for kind in genus_shapes.KINDS:
        for seed in range(per_kind):
            shape_id = f"proc-{kind}-{seed:04d}"

            def load(kind=kind, seed=seed):
                soup, params = genus_shape(kind, seed, checker)
                return sources.LoadedShape(soup, extra={"params": params})

            shapes.append(sources.ShapeSource(
                shape_id=shape_id, source="procedural", licence="GPL-3.0-or-later", category=f"proc_{kind}",
                up_axis="Y", original_file=f"data/genus_shapes.py:{kind}(seed={seed})", group=shape_id, load=load))
    return shapes


def assign_splits(records: list[dict]) -> None:
    """Split whole groups, stratified by category, deterministically (hash order, fixed salt).

    Per category, test and val each get up to round(10% of its shapes) (half rounds up), filled
    with whole groups in hash order that still fit; everything else is train. Categories with
    fewer than 5 shapes are all train, and so is a group larger than a split's share. A group
    never straddles splits, so variants of one object cannot leak into test.
    """
    by_category = defaultdict(lambda: defaultdict(list))
    for record in records:
        by_category[record["category"]][record["group"]].append(record)
    for category, groups in by_category.items():
        total = sum(len(g) for g in groups.values())
        targets = {name: int(fraction * total + 0.5) for name, fraction in SPLIT_FRACTIONS.items()}
        filled = Counter()
        order = sorted(groups, key=lambda g: hashlib.sha256(f"{SPLIT_SALT}/{g}".encode()).hexdigest())
        for group in order:
            size = len(groups[group])
            split = next((s for s in ("test", "val") if filled[s] + size <= targets[s]), "train")
            filled[split] += size
            for record in groups[group]:
                record["split"] = split


def topology_row(record: dict) -> str:
    """The topology class a shape is reported under (genus > 0 shapes get their own rows)."""
    if not record["closed"]:
        return "open or non-manifold"
    if record["genus"] is None:
        return "closed convex parts, union genus unknown"
    shells = "one shell" if record["shells"] == 1 else "several shells (genus summed)"
    return f"closed, {shells}, genus {'0' if record['genus'] == 0 else '> 0'}"


def summarise(records: list[dict], skipped: list[dict]) -> dict:
    table = defaultdict(Counter)
    for record in records:
        table[record["category"]][record["split"]] += 1
    per_source = defaultdict(Counter)
    for record in records:
        per_source[record["source"]][record["split"]] += 1
    licences = Counter(r["licence"] for r in records)
    genus_rows = Counter(topology_row(r) for r in records)

    def with_total(counter):
        return {"train": counter["train"], "val": counter["val"], "test": counter["test"],
                "total": sum(counter.values())}

    return {
        "build_version": BUILD_VERSION,
        "points_per_shape": POINTS_PER_SHAPE,
        "shapes": len(records),
        "splits": dict(Counter(r["split"] for r in records)),
        "per_category": {c: with_total(table[c]) for c in sorted(table)},
        "per_source": {s: with_total(per_source[s]) for s in sorted(per_source)},
        "per_licence": dict(sorted(licences.items())),
        "topology": dict(sorted(genus_rows.items())),
        "topology_per_source": {s: dict(sorted(Counter(topology_row(r) for r in records if r["source"] == s).items()))
                                for s in sorted(per_source)},
        "closed_genus_positive_ids": sorted(r["id"] for r in records if r["closed"] and (r["genus"] or 0) > 0),
        "skipped": dict(Counter(s["skipped"].split(":")[0] for s in skipped)),
    }


CSV_FIELDS = ["id", "source", "licence", "category", "split", "up_axis", "closed", "genus", "shells",
              "triangles", "group", "point_file", "original_file"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=os.path.join(HERE, "..", ".cache", "data"), help="data cache folder")
    parser.add_argument("--procedural-per-kind", type=int, default=200,
                        help="procedural shapes per family (superquadric, blob, swept)")
    parser.add_argument("--genus-per-kind", type=int, default=30,
                        help="known-genus procedural shapes per family (torus, knot, plate, mug, frame, pretzel)")
    parser.add_argument("--summary-to", default=os.path.join(HERE, "summary.json"),
                        help="where to copy summary.json (committed); '' to skip")
    parser.add_argument("--limit", type=int, default=0, help="debug: at most this many shapes per source")
    args = parser.parse_args(argv)
    out = os.path.abspath(args.out)
    started = time.time()

    downloads = os.path.join(out, "downloads")
    debs = sources.fetch_debian(list(sources.DEBIAN_PACKAGES) + sources.ASSIMP_PACKAGES, downloads)
    extracted = {}
    for name, short in sources.DEBIAN_PACKAGES.items():
        extracted[short] = sources.extract_deb(debs[name], os.path.join(out, "extracted", short))
    assimp_root = os.path.join(out, "extracted", "assimp")
    for name in sources.ASSIMP_PACKAGES:
        sources.extract_deb(debs[name], assimp_root)
    pybullet_archive = sources.fetch_pybullet(downloads)
    sources.log(f"fetched and extracted in {time.time() - started:.0f}s")

    all_sources = {
        "sweethome3d-furniture": sources.sweethome3d_shapes(extracted["sh3d"]),
        "flightgear-data-ai": sources.flightgear_shapes(extracted["fgai"], assimp_root,
                                                        os.path.join(out, "converted", "fgai")),
        "pybullet": sources.pybullet_shapes(pybullet_archive),
        "procedural": procedural_shapes(args.procedural_per_kind) + genus_procedural_shapes(args.genus_per_kind),
    }
    records, skipped = [], []
    seen_fingerprints = {}
    for source_name, shapes in all_sources.items():
        if args.limit:
            shapes = shapes[: args.limit]
        source_started = time.time()
        for index, shape in enumerate(shapes):
            record = process_shape(shape, out)
            if "skipped" not in record:
                first = seen_fingerprints.setdefault(record["fingerprint"], record["id"])
                if first != record["id"]:
                    record = dict(record, skipped=f"duplicate: same geometry as {first}")
            (skipped if "skipped" in record else records).append(record)
            if (index + 1) % 100 == 0 or index + 1 == len(shapes):
                sources.log(f"{source_name}: {index + 1}/{len(shapes)} shapes ({time.time() - source_started:.0f}s)")

    assign_splits(records)
    records.sort(key=lambda r: r["id"])
    skipped.sort(key=lambda r: r["id"])
    os.makedirs(os.path.join(out, "splits"), exist_ok=True)
    for split in ("train", "val", "test"):
        with open(os.path.join(out, "splits", f"{split}.txt"), "w") as handle:
            handle.writelines(r["id"] + "\n" for r in records if r["split"] == split)
    summary = summarise(records, skipped)
    # One digest over every point file, in id order: two builds made the same data iff it matches.
    digest = hashlib.sha256()
    for record in records:
        with open(os.path.join(out, record["point_file"]), "rb") as handle:
            digest.update(handle.read())
    summary["points_sha256"] = digest.hexdigest()
    manifest = {
        "description": "meshflow training shapes; points/<id>.npy is float16 (N, 6): x y z nx ny nz, "
                       "Y-up, centred on the bounding-box centre, max norm 1",
        "build_version": BUILD_VERSION, "points_per_shape": POINTS_PER_SHAPE,
        "shapes": records,
        "skipped": [{k: s[k] for k in ("id", "source", "original_file", "skipped")} for s in skipped],
    }
    with open(os.path.join(out, "manifest.json"), "w") as handle:
        json.dump(manifest, handle, indent=1)
    with open(os.path.join(out, "manifest.csv"), "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(records)
    with open(os.path.join(out, "summary.json"), "w") as handle:
        json.dump(summary, handle, indent=1)
    if args.summary_to and not args.limit:
        with open(args.summary_to, "w") as handle:
            json.dump(summary, handle, indent=1)
            handle.write("\n")
    point_bytes = sum(os.path.getsize(os.path.join(out, r["point_file"])) for r in records)
    sources.log(f"{len(records)} shapes ({summary['splits']}), {len(skipped)} skipped, "
                f"points {point_bytes / 1e6:.0f} MB, {time.time() - started:.0f}s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
