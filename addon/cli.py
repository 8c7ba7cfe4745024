# SPDX-License-Identifier: GPL-3.0-or-later
"""Headless Mesh Flow, through the installed extension's own operators.

    blender -b -P addon/cli.py -- check MESH [--json] [--report OUT.json]
    blender -b -P addon/cli.py -- reconstruct INPUT -o OUT.obj [--model PATH] [--template-level 4]
                                                [--fit [--time-budget S] [--iterations N]]
    blender -b -P addon/cli.py -- image IMAGE -o OUT.obj [--svr-model PATH] [--model PATH]
    blender -b -P addon/cli.py -- droptest MESH [--reference MESH] [--frames N] [--report OUT.json]
    blender -b -P addon/cli.py -- render INPUT [INPUT ...] -o OUT.png [--reconstruct --model PATH]

The same works with the pip `bpy` module: `python addon/cli.py -- check MESH`. Arguments
after `--` are ours. The extension must be installed in the Blender profile (or pass
`--install dist/meshflow-X.zip`); this script enables it and calls `bpy.ops.meshflow.*`,
never the add-on's modules directly. Exit codes: 0 when the input was read and the job
ran, 1 when the job itself failed (including a drop test whose verdict is FAIL), 2 for unusable
arguments or input.

`check` and `droptest` look at a mesh file as Blender imports it, which is what a scene
would simulate: Blender's STL importer merges duplicate vertices, so an STL triangle soup
arrives welded. `target/release/meshflow check` reads the file exactly as stored.
"""
import argparse
import json
import math
import os
import sys
import tempfile

import bpy

MESH_IMPORTERS = {".obj": "obj_import", ".ply": "ply_import", ".stl": "stl_import"}
MESH_EXPORTERS = {".obj": "obj_export", ".ply": "ply_export", ".stl": "stl_export"}


class CliError(Exception):
    def __init__(self, message, code=2):
        super().__init__(message)
        self.code = code


def parse(argv):
    parser = argparse.ArgumentParser(prog="blender -b -P addon/cli.py --", description=__doc__.split("\n\n")[0])
    parser.add_argument("--install", metavar="ZIP", help="install this extension zip into the profile first")
    sub = parser.add_subparsers(dest="command", required=True)

    check = sub.add_parser("check", help="check a mesh file (as Blender imports it)")
    check.add_argument("mesh")
    check.add_argument("--json", action="store_true", help="print the report as one JSON object")
    check.add_argument("--report", help="also write the JSON report to this file")
    check.add_argument("--no-self-intersections", action="store_true", help="skip the self-intersection test")

    rec = sub.add_parser("reconstruct", help="reconstruct a manifold mesh from a point-cloud file")
    rec.add_argument("input", help="point cloud: .ply, .obj (vertices), .xyz or .npy")
    rec.add_argument("-o", "--output", required=True, help="output mesh: .obj (with the sphere UVs), .ply or .stl")
    rec.add_argument("--model", help="NMF model file (default: the add-on preference, else the shipped model)")
    rec.add_argument("--template-level", type=int, default=4)
    rec.add_argument("--tolerance", type=float, help="solver tolerance (default: the add-on preference)")
    rec.add_argument("--threads", type=int, help="native threads (default: the add-on preference)")
    rec.add_argument("--fit", action="store_true",
                     help="fit the flow to this cloud first (Fit to Points), then reconstruct")
    rec.add_argument("--time-budget", type=float, help="--fit: seconds of fitting (default: the add-on preference)")
    rec.add_argument("--iterations", type=int, help="--fit: most optimisation steps (default: the add-on preference)")

    img = sub.add_parser("image", help="reconstruct a manifold mesh from one image (PNG/JPEG; alpha is the mask)")
    img.add_argument("input", help="image: .png or .jpg")
    img.add_argument("-o", "--output", required=True, help="output mesh: .obj (with the sphere UVs), .ply or .stl")
    img.add_argument("--svr-model", help="single-view model file (default: the shipped svr-small)")
    img.add_argument("--model", help="NMF model file (default: the add-on preference, else the shipped model)")
    img.add_argument("--template-level", type=int, default=4)
    img.add_argument("--tolerance", type=float, help="solver tolerance (default: the add-on preference)")
    img.add_argument("--threads", type=int, help="native threads (default: the add-on preference)")

    drop = sub.add_parser("droptest", help="the paper's rubber soft-body drop test on a mesh file")
    drop.add_argument("mesh")
    drop.add_argument("--reference", help="a reference mesh (e.g. the ground truth) to compare the drop with")
    drop.add_argument("--frames", type=int)
    drop.add_argument("--vertex-budget", type=int, help="drop a remesh at this vertex count instead of the mesh itself")
    drop.add_argument("--report", help="JSON report path (the PNG plot goes beside it)")

    render = sub.add_parser("render", help="render meshes and point clouds side by side (a reconstruction beside its input)")
    render.add_argument("inputs", nargs="+", help="mesh or point files (.obj, .ply, .stl, .xyz, .npy)")
    render.add_argument("-o", "--output", required=True, help="PNG to write")
    render.add_argument("--reconstruct", action="store_true", help="reconstruct the first input and show the result beside it")
    render.add_argument("--model", help="NMF model file for --reconstruct")
    render.add_argument("--template-level", type=int, default=4)
    render.add_argument("--engine", choices=("workbench", "cycles", "eevee"), default="workbench")
    render.add_argument("--size", default="1200x600", help="WIDTHxHEIGHT in pixels")
    return parser.parse_args(argv)


def our_argv():
    return sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []


def enable_extension(install_zip):
    """Enable the installed Mesh Flow extension (installing `install_zip` first if given)
    and return its module name."""
    import addon_utils

    if install_zip:
        if not os.path.isfile(install_zip):
            raise CliError(f"--install: {install_zip} does not exist")
        bpy.ops.extensions.package_install_files(filepath=os.path.abspath(install_zip), repo="user_default",
                                                 enable_on_install=True)
    for name in bpy.context.preferences.addons.keys():
        if name.startswith("bl_ext.") and name.endswith(".meshflow"):
            return name
    for module in addon_utils.modules(refresh=True):
        if module.__name__.startswith("bl_ext.") and module.__name__.endswith(".meshflow"):
            if addon_utils.enable(module.__name__, default_set=True) is None:
                raise CliError(f"the Mesh Flow extension {module.__name__} is installed but failed to enable")
            return module.__name__
    raise CliError("the Mesh Flow extension is not installed in this Blender profile: install the zip "
                   "(Preferences > Get Extensions > Install from Disk) or pass --install dist/meshflow-X.zip")


def call(operator, **props):
    """Run one of our operators; an operator error becomes a CliError with its message."""
    try:
        result = operator(**props)
    except RuntimeError as error:
        raise CliError(str(error).strip().removeprefix("Error: "), code=1) from error
    if "FINISHED" not in result:
        raise CliError(f"{operator.idname_py()} did not finish ({', '.join(result)})", code=1)


def import_mesh(path):
    """Import a mesh file with Blender's own importer, coordinates unchanged, nothing merged."""
    extension = os.path.splitext(path)[1].lower()
    if extension not in MESH_IMPORTERS:
        raise CliError(f"unsupported mesh file type {extension!r} (expected {', '.join(MESH_IMPORTERS)})")
    if not os.path.isfile(path):
        raise CliError(f"cannot read {path}: no such file")
    before = set(bpy.data.objects)
    options = {"filepath": os.path.abspath(path), "forward_axis": "Y", "up_axis": "Z"}
    if extension == ".ply":
        options["merge_verts"] = False
    try:
        getattr(bpy.ops.wm, MESH_IMPORTERS[extension])(**options)
    except RuntimeError as error:
        raise CliError(f"cannot read {path}: {error}") from error
    new = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    if not new:
        raise CliError(f"cannot read {path}: no mesh in the file")
    obj = new[0]
    for other in bpy.context.view_layer.objects:
        other.select_set(other is obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def run_check(args):
    import_mesh(args.mesh)
    path = args.report or os.path.join(tempfile.mkdtemp(prefix="meshflow-"), "check.json")
    call(bpy.ops.meshflow.check, report_path=path, self_intersections=not args.no_self_intersections)
    with open(path, encoding="utf-8") as report_file:
        report = json.load(report_file)
    if args.json:
        print(json.dumps(report))
    else:
        verdict = "soft-body ready" if report.get("soft_body_ready") else "NOT soft-body ready"
        print(f"{args.mesh}: {report.get('vertices')} vertices, {report.get('faces')} faces, {verdict}")
        for reason in report.get("reasons", []):
            print(f"  - {reason}")


def apply_preferences(args, module):
    """Command-line overrides of the add-on preferences the operators read."""
    prefs = bpy.context.preferences.addons[module].preferences
    if args.model:
        prefs.model_path = os.path.abspath(args.model)
    if args.tolerance is not None:
        prefs.solver_tolerance = args.tolerance
    if args.threads is not None:
        prefs.threads = args.threads


def output_extension(args):
    extension = os.path.splitext(args.output)[1].lower()
    if extension not in MESH_EXPORTERS:
        raise CliError(f"unsupported output type {extension!r} (expected {', '.join(MESH_EXPORTERS)})")
    return extension


def export_active(args, extension):
    """Write the operator's new (active, selected) object and say whether it is certified."""
    obj = bpy.context.view_layer.objects.active
    options = {"filepath": os.path.abspath(args.output), "export_selected_objects": True,
               "forward_axis": "Y", "up_axis": "Z"}
    if extension == ".obj":
        options.update(export_uv=True, export_materials=False, export_normals=False)
    elif extension == ".ply":
        # PLY stores UVs and normals per vertex, so writing them would split the closed
        # shell along the UV seam; the mesh must arrive as welded as it was made.
        options.update(export_uv=False, export_normals=False)
    os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
    getattr(bpy.ops.wm, MESH_EXPORTERS[extension])(**options)
    certified = bool(obj.get("meshflow_certified"))
    print(f"{args.output}: {len(obj.data.vertices)} vertices, {len(obj.data.polygons)} faces, "
          + ("certified manifold" if certified else "NOT certified"))


def run_reconstruct(args, module):
    extension = output_extension(args)
    apply_preferences(args, module)
    props = {"filepath": os.path.abspath(args.input), "template_level": args.template_level}
    if args.fit:
        if args.time_budget is not None:
            props["time_budget"] = args.time_budget
        if args.iterations is not None:
            props["iterations"] = args.iterations
        call(bpy.ops.meshflow.fit, **props)
    else:
        if args.time_budget is not None or args.iterations is not None:
            raise CliError("--time-budget and --iterations need --fit")
        call(bpy.ops.meshflow.reconstruct, **props)
    export_active(args, extension)


def run_image(args, module):
    extension = output_extension(args)
    apply_preferences(args, module)
    call(bpy.ops.meshflow.reconstruct_image, filepath=os.path.abspath(args.input),
         svr_model=os.path.abspath(args.svr_model) if args.svr_model else "", template_level=args.template_level)
    export_active(args, extension)


def run_droptest(args):
    if args.reference:
        reference = import_mesh(args.reference)
        reference_name = reference.name
    else:
        reference_name = ""
    import_mesh(args.mesh)
    # The verdict is read back from the report, so one is always written (a temporary one
    # when the caller asked for none).
    with tempfile.TemporaryDirectory(prefix="meshflow-droptest-") as scratch:
        report_path = os.path.abspath(args.report) if args.report else os.path.join(scratch, "droptest.json")
        props = {"report_path": report_path, "reference_object": reference_name}
        if args.frames:
            props["frame_count"] = args.frames
        if args.vertex_budget:
            props.update(resolution="VERTEX_BUDGET", vertex_budget=args.vertex_budget)
        call(bpy.ops.meshflow.drop_test, **props)
        with open(report_path, encoding="utf-8") as report_file:
            report = json.load(report_file)
    where = f"; report {args.report}" if args.report else ""
    if not report.get("passed"):
        failed = ", ".join(report.get("tested", {}).get("verdict", {}).get("failed", [])) or "see the report"
        print(f"{args.mesh}: drop test FAILED ({failed}){where}")
        # A pipeline must be able to tell a failed verdict from a passed one.
        raise CliError(f"{args.mesh} failed the drop test", code=1)
    print(f"{args.mesh}: drop test passed{where}")


def load_for_render(path):
    """A mesh file through Blender's importer; a point file (.xyz, .npy) as a mesh of vertices
    (read by the extension's native module)."""
    extension = os.path.splitext(path)[1].lower()
    if extension in MESH_IMPORTERS:
        return import_mesh(path)
    if not os.path.isfile(path):
        raise CliError(f"cannot read {path}: no such file")
    import meshflow_native  # installed by Blender from the extension's wheel

    try:
        points = meshflow_native.read_points(os.path.abspath(path))
    except (OSError, ValueError) as error:
        raise CliError(f"cannot read {path}: {error}") from error
    mesh = bpy.data.meshes.new(os.path.splitext(os.path.basename(path))[0])
    mesh.vertices.add(len(points))
    mesh.vertices.foreach_set("co", points.ravel())
    obj = bpy.data.objects.new(mesh.name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def world_bounds(obj):
    from mathutils import Vector

    corners = [obj.matrix_world @ Vector(c) for c in obj.bound_box]
    return (Vector([min(c[i] for c in corners) for i in range(3)]),
            Vector([max(c[i] for c in corners) for i in range(3)]))


def as_visible_points(obj):
    """A mesh without faces renders as nothing: show it as a Point Cloud of small spheres."""
    if obj.type != "MESH" or len(obj.data.polygons) or not len(obj.data.vertices):
        return obj
    low, high = world_bounds(obj)
    for other in bpy.context.view_layer.objects:
        other.select_set(other is obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.convert(target="POINTCLOUD")
    cloud = bpy.context.view_layer.objects.active
    radius = 0.004 * (high - low).length
    if "radius" not in cloud.data.attributes:
        cloud.data.attributes.new("radius", "FLOAT", "POINT")
    cloud.data.attributes["radius"].data.foreach_set("value", [radius] * len(cloud.data.points))
    return cloud


def run_render(args, module):
    from mathutils import Euler, Vector

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError as error:
        raise CliError(f"--size must be WIDTHxHEIGHT, got {args.size!r}") from error
    objects = [load_for_render(path) for path in args.inputs]
    if args.reconstruct:
        if args.model:
            bpy.context.preferences.addons[module].preferences.model_path = os.path.abspath(args.model)
        for other in bpy.context.view_layer.objects:
            other.select_set(other is objects[0])
        bpy.context.view_layer.objects.active = objects[0]
        call(bpy.ops.meshflow.reconstruct, template_level=args.template_level)
        objects.insert(1, bpy.context.view_layer.objects.active)
    objects = [as_visible_points(obj) for obj in objects]

    # Side by side along x, bottoms level, a gap of a fifth of the widest object.
    sizes = [world_bounds(obj) for obj in objects]
    gap = 0.2 * max((high - low).x for low, high in sizes)
    cursor = 0.0
    for obj, (low, high) in zip(objects, sizes):
        obj.location += Vector((cursor - low.x, -0.5 * (low.y + high.y), -low.z))
        cursor += (high.x - low.x) + gap
    bpy.context.view_layer.update()
    lows, highs = zip(*(world_bounds(obj) for obj in objects))
    low = Vector([min(v[i] for v in lows) for i in range(3)])
    high = Vector([max(v[i] for v in highs) for i in range(3)])
    centre, extent = (low + high) / 2, high - low

    scene = bpy.context.scene
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(camera)
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 1.15 * max(extent.x, extent.z * width / height, 1e-6)
    camera.rotation_euler = Euler((math.radians(75), 0.0, 0.0))
    view = camera.rotation_euler.to_matrix() @ Vector((0.0, 0.0, -1.0))
    camera.location = centre - view * (3.0 * extent.length + 1.0)
    camera.data.clip_end = 10.0 * extent.length + 10.0
    scene.camera = camera
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    if args.engine == "workbench":
        scene.render.engine = "BLENDER_WORKBENCH"
    else:
        scene.render.engine = "CYCLES" if args.engine == "cycles" else "BLENDER_EEVEE"
        if args.engine == "cycles":
            scene.cycles.samples = 32
            scene.cycles.device = "CPU"
        sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
        sun.rotation_euler = Euler((math.radians(40), math.radians(10), math.radians(30)))
        sun.data.energy = 3.0
        scene.collection.objects.link(sun)
    scene.render.filepath = os.path.abspath(args.output)
    scene.render.image_settings.file_format = "PNG"
    os.makedirs(os.path.dirname(scene.render.filepath), exist_ok=True)
    bpy.ops.render.render(write_still=True)
    print(f"{args.output}: {width}x{height}, {len(objects)} objects, {args.engine}")


def main():
    try:
        args = parse(our_argv())
    except SystemExit as exit_request:  # argparse: --help (0) or bad arguments (2)
        return int(exit_request.code or 0)
    try:
        module = enable_extension(args.install)
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        if args.command == "check":
            run_check(args)
        elif args.command == "reconstruct":
            run_reconstruct(args, module)
        elif args.command == "image":
            run_image(args, module)
        elif args.command == "render":
            run_render(args, module)
        else:
            run_droptest(args)
    except CliError as error:
        print(f"meshflow: error: {error}", file=sys.stderr)
        return error.code
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    # Under `blender -b -P` a plain return would leave Blender running its own exit path
    # with status 0; exit with ours.
    sys.exit(code)
