# SPDX-License-Identifier: GPL-3.0-or-later
"""Headless Mesh Flow, through the installed extension's own operators.

    blender -b -P addon/cli.py -- check MESH [MESH ...] [--json] [--report OUT.json]
    blender -b -P addon/cli.py -- reconstruct INPUT [INPUT ... | FOLDER] -o OUT.obj|FOLDER [--model PATH]
                                                [--topology auto|sphere|preview] [--faces 5000] [--close-gaps W]
                                                [--template MESH] [--template-level 4] [--fit [--time-budget S] [--iterations N]]
    blender -b -P addon/cli.py -- image IMAGE -o OUT.obj [--svr-model PATH] [--model PATH]
    blender -b -P addon/cli.py -- droptest MESH [--reference MESH] [--frames N] [--self-collision] [--report OUT.json]
    blender -b -P addon/cli.py -- render INPUT [INPUT ...] -o OUT.png [--reconstruct --model PATH]

Every command takes `--json`: stdout then holds exactly one JSON object (errors too, as
{"ok": false, "error": ..., "exit_code": ...}); Blender's own log lines go to stderr always,
so stdout carries only what this script prints.

The same works with the pip `bpy` module: `python addon/cli.py -- check MESH`. Arguments
after `--` are ours. The extension must be installed in the Blender profile (or pass
`--install dist/meshflow-X-PLATFORM.zip`); this script enables it and calls `bpy.ops.meshflow.*`,
never the add-on's modules directly. Exit codes: 0 when the input was read and the job
ran, 1 when the job itself failed (including a drop test whose verdict is not PASS: FAIL, or a
run too short to judge), 2 for unusable arguments or input (a missing, unreadable or corrupt
file, an unwritable output, an argument outside its range).

`check` and `droptest` look at a mesh file as Blender imports it, which is what a scene
would simulate: Blender's STL importer merges duplicate vertices, so an STL triangle soup
arrives welded. `target/release/meshflow check` reads the file exactly as stored.
"""
import argparse
import glob
import json
import math
import os
import sys
import tempfile

import bpy

MESH_IMPORTERS = {".obj": "obj_import", ".ply": "ply_import", ".stl": "stl_import"}
MESH_EXPORTERS = {".obj": "obj_export", ".ply": "ply_export", ".stl": "stl_export"}
POINT_FILES = (".ply", ".obj", ".xyz", ".npy")


class CliError(Exception):
    def __init__(self, message, code=2):
        super().__init__(message)
        self.code = code


class Output:
    """What this script prints: to the real stdout, which `main` keeps for us alone (the
    process's file descriptor 1 is pointed at stderr, where Blender's C code logs)."""

    def __init__(self):
        self.stream = sys.stdout
        self.json = False
        self.results = []

    def take_stdout(self):
        sys.stdout.flush()
        self.stream = os.fdopen(os.dup(1), "w", encoding="utf-8")
        os.dup2(2, 1)
        sys.stdout = sys.stderr

    def line(self, text):
        """A human-readable line (suppressed under --json: the JSON says it)."""
        if not self.json:
            print(text, file=self.stream, flush=True)

    def result(self, data):
        """One job's result; under --json, printed at the end as one object."""
        self.results.append(data)

    def finish(self, error=None, code=0):
        if self.json:
            if error is None:
                data = self.results[0] if len(self.results) == 1 else {"ok": True, "results": self.results}
                data = {"ok": True, **data} if len(self.results) == 1 else data
            else:
                data = {"ok": False, "error": str(error), "exit_code": code, "results": self.results}
            print(json.dumps(data, allow_nan=False), file=self.stream, flush=True)
        self.stream.flush()


OUT = Output()


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message):  # usage errors as a CliError (exit code 2), without argparse's exit
        raise CliError(f"{self.prog}: {message}")


def parse(argv):
    parser = ArgumentParser(prog="blender -b -P addon/cli.py --", description=__doc__.split("\n\n")[0])
    parser.add_argument("--install", metavar="ZIP", help="install this extension zip into the profile first")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)

    def with_json(command):
        command.add_argument("--json", action="store_true", help="print only one JSON object on stdout")
        return command

    check = with_json(sub.add_parser("check", help="check mesh files (as Blender imports them)"))
    check.add_argument("mesh", nargs="+", help="mesh files (.obj, .ply, .stl) or folders of them")
    check.add_argument("--report", help="also write the JSON report to this file (one mesh only)")
    check.add_argument("--no-self-intersections", action="store_true", help="skip the self-intersection test")

    rec = with_json(sub.add_parser("reconstruct", help="reconstruct manifold meshes from point-cloud files"))
    rec.add_argument("input", nargs="+", help="point clouds: .ply, .obj (vertices), .xyz or .npy, or folders of them")
    rec.add_argument("-o", "--output", required=True,
                     help="output mesh: .obj (with the sphere UVs), .ply or .stl; with several inputs, a folder "
                          "(each result is <input name>_meshflow.obj there)")
    rec.add_argument("--model", help="NMF model file (default: the add-on preference, else the shipped model)")
    rec.add_argument("--topology", choices=["auto", "sphere", "preview"], default="auto",
                     help="auto: the genus and parts the points support (default); sphere: genus 0 from the "
                          "icosphere, one vertex order and sphere UVs; preview: the pretrained network alone")
    rec.add_argument("--faces", type=int, default=5000, help="face budget of the result (auto, sphere, --template)")
    rec.add_argument("--close-gaps", type=float, metavar="W",
                     help="auto: close gaps and holes narrower than W (the points' units); default: from the spacing")
    rec.add_argument("--template", metavar="MESH",
                     help="a closed mesh (.obj, .ply, .stl) of any genus whose topology the result keeps")
    rec.add_argument("--template-level", type=int, default=4,
                     help="preview (with --fit: the network fitted on the icosphere): icosphere level of the template")
    rec.add_argument("--tolerance", type=float, help="solver tolerance (default: the add-on preference)")
    rec.add_argument("--threads", type=int, help="native threads (default: the add-on preference)")
    rec.add_argument("--fit", action="store_true",
                     help="Fit to Points: the same topology fitted for the fit's time budget; with --topology "
                          "preview, the pretrained network's flow fitted to this cloud on the icosphere")
    rec.add_argument("--time-budget", type=float, help="--fit: seconds of fitting (default: the add-on preference)")
    rec.add_argument("--iterations", type=int,
                     help="--fit --topology preview: most optimisation steps (default: the add-on preference)")

    img = with_json(sub.add_parser("image", help="reconstruct a manifold mesh from one image (PNG/JPEG; alpha is the mask)"))
    img.add_argument("input", help="image: .png or .jpg")
    img.add_argument("-o", "--output", required=True, help="output mesh: .obj (with the sphere UVs), .ply or .stl")
    img.add_argument("--svr-model", help="single-view model file (default: the shipped svr-small)")
    img.add_argument("--model", help="NMF model file (default: the add-on preference, else the shipped model)")
    img.add_argument("--template-level", type=int, default=4)
    img.add_argument("--tolerance", type=float, help="solver tolerance (default: the add-on preference)")
    img.add_argument("--threads", type=int, help="native threads (default: the add-on preference)")

    drop = with_json(sub.add_parser("droptest", help="the paper's rubber soft-body drop test on a mesh file"))
    drop.add_argument("mesh")
    drop.add_argument("--reference", help="a reference mesh (e.g. the ground truth) to compare the drop with")
    drop.add_argument("--frames", type=int)
    drop.add_argument("--vertex-budget", type=int, help="drop a remesh at this vertex count instead of the mesh itself")
    drop.add_argument("--self-collision", action="store_true",
                      help="turn on Blender's soft-body self collision (off by default: vertices^2 cost, swells thin walls)")
    drop.add_argument("--report", help="JSON report path (the PNG plot goes beside it)")

    render = with_json(sub.add_parser("render", help="render meshes and point clouds side by side (a reconstruction beside its input)"))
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
                   "(Preferences > Get Extensions > Install from Disk) or pass --install dist/meshflow-X-PLATFORM.zip")


# --- argument checks: the operators' own property ranges, named in the error -------------

def check_range(operator, prop, value, flag):
    """Raise CliError (2) when `value` is outside the operator property's range (the
    operator would clamp it silently)."""
    if value is None:
        return
    definition = operator.get_rna_type().properties[prop]
    low, high = definition.hard_min, definition.hard_max
    if not (low <= value <= high) or (isinstance(value, float) and not math.isfinite(value)):
        raise CliError(f"{flag} {value} is out of range: valid values are {low:g} to {high:g}")


def check_preference_range(module, prop, value, flag):
    if value is None:
        return
    definition = bpy.context.preferences.addons[module].preferences.bl_rna.properties[prop]
    low, high = definition.hard_min, definition.hard_max
    if not (low <= value <= high) or not math.isfinite(value):
        raise CliError(f"{flag} {value} is out of range: valid values are {low:g} to {high:g}")


def readable_file(path, what):
    if not os.path.exists(path):
        raise CliError(f"cannot read {path}: no such file")
    if not os.path.isfile(path):
        raise CliError(f"cannot read {path}: not a file ({what} expected)")
    if not os.access(path, os.R_OK):
        raise CliError(f"cannot read {path}: permission denied")


def writable_output(path):
    """Raise CliError (2) unless a file can be written at `path` (its folder made if needed)."""
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".meshflow-probe-"):
            pass
    except OSError as error:
        raise CliError(f"cannot write {path}: {error.strerror or error}") from None
    if os.path.isdir(path):
        raise CliError(f"cannot write {path}: it is a folder")


def expand_inputs(paths, extensions):
    """Files from `paths`, a folder standing for its files with one of `extensions` (sorted)."""
    files = []
    for path in paths:
        if os.path.isdir(path):
            found = sorted(p for p in glob.glob(os.path.join(path, "*")) if os.path.splitext(p)[1].lower() in extensions)
            if not found:
                raise CliError(f"{path}: no {', '.join(extensions)} files in the folder")
            files += found
        else:
            files.append(path)
    return files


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
    readable_file(path, "a mesh file")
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
    meshes = expand_inputs(args.mesh, tuple(MESH_IMPORTERS))
    if args.report and len(meshes) > 1:
        raise CliError("--report takes one mesh; with several, use --json")
    if args.report:
        writable_output(args.report)
    for mesh_path in meshes:
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        import_mesh(mesh_path)
        path = args.report or os.path.join(tempfile.mkdtemp(prefix="meshflow-"), "check.json")
        call(bpy.ops.meshflow.check, report_path=path, self_intersections=not args.no_self_intersections)
        with open(path, encoding="utf-8") as report_file:
            report = json.load(report_file)
        OUT.result({"input": mesh_path, **report} if len(meshes) > 1 else report)
        verdict = "soft-body ready" if report.get("soft_body_ready") else "NOT soft-body ready"
        OUT.line(f"{mesh_path}: {report.get('vertices')} vertices, {report.get('faces')} faces, {verdict}")
        for reason in report.get("reasons", []):
            OUT.line(f"  - {reason}")


def apply_preferences(args, module):
    """Command-line overrides of the add-on preferences the operators read."""
    check_preference_range(module, "solver_tolerance", args.tolerance, "--tolerance")
    check_preference_range(module, "threads", args.threads, "--threads")
    prefs = bpy.context.preferences.addons[module].preferences
    if args.model:
        readable_file(args.model, "a model file")
        prefs.model_path = os.path.abspath(args.model)
    if args.tolerance is not None:
        prefs.solver_tolerance = args.tolerance
    if args.threads is not None:
        prefs.threads = args.threads


def output_extension(path):
    extension = os.path.splitext(path)[1].lower()
    if extension not in MESH_EXPORTERS:
        raise CliError(f"unsupported output type {extension!r} (expected {', '.join(MESH_EXPORTERS)})")
    return extension


def export_active(output, extension, source):
    """Write the operator's new (active, selected) object and say whether it is certified."""
    obj = bpy.context.view_layer.objects.active
    options = {"filepath": os.path.abspath(output), "export_selected_objects": True,
               "forward_axis": "Y", "up_axis": "Z"}
    if extension == ".obj":
        options.update(export_uv=True, export_materials=False, export_normals=False)
    elif extension == ".ply":
        # PLY stores UVs and normals per vertex, so writing them would split the closed
        # shell along the UV seam; the mesh must arrive as welded as it was made.
        options.update(export_uv=False, export_normals=False)
    try:
        getattr(bpy.ops.wm, MESH_EXPORTERS[extension])(**options)
    except RuntimeError as error:
        raise CliError(f"cannot write {output}: {str(error).strip()}", code=1) from error
    certified = bool(obj.get("meshflow_certified"))
    triangles = sum(len(p.vertices) - 2 for p in obj.data.polygons)
    OUT.result({"input": source, "output": output, "vertices": len(obj.data.vertices),
                "polygons": len(obj.data.polygons), "triangles": triangles, "certified": certified})
    OUT.line(f"{output}: {len(obj.data.vertices)} vertices, {len(obj.data.polygons)} faces, "
             + ("certified manifold" if certified else "NOT certified"))


def read_point_file(path):
    """Check that `path` is a point file the native reader accepts (exit code 2 if not)."""
    import meshflow_native  # installed by Blender from the extension's wheel

    extension = os.path.splitext(path)[1].lower()
    if extension not in POINT_FILES:
        raise CliError(f"unsupported point file type {extension!r} (expected {', '.join(POINT_FILES)})")
    readable_file(path, "a point file")
    try:
        meshflow_native.read_points(os.path.abspath(path))
    except (OSError, ValueError) as error:
        raise CliError(f"cannot read {path}: {error}") from error


# --topology as each operator names it: Fit to Points calls the network fitted on the
# icosphere NETWORK, Reconstruct calls the network alone PREVIEW.
RECONSTRUCT_TOPOLOGY = {"auto": "AUTO", "sphere": "SPHERE", "preview": "PREVIEW"}
FIT_TOPOLOGY = {"auto": "AUTO", "sphere": "SPHERE", "preview": "NETWORK"}


def run_reconstruct(args, module):
    operator = bpy.ops.meshflow.fit if args.fit else bpy.ops.meshflow.reconstruct
    check_range(operator, "template_level", args.template_level, "--template-level")
    check_range(operator, "faces", args.faces, "--faces")
    check_range(operator, "close_gaps", args.close_gaps, "--close-gaps")
    if args.close_gaps is not None and (args.topology != "auto" or args.template):
        raise CliError("--close-gaps applies to --topology auto (the template built from the points) only")
    if args.template and args.topology != "auto":
        raise CliError(f"--template sets the topology itself; --topology {args.topology} conflicts with it")
    if args.fit:
        check_range(operator, "time_budget", args.time_budget, "--time-budget")
        check_range(operator, "iterations", args.iterations, "--iterations")
        if args.iterations is not None and args.topology != "preview":
            raise CliError("--iterations counts the network's fitting steps: it needs --fit --topology preview")
    elif args.time_budget is not None or args.iterations is not None:
        raise CliError("--time-budget and --iterations need --fit")
    if args.template:
        readable_file(args.template, "a mesh file")
    inputs = expand_inputs(args.input, POINT_FILES)
    several = len(inputs) > 1 or any(os.path.isdir(path) for path in args.input)
    if several:
        if os.path.splitext(args.output)[1].lower() in MESH_EXPORTERS:
            raise CliError(f"-o {args.output}: with several inputs, -o names a folder for the results")
        outputs = [os.path.join(args.output, os.path.splitext(os.path.basename(path))[0] + "_meshflow.obj")
                   for path in inputs]
    else:
        outputs = [args.output]
    extensions = [output_extension(path) for path in outputs]
    for path in inputs:
        read_point_file(path)
    for path in outputs:
        writable_output(path)
    apply_preferences(args, module)
    topology = (FIT_TOPOLOGY if args.fit else RECONSTRUCT_TOPOLOGY)[args.topology]
    for path, output, extension in zip(inputs, outputs, extensions):
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        props = {"filepath": os.path.abspath(path), "template_level": args.template_level, "topology": topology,
                 "faces": args.faces}
        if args.template:
            props["topology"], props["template_object"] = "TEMPLATE", import_mesh(args.template).name
        if args.close_gaps is not None:
            props["close_gaps"] = args.close_gaps
        if args.fit:
            if args.time_budget is not None:
                props["time_budget"] = args.time_budget
            if args.iterations is not None:
                props["iterations"] = args.iterations
        call(operator, **props)
        export_active(output, extension, path)


def run_image(args, module):
    check_range(bpy.ops.meshflow.reconstruct_image, "template_level", args.template_level, "--template-level")
    extension = output_extension(args.output)
    readable_file(args.input, "an image")
    if args.svr_model:
        readable_file(args.svr_model, "a model file")
    writable_output(args.output)
    try:
        image = bpy.data.images.load(os.path.abspath(args.input))
        width, height = image.size
        bpy.data.images.remove(image)
    except RuntimeError as error:
        raise CliError(f"cannot read {args.input}: {str(error).strip()}") from error
    if width == 0 or height == 0:
        raise CliError(f"cannot read {args.input}: not an image Blender can decode")
    apply_preferences(args, module)
    call(bpy.ops.meshflow.reconstruct_image, filepath=os.path.abspath(args.input),
         svr_model=os.path.abspath(args.svr_model) if args.svr_model else "", template_level=args.template_level)
    export_active(args.output, extension, args.input)


def run_droptest(args):
    check_range(bpy.ops.meshflow.drop_test, "frame_count", args.frames, "--frames")
    check_range(bpy.ops.meshflow.drop_test, "vertex_budget", args.vertex_budget, "--vertex-budget")
    if args.report:
        writable_output(args.report)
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
        if args.frames is not None:
            props["frame_count"] = args.frames
        if args.vertex_budget is not None:
            props.update(resolution="VERTEX_BUDGET", vertex_budget=args.vertex_budget)
        if args.self_collision:
            props["self_collision"] = True
        call(bpy.ops.meshflow.drop_test, **props)
        with open(report_path, encoding="utf-8") as report_file:
            report = json.load(report_file)
    summary = report["tested"]["summary"]
    OUT.result({"input": args.mesh, "report": args.report, "passed": report["passed"], "status": report["status"],
                "reason": report["reason"], "failed": report["tested"]["verdict"]["failed"],
                "contact_frame": summary["contact_frame"], "settle_frame": summary["settle_frame"],
                "vertex_count": report["tested"]["vertex_count"], "cost": report.get("cost")})
    where = f"; report {args.report}" if args.report else ""
    if report["status"] == "INCONCLUSIVE":
        OUT.line(f"{args.mesh}: drop test TOO SHORT TO JUDGE ({report['reason']}){where}")
        raise CliError(f"{args.mesh}: the drop test could not be judged: {report['reason']}", code=1)
    if not report.get("passed"):
        failed = ", ".join(report["tested"]["verdict"]["failed"]) or "see the report"
        OUT.line(f"{args.mesh}: drop test FAILED ({failed}){where}")
        # A pipeline must be able to tell a failed verdict from a passed one.
        raise CliError(f"{args.mesh} failed the drop test", code=1)
    OUT.line(f"{args.mesh}: drop test passed{where}")


def load_for_render(path):
    """A mesh file through Blender's importer; a point file (.xyz, .npy) as a mesh of vertices
    (read by the extension's native module)."""
    extension = os.path.splitext(path)[1].lower()
    if extension in MESH_IMPORTERS:
        return import_mesh(path)
    readable_file(path, "a point file")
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
    if not (4 <= width <= 16384 and 4 <= height <= 16384):
        raise CliError(f"--size {args.size} is out of range: width and height are 4 to 16384 pixels")
    if os.path.splitext(args.output)[1].lower() != ".png":
        raise CliError(f"-o {args.output}: the render is written as PNG (.png)")
    writable_output(args.output)
    if args.reconstruct:
        check_range(bpy.ops.meshflow.reconstruct, "template_level", args.template_level, "--template-level")
        if args.model:
            readable_file(args.model, "a model file")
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
    try:
        bpy.ops.render.render(write_still=True)
    except RuntimeError as error:
        raise CliError(f"render failed: {str(error).strip()}", code=1) from error
    OUT.result({"output": args.output, "width": width, "height": height, "objects": len(objects),
                "engine": args.engine})
    OUT.line(f"{args.output}: {width}x{height}, {len(objects)} objects, {args.engine}")


def main():
    argv = our_argv()
    OUT.json = "--json" in argv
    OUT.take_stdout()
    try:
        args = parse(argv)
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
    except SystemExit as exit_request:  # argparse's --help
        OUT.finish()
        return int(exit_request.code or 0)
    except CliError as error:
        print(f"meshflow: error: {error}", file=sys.stderr)
        OUT.finish(error, error.code)
        return error.code
    except Exception as error:  # a bug of ours: one line, not a traceback, and exit code 1
        message = f"internal error ({type(error).__name__}): {error}"
        print(f"meshflow: error: {message}", file=sys.stderr)
        OUT.finish(message, 1)
        return 1
    OUT.finish()
    return 0


if __name__ == "__main__":
    code = main()
    sys.stderr.flush()
    # Under `blender -b -P` a plain return would leave Blender running its own exit path
    # with status 0; exit with ours.
    sys.exit(code)
