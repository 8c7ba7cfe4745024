"""Write the demo's sample: a real object from the data set's TEST split (never trained on).

    .cache/venv-data/bin/python blend-scenes/samples/make_demo_sample.py

Writes, next to this script,
- vase.ply: the data set's 10,000 surface points with normals of `sh3d-scopia-vase1`
  (binary little-endian float32 PLY), exactly the points the data set holds;
- vase_gt.obj: its ground-truth mesh in the same normalised frame (unit sphere, Y-up), welded,
  produced by the data pipeline's own loader and `normalise`, so the two cannot drift apart.

Needs `make data` to have run (.cache/data/). numpy only.
"""
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "data"))

import sources  # noqa: E402
from geometry import TriangleSoup, normalise  # noqa: E402

SHAPE_ID = "sh3d-scopia-vase1"
DATA = os.path.join(ROOT, ".cache", "data")
# Welding tolerance, relative to the unit radius: the OBJ's duplicated seam vertices coincide.
WELD_TOLERANCE = 1e-6


def shape_record(manifest_path: str) -> dict:
    with open(manifest_path) as handle:
        manifest = json.load(handle)
    for record in manifest["shapes"]:
        if record["id"] == SHAPE_ID:
            return record
    raise SystemExit(f"{SHAPE_ID} is not in {manifest_path}; run `make data`")


def weld(soup: TriangleSoup, tolerance: float) -> TriangleSoup:
    """Merge coincident vertices (as data/geometry.topology does) and drop unused ones."""
    keys = np.round(soup.vertices / tolerance).astype(np.int64)
    _, first, remap = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    tris = remap.reshape(-1)[soup.triangles]
    keep = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    tris = tris[keep]
    used, compact = np.unique(tris, return_inverse=True)
    return TriangleSoup(soup.vertices[first][used], compact.reshape(-1, 3))


def write_ply(path: str, points: np.ndarray, normals: np.ndarray) -> None:
    data = np.concatenate([points, normals], axis=1).astype("<f4")
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"comment {SHAPE_ID}: Vase by Scopia, CC-BY-3.0, Sweet Home 3D furniture library\n"
              f"element vertex {len(data)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\nend_header\n")
    with open(path, "wb") as handle:
        handle.write(header.encode("ascii"))
        handle.write(data.tobytes())


def write_obj(path: str, soup: TriangleSoup) -> None:
    with open(path, "w") as handle:
        handle.write(f"# {SHAPE_ID}: Vase by Scopia, CC-BY-3.0, Sweet Home 3D furniture library\n")
        handle.write("# ground truth, normalised to the unit sphere (Y-up), the frame of vase.ply\n")
        handle.writelines(f"v {x:.7f} {y:.7f} {z:.7f}\n" for x, y, z in soup.vertices)
        handle.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in soup.triangles)


def mean_nearest_distance(points: np.ndarray, soup: TriangleSoup) -> float:
    """Mean distance from each point to the nearest point of a dense sampling of the mesh."""
    rng = np.random.default_rng(0)
    areas, _ = soup.face_areas_and_normals()
    faces = rng.choice(len(areas), size=200_000, p=areas / areas.sum())
    r1, r2 = rng.random((2, len(faces)))
    s = np.sqrt(r1)
    a, b, c = (soup.vertices[soup.triangles[faces, k]] for k in range(3))
    dense = (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c
    best = np.full(len(points), np.inf)
    for start in range(0, len(dense), 20_000):
        chunk = dense[start:start + 20_000]
        d2 = ((points[:, None, :] - chunk[None, :, :]) ** 2).sum(-1).min(axis=1)
        best = np.minimum(best, d2)
    return float(np.sqrt(best).mean())


def main() -> int:
    record = shape_record(os.path.join(DATA, "manifest.json"))
    if record.get("split") != "test":
        raise SystemExit(f"{SHAPE_ID} is in the {record.get('split')!r} split, not test")
    cloud = np.load(os.path.join(DATA, record["point_file"])).astype(np.float64)
    points, normals = cloud[:, :3], cloud[:, 3:]

    shapes = {s.shape_id: s for s in sources.sweethome3d_shapes(os.path.join(DATA, "extracted", "sh3d"))}
    soup, _, _ = normalise(shapes[SHAPE_ID].load().soup)
    if len(soup.triangles) != record["triangles"]:
        raise SystemExit(f"{SHAPE_ID}: {len(soup.triangles)} triangles, the manifest says {record['triangles']}")
    welded = weld(soup, WELD_TOLERANCE)

    # The mesh is sampled at 200,000 points (spacing ~7e-3 on this surface), so points lying on
    # it measure ~3.7e-3 on average; a point cloud of another frame or shape measures > 1e-2.
    distance = mean_nearest_distance(points, welded)
    print(f"{SHAPE_ID}: {len(points)} points, GT {len(welded.vertices)} vertices {len(welded.triangles)} faces, "
          f"mean point-to-GT distance {distance:.2e}")
    if distance > 5e-3:
        raise SystemExit(f"points and ground truth disagree: mean nearest distance {distance:.2e}")
    write_ply(os.path.join(HERE, "vase.ply"), points, normals)
    write_obj(os.path.join(HERE, "vase_gt.obj"), welded)
    return 0


if __name__ == "__main__":
    sys.exit(main())
