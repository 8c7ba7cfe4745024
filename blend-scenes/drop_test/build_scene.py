"""Build the paper's rubber drop-test scene and save it as a .blend.

    .venv/bin/python blend-scenes/drop_test/build_scene.py OUT.blend [--mesh FILE] [--bake] [--render DIR]
    blender -b --factory-startup -P blend-scenes/drop_test/build_scene.py -- OUT.blend [...]

The scene is exactly what the add-on's drop-test operator builds (this script loads the
add-on's own `droptest` package from the source tree): a floor plane with a Collision
modifier and, raised above it, a soft-body copy of the mesh (pull 0.9, push 0.9,
bending 10, no goal, self collision), a fixed frame range, a camera and a sun. Without
--mesh the body is an icosphere of 642 vertices. --bake steps every frame so the
saved file carries the simulation in its point cache; otherwise play it in Blender.
--render DIR also renders a few frames of the drop (Workbench) as PNGs.
"""
import argparse
import importlib.util
import os
import sys

import bpy
import bmesh

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def load_droptest():
    """The add-on's `droptest` package, loaded from its folder (it imports only itself)."""
    folder = os.path.join(REPO, "addon", "droptest")
    spec = importlib.util.spec_from_file_location("droptest", os.path.join(folder, "__init__.py"),
                                                  submodule_search_locations=[folder])
    module = importlib.util.module_from_spec(spec)
    sys.modules["droptest"] = module
    spec.loader.exec_module(module)
    return module


def script_arguments():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("output", help="path of the .blend to write")
    parser.add_argument("--mesh", help="OBJ, PLY or STL file to drop instead of the sample sphere")
    parser.add_argument("--frames", type=int, default=72, help="frames at 24 fps (default 72)")
    parser.add_argument("--bake", action="store_true", help="simulate every frame before saving")
    parser.add_argument("--render", metavar="DIR", help="also render frames (Workbench) as PNGs into DIR")
    parser.add_argument("--render-frames", default="1,18,21,24,30,72",
                        help="comma-separated frames to render (default 1,18,21,24,30,72)")
    return parser.parse_args(argv)


def import_mesh(path):
    extension = os.path.splitext(path)[1].lower()
    importers = {".obj": bpy.ops.wm.obj_import, ".ply": bpy.ops.wm.ply_import, ".stl": bpy.ops.wm.stl_import}
    if extension not in importers:
        raise SystemExit(f"error: cannot import {path}: use .obj, .ply or .stl")
    if not os.path.isfile(path):
        raise SystemExit(f"error: cannot read {path}: no such file")
    importers[extension](filepath=path)
    meshes = [obj for obj in bpy.context.selected_objects if obj.type == "MESH"]
    if not meshes:
        raise SystemExit(f"error: {path} holds no mesh")
    return meshes[0]


def sample_sphere():
    mesh = bpy.data.meshes.new("sample sphere")
    bm = bmesh.new()
    bmesh.ops.create_icosphere(bm, subdivisions=4, radius=1.0)  # 642 vertices
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new("sample sphere", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def parse_frames(text, frame_count):
    try:
        frames = sorted({int(part) for part in text.split(",") if part.strip()})
    except ValueError:
        raise SystemExit(f"error: --render-frames must be comma-separated integers, got {text!r}")
    bad = [frame for frame in frames if not 1 <= frame <= frame_count]
    if bad:
        raise SystemExit(f"error: frames {bad} are outside 1-{frame_count}")
    return frames


def render_frame(scene, frame, path):
    """A Workbench still of one (already simulated) frame: fast and software-only."""
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    scene.render.resolution_x, scene.render.resolution_y = 640, 360
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.frame_set(frame)
    scene.render.filepath = os.path.abspath(path)
    os.makedirs(os.path.dirname(scene.render.filepath), exist_ok=True)
    bpy.ops.render.render(write_still=True)


def main():
    args = script_arguments()
    droptest = load_droptest()
    from droptest import scene as drop_scene

    bpy.ops.wm.read_factory_settings(use_empty=True)
    settings = droptest.DropTestSettings(frame_count=args.frames)
    settings.validate()
    context = bpy.context
    source = import_mesh(args.mesh) if args.mesh else sample_sphere()
    try:
        mesh = drop_scene.world_mesh_copy(context, source, f"{source.name} drop")
    except ValueError as error:
        raise SystemExit(f"error: {error}")
    # The source is only the mesh's origin here; the saved file holds the drop scene alone.
    label = source.name if args.mesh else "sphere"
    source_mesh = source.data
    bpy.data.objects.remove(source)
    if source_mesh.users == 0:
        bpy.data.meshes.remove(source_mesh)
    scene = context.scene
    scene.name = "Drop test"
    scene.frame_start = 1
    scene.frame_end = settings.frame_count
    scene.render.fps = settings.fps
    drop_scene.add_floor(scene, settings, "floor")
    drop_scene.add_camera_and_light(scene, "drop")
    body, scale, resolution = drop_scene.build_body(context, scene, mesh, settings, label)
    render_frames = parse_frames(args.render_frames, settings.frame_count) if args.render else []
    if args.bake or render_frames:
        # Frames must be stepped in order; the memory cache is saved with the file.
        for frame in range(1, settings.frame_count + 1):
            scene.frame_set(frame)
        for frame in render_frames:
            render_frame(scene, frame, os.path.join(args.render, f"drop_{frame:03d}.png"))
        scene.frame_set(1)
    output = os.path.abspath(args.output)
    os.makedirs(os.path.dirname(output), exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=output, compress=True)
    cache = body.modifiers["Softbody"].point_cache
    print(f"wrote {output}: body '{body.name}' ({resolution['vertex_count']} vertices), "
          f"frames 1-{settings.frame_count}, cache: {cache.info or 'not simulated'}")


if __name__ == "__main__":
    main()
