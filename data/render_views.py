"""Render 3D-R2N2-style views of every data-set shape, headless with the bpy module.

    .venv/bin/python data/render_views.py [--data .cache/data] [--train-views 4] [--limit N]

For each shape of manifest.json: the source mesh (loaded by data/sources.py exactly as the
point builder loads it), normalised with the shape's own centre/scale from shapes/<id>.json
(the frame of points/<id>.npy: Y-up, max norm 1), rendered by Workbench at 137×137 RGBA
(alpha = mask) with a neutral grey material and studio light. Cameras follow 3D-R2N2: a
random azimuth, elevation in [25°, 30°], a fixed distance, looking at the origin.

Train shapes get --train-views random views (seeded by the shape id); val and test shapes one
view each with a fixed seed. Test renders are for evaluation only (the SVR trainer reads the
train and val splits). Output, under <data>/renders/:
  <id>/<NN>.png, <id>/cameras.json   (azimuth/elevation in degrees in the data's Y-up frame,
                                      distance, lens, seed, view index)
  <split>.npy   uint8 (V, 137, 137, 4) all views of a split, RGBA, in index order
  <split>.json  [{"id", "view"}] for the rows of <split>.npy
  summary.json  counts and the measured time per render
A shape whose cameras.json exists (same settings) is skipped, so a rerun only packs.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import zlib

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bpy  # noqa: E402

import build_dataset  # noqa: E402
import sources  # noqa: E402

SIZE = 137
ELEVATION_RANGE = (25.0, 30.0)
# 35 mm lens on a 32 mm sensor (49.1° field of view, Blender's default camera and R2N2's
# renderer); at this distance the unit sphere fills ~86 % of the frame from any direction.
LENS_MM = 35.0
SENSOR_MM = 32.0
DISTANCE = 2.6
RENDER_VERSION = 1


def all_shape_sources(out: str) -> dict[str, sources.ShapeSource]:
    """Every shape source by id, built as data/build_dataset.py builds them (cached downloads)."""
    downloads = os.path.join(out, "downloads")
    debs = sources.fetch_debian(list(sources.DEBIAN_PACKAGES) + sources.ASSIMP_PACKAGES, downloads)
    extracted = {short: sources.extract_deb(debs[name], os.path.join(out, "extracted", short))
                 for name, short in sources.DEBIAN_PACKAGES.items()}
    assimp_root = os.path.join(out, "extracted", "assimp")
    for name in sources.ASSIMP_PACKAGES:
        sources.extract_deb(debs[name], assimp_root)
    shapes = (sources.sweethome3d_shapes(extracted["sh3d"])
              + sources.flightgear_shapes(extracted["fgai"], assimp_root, os.path.join(out, "converted", "fgai"))
              + sources.pybullet_shapes(sources.fetch_pybullet(downloads))
              + build_dataset.procedural_shapes(200))
    return {s.shape_id: s for s in shapes}


def setup_scene() -> tuple[bpy.types.Scene, bpy.types.Object]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = SIZE
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.image_settings.color_depth = "8"
    scene.display_settings.display_device = "sRGB"
    scene.view_settings.view_transform = "Standard"
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "SINGLE"
    shading.single_color = (0.7, 0.7, 0.7)
    scene.display.render_aa = "8"
    camera_data = bpy.data.cameras.new("camera")
    camera_data.lens = LENS_MM
    camera_data.sensor_width = SENSOR_MM
    camera_data.clip_start, camera_data.clip_end = 0.05, 20.0
    camera = bpy.data.objects.new("camera", camera_data)
    scene.collection.objects.link(camera)
    scene.camera = camera
    return scene, camera


def to_blender(yup: np.ndarray) -> np.ndarray:
    """Data frame (Y-up) → Blender (Z-up): (x, y, z) → (x, -z, y)."""
    return np.stack([yup[:, 0], -yup[:, 2], yup[:, 1]], axis=1)


def camera_position_yup(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Camera on the sphere of radius DISTANCE: azimuth about +Y from +Z towards +X."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    return DISTANCE * np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])


def place_camera(camera, azimuth: float, elevation: float) -> None:
    from mathutils import Vector
    position = Vector(to_blender(camera_position_yup(azimuth, elevation)[None])[0].tolist())
    camera.location = position
    camera.rotation_euler = (-position).to_track_quat("-Z", "Y").to_euler()


def build_object(scene, vertices_yup: np.ndarray, triangles: np.ndarray):
    mesh = bpy.data.meshes.new("shape")
    mesh.vertices.add(len(vertices_yup))
    mesh.vertices.foreach_set("co", to_blender(vertices_yup).astype(np.float32).ravel())
    mesh.loops.add(triangles.size)
    mesh.loops.foreach_set("vertex_index", triangles.astype(np.int32).ravel())
    mesh.polygons.add(len(triangles))
    mesh.polygons.foreach_set("loop_start", np.arange(0, triangles.size, 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    obj = bpy.data.objects.new("shape", mesh)
    scene.collection.objects.link(obj)
    return obj


def views_for(record: dict, train_views: int) -> list[dict]:
    split = record["split"]
    count = train_views if split == "train" else 1
    # Seeded by the id (crc32, stable across runs); val/test views are fixed by construction.
    seed = zlib.crc32(f"render:{record['id']}".encode())
    rng = np.random.default_rng(seed)
    views = []
    for view in range(count):
        views.append({"view": view, "azimuth": round(float(rng.uniform(0.0, 360.0)), 4),
                      "elevation": round(float(rng.uniform(*ELEVATION_RANGE)), 4),
                      "distance": DISTANCE, "lens_mm": LENS_MM, "sensor_mm": SENSOR_MM, "seed": seed})
    return views


def render_shape(scene, camera, record: dict, shape: sources.ShapeSource, folder: str, views: list[dict]) -> int:
    loaded = shape.load()
    centre = np.asarray(record["centre"], dtype=np.float64)
    vertices = (loaded.soup.vertices - centre) / float(record["scale"])
    obj = build_object(scene, vertices, loaded.soup.triangles)
    os.makedirs(folder, exist_ok=True)
    try:
        for view in views:
            place_camera(camera, view["azimuth"], view["elevation"])
            scene.render.filepath = os.path.join(folder, f"{view['view']:02d}.png")
            bpy.ops.render.render(write_still=True)
    finally:
        mesh = obj.data
        bpy.data.objects.remove(obj)
        bpy.data.meshes.remove(mesh)
    return len(views)


def pack(out_dir: str, records: list[dict], split: str) -> int:
    rows, index = [], []
    for record in records:
        if record["split"] != split:
            continue
        folder = os.path.join(out_dir, record["id"])
        with open(os.path.join(folder, "cameras.json")) as handle:
            cameras = json.load(handle)
        for view in cameras["views"]:
            image = bpy.data.images.load(os.path.join(folder, f"{view['view']:02d}.png"))
            pixels = np.empty(SIZE * SIZE * 4, dtype=np.float32)
            image.pixels.foreach_get(pixels)
            bpy.data.images.remove(image)
            # Blender's pixel rows run bottom to top; stored top to bottom like the PNG.
            rgba = np.flipud(pixels.reshape(SIZE, SIZE, 4))
            rows.append(np.clip(np.round(rgba * 255.0), 0, 255).astype(np.uint8))
            index.append({"id": record["id"], "view": view["view"]})
    np.save(os.path.join(out_dir, f"{split}.npy.tmp.npy"), np.stack(rows) if rows else np.zeros((0, SIZE, SIZE, 4), np.uint8))
    os.replace(os.path.join(out_dir, f"{split}.npy.tmp.npy"), os.path.join(out_dir, f"{split}.npy"))
    with open(os.path.join(out_dir, f"{split}.json"), "w") as handle:
        json.dump(index, handle)
    return len(rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=os.path.join(HERE, "..", ".cache", "data"))
    parser.add_argument("--out", default="", help="render folder (default <data>/renders)")
    parser.add_argument("--train-views", type=int, default=4)
    parser.add_argument("--limit", type=int, default=0, help="debug: at most this many shapes per split")
    parser.add_argument("--splits", default="test,val,train", help="render order")
    args = parser.parse_args(argv)
    out = os.path.abspath(args.data)
    with open(os.path.join(out, "manifest.json")) as handle:
        records = json.load(handle)["shapes"]
    out_dir = os.path.abspath(args.out) if args.out else os.path.join(out, "renders")
    os.makedirs(out_dir, exist_ok=True)
    by_id = None
    scene, camera = setup_scene()
    started, rendered, render_seconds = time.time(), 0, 0.0
    splits = args.splits.split(",")
    chosen = []
    for split in splits:
        of_split = [r for r in records if r["split"] == split]
        chosen += of_split[: args.limit] if args.limit else of_split
    for number, record in enumerate(chosen):
        folder = os.path.join(out_dir, record["id"])
        views = views_for(record, args.train_views)
        camera_file = os.path.join(folder, "cameras.json")
        wanted = {"render_version": RENDER_VERSION, "id": record["id"], "split": record["split"], "views": views}
        if os.path.exists(camera_file):
            with open(camera_file) as handle:
                if json.load(handle) == wanted:
                    continue
        if by_id is None:
            by_id = all_shape_sources(out)
        shape_started = time.time()
        rendered += render_shape(scene, camera, record, by_id[record["id"]], folder, views)
        render_seconds += time.time() - shape_started
        with open(camera_file + ".tmp", "w") as handle:
            json.dump(wanted, handle, indent=1)
        os.replace(camera_file + ".tmp", camera_file)
        if (number + 1) % 50 == 0:
            print(f"renders: {number + 1}/{len(chosen)} shapes, {rendered} views, "
                  f"{render_seconds / max(rendered, 1):.3f}s per view (load included)", flush=True)
    counts = {split: pack(out_dir, [r for r in chosen], split) for split in splits}
    summary = {"render_version": RENDER_VERSION, "size": SIZE, "train_views": args.train_views,
               "elevation_range": ELEVATION_RANGE, "distance": DISTANCE, "lens_mm": LENS_MM,
               "views": counts, "rendered_now": rendered,
               "seconds_per_view_now": round(render_seconds / rendered, 4) if rendered else None,
               "seconds": round(time.time() - started, 1)}
    with open(os.path.join(out_dir, "summary.json"), "w") as handle:
        json.dump(summary, handle, indent=1)
    print(f"renders: {summary}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]))
