"""The drop-test scene: a floor with a Collision modifier and a soft-body copy of the mesh.

The test runs in a scene of its own so the artist's scene, its frame range and the source
object stay untouched; the scene is kept afterwards so the cached drop can be scrubbed.
"""
import bpy
import numpy as np
from mathutils import Matrix, Vector

from . import precheck, relax
from .settings import BODY_SIZE_M

# Tangential relaxation steps after the voxel remesh (relax.py says why): 20 steps of 0.5
# take a 400-vertex UV-sphere remesh's shortest edge from 0.001 to about 0.5 of the median.
RELAX_ITERATIONS = 20


def mesh_arrays(mesh):
    """Vertices (V,3) float32, triangles (T,3) int32 and edges (E,2) int32 of a mesh."""
    positions = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", positions)
    mesh.calc_loop_triangles()
    triangles = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", triangles)
    edges = np.empty(len(mesh.edges) * 2, dtype=np.int32)
    mesh.edges.foreach_get("vertices", edges)
    return positions.reshape(-1, 3), triangles.reshape(-1, 3), edges.reshape(-1, 2)


def validate_source(obj):
    """Raise ValueError naming what makes `obj` unusable as a drop-test body."""
    if obj is None:
        raise ValueError("no active object: select the mesh to drop")
    if obj.type != "MESH":
        raise ValueError(f"'{obj.name}' is not a mesh (its type is {obj.type.lower().replace('_', ' ')})")


def world_mesh_copy(context, obj, name):
    """A new mesh datablock: `obj` with its modifiers applied, in world orientation and scale
    but about the object's own origin (its world translation is left out).

    Why not the full world matrix: vertices are float32, and a georeferenced object 10^7
    units from the world origin (the offset in its transform, as Reconstruct stores it)
    would come out rounded to whole units, a mangled body. The drop test re-centres every
    body over its floor anyway (place_body), so the translation carries nothing it needs."""
    validate_source(obj)
    depsgraph = context.evaluated_depsgraph_get()
    mesh = bpy.data.meshes.new_from_object(obj.evaluated_get(depsgraph), preserve_all_data_layers=False, depsgraph=depsgraph)
    mesh.name = name
    try:
        if len(mesh.vertices) == 0:
            raise ValueError(f"'{obj.name}' has no vertices")
        if len(mesh.polygons) == 0:
            raise ValueError(f"'{obj.name}' has no faces: a soft body needs a surface (reconstruct it first)")
        linear = obj.matrix_world.copy()
        linear.translation = (0.0, 0.0, 0.0)
        mesh.transform(linear)
        positions, _, _ = mesh_arrays(mesh)
        if not np.isfinite(positions).all():
            raise ValueError(f"'{obj.name}' has NaN or infinite vertex coordinates")
    except ValueError:
        bpy.data.meshes.remove(mesh)
        raise
    return mesh


def place_body(mesh, drop_height):
    """Scale `mesh` to BODY_SIZE_M, centre it over the origin, lift its lowest point.

    Returns the scale factor applied. Raises ValueError for a mesh with no extent.
    """
    positions, _, _ = mesh_arrays(mesh)
    low = positions.min(axis=0)
    high = positions.max(axis=0)
    extent = float((high - low).max())
    if not extent > 0.0:
        raise ValueError("the mesh has zero size: all vertices coincide")
    scale = BODY_SIZE_M / extent
    centre = (low + high) / 2.0
    to_origin = Matrix.Translation(Vector((-centre[0], -centre[1], -low[2])))
    lift = Matrix.Translation(Vector((0.0, 0.0, drop_height * BODY_SIZE_M)))
    mesh.transform(lift @ Matrix.Scale(scale, 4) @ to_origin)
    mesh.update()
    return scale


def _surface_area(mesh):
    positions, triangles, _ = mesh_arrays(mesh)
    a, b, c = (positions[triangles[:, i]].astype(np.float64) for i in range(3))
    return float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum() / 2.0)


def remesh_to_budget(context, scene, mesh, budget, attempts=6, tolerance=0.05):
    """Remesh `mesh` (already placed) to about `budget` vertices; returns (mesh, info).

    First Blender's voxel remesh, tangentially relaxed (voxel_remesh): near-uniform edges,
    so pull/push/bend mean the same stiffness for every input. A voxel level set loses every
    wall thinner than its voxel, though: the shipped vase's budget bodies came out in 13 to 111
    pieces with slivers, which the checker rejects and the solver crawls on. So when the voxel
    body has another number of pieces than `mesh`, or the native checker rejects it, the body
    is the native library's certified surface remesh instead (surface_remesh), which keeps the
    input's shells and genus and every wall, provided the input is itself certified (closed,
    oriented, intersection-free); else the voxel body stays and the pre-check says why.
    `scene` must be the one the window shows.
    """
    positions, _, edges = mesh_arrays(mesh)
    pieces_before = relax.shell_count(len(positions), edges)
    remeshed, info = voxel_remesh(context, scene, mesh, budget, attempts, tolerance)
    positions, triangles, edges = mesh_arrays(remeshed)
    info["original_shells"] = pieces_before
    info["voxel_shells"] = relax.shell_count(len(positions), edges)
    check = precheck.run_precheck(positions, triangles)
    info["voxel_soft_body_ready"] = bool(check.get("soft_body_ready")) and check.get("self_intersecting_faces") == 0 \
        if check["available"] else None
    if info["voxel_shells"] == pieces_before and info["voxel_soft_body_ready"] is not False:
        bpy.data.meshes.remove(mesh)
        return remeshed, info
    why = (f"the voxel remesh left {info['voxel_shells']} pieces where the mesh has {pieces_before}"
           if info["voxel_shells"] != pieces_before else
           "the checker rejects the voxel remesh (" + ("; ".join(check.get("reasons", [])) or "not soft-body ready") + ")")
    try:
        surface, surface_info = surface_remesh(mesh, budget, tolerance)
    except (RuntimeError, ValueError) as error:
        info["surface_remesh_error"] = str(error)
        info["voxel_rejected"] = why
        bpy.data.meshes.remove(mesh)
        return remeshed, info
    bpy.data.meshes.remove(remeshed)
    bpy.data.meshes.remove(mesh)
    surface_info.update(voxel_rejected=why, voxel_shells=info["voxel_shells"], original_shells=pieces_before,
                        voxel_size=info["voxel_size"], voxel_vertex_count=info["vertex_count"])
    return surface, surface_info


def voxel_remesh(context, scene, mesh, budget, attempts=6, tolerance=0.05):
    """Blender's voxel remesh of `mesh` at about `budget` vertices, tangentially relaxed:
    (new mesh, info); `mesh` is left as it is. Its vertex count scales as area /
    voxel_size^2; a few corrections land within `tolerance` of the budget."""
    area = _surface_area(mesh)
    if not area > 0.0:
        raise ValueError("the mesh has zero surface area and cannot be remeshed")
    probe = bpy.data.objects.new("meshflow remesh probe", mesh)
    scene.collection.objects.link(probe)
    modifier = probe.modifiers.new("Remesh", "REMESH")
    modifier.mode = "VOXEL"
    modifier.adaptivity = 0.0
    modifier.use_smooth_shade = False
    voxel_size = (area / budget) ** 0.5
    best = None
    try:
        for _ in range(attempts):
            modifier.voxel_size = voxel_size
            depsgraph = context.evaluated_depsgraph_get()
            evaluated = probe.evaluated_get(depsgraph)
            count = len(evaluated.data.vertices)
            if count > 0 and (best is None or abs(count - budget) < abs(best[1] - budget)):
                best = (voxel_size, count)
            if count > 0 and abs(count - budget) <= tolerance * budget:
                break
            # Too few vertices (or none: voxels larger than the shape) means smaller voxels.
            voxel_size *= (max(count, 1) / budget) ** 0.5 if count > 0 else 0.5
        if best is None:
            raise ValueError("voxel remesh produced no vertices; the mesh may be too thin")
        modifier.voxel_size = best[0]
        depsgraph = context.evaluated_depsgraph_get()
        remeshed = bpy.data.meshes.new_from_object(probe.evaluated_get(depsgraph), depsgraph=depsgraph)
    finally:
        bpy.data.objects.remove(probe)
    remeshed.name = mesh.name
    positions, triangles, edges = mesh_arrays(remeshed)
    ratio_before = relax.edge_length_ratio(positions, edges)
    relaxed = relax.relax(positions, triangles, edges, iterations=RELAX_ITERATIONS)
    remeshed.vertices.foreach_set("co", relaxed.ravel())
    remeshed.update()
    info = {"mode": "VERTEX_BUDGET", "method": "voxel remesh, tangentially relaxed", "vertex_budget": budget,
            "vertex_count": len(remeshed.vertices), "original_vertex_count": len(mesh.vertices),
            "voxel_size": best[0] / BODY_SIZE_M, "relax_iterations": RELAX_ITERATIONS,
            "shortest_edge_over_median_remeshed": ratio_before,
            "shortest_edge_over_median": relax.edge_length_ratio(relaxed, edges)}
    return remeshed, info


# Tries of the certified surface remesh: each corrects the face target by the vertex count
# the last one reached (its passes land within a few percent; frozen regions overrun).
SURFACE_REMESH_ATTEMPTS = 3
# When the tries still overrun the budget, the remesh coarsens in steps instead: each step a
# certified remesh of the last step's body to at most COARSEN_RATIO times fewer vertices, at
# most COARSEN_STEPS steps. Why: far below the input's resolution, the passes that coarsen a
# thin wall's rim and base push faces through the opposite wall, and those regions stay
# frozen at the input's fine triangles: the vase reconstruction (2,508 vertices) remeshed to
# 400 came out with 2,457. Each step freezes only at its own input's triangles, one step
# finer: 1,203, 670, 596, 421, 410 vertices, every step certified.
COARSEN_RATIO = 2.0
COARSEN_STEPS = 8


def surface_remesh(mesh, budget, tolerance=0.05):
    """The native library's certified surface remesh of `mesh` at about `budget` vertices:
    (new mesh, info); `mesh` is left as it is. Raises RuntimeError without the native
    library (or one without remesh()), ValueError when the mesh is not certified closed.

    A closed triangle mesh has about twice as many faces as vertices (F = 2V - 4 per genus-0
    shell), so the face target is twice the budget. The result is not relaxed: its passes
    already even out the edges, and a move they did not certify could push a thin wall
    through the other side."""
    native, error = precheck._native_module()
    if native is None:
        raise RuntimeError(error)
    if not hasattr(native, "remesh"):
        raise RuntimeError("meshflow_native has no remesh()")
    positions, triangles, _ = mesh_arrays(mesh)
    target_faces = 2 * budget
    best = None
    for _ in range(SURFACE_REMESH_ATTEMPTS):
        out = native.remesh(positions, triangles, target_faces)
        out["face_target"] = target_faces
        count = len(out["vertices"])
        if best is None or abs(count - budget) < abs(len(best["vertices"]) - budget):
            best = out
        if abs(count - budget) <= tolerance * budget or not out["remeshed"]:
            break
        target_faces = max(4, round(target_faces * budget / count))
    steps = []
    if len(best["vertices"]) > (1.0 + tolerance) * budget and best["remeshed"]:
        vertices, faces, count = positions, triangles, len(positions)
        for _ in range(COARSEN_STEPS):
            step_budget = max(budget, int(count / COARSEN_RATIO))
            out = native.remesh(vertices, faces, 2 * step_budget)
            if len(out["vertices"]) >= count:
                break
            vertices, faces, count = out["vertices"], out["faces"], len(out["vertices"])
            out["face_target"] = 2 * step_budget
            steps.append(count)
            if abs(count - budget) < abs(len(best["vertices"]) - budget):
                best = out
            if count <= (1.0 + tolerance) * budget:
                break
    remeshed = bpy.data.meshes.new(mesh.name)
    remeshed.from_pydata(best["vertices"].astype(np.float64).tolist(), [], best["faces"].astype(np.int64).tolist())
    remeshed.update()
    _, _, edges = mesh_arrays(remeshed)
    info = {"mode": "VERTEX_BUDGET", "method": "certified surface remesh", "vertex_budget": budget,
            "vertex_count": len(remeshed.vertices), "original_vertex_count": len(mesh.vertices),
            "face_target": best["face_target"], "remeshed": bool(best["remeshed"]), "stage": best["stage"],
            "notes": list(best["notes"]), "coarsened_in_steps": steps, "shells": relax.shell_count(len(remeshed.vertices), edges),
            "shortest_edge_over_median": relax.edge_length_ratio(best["vertices"], edges)}
    return remeshed, info


def point_mass(material, vertex_count):
    """Blender's per-point mass (kg) for a body of `vertex_count` points: the body's mass
    spread evenly, within the range Blender accepts."""
    return min(max(material.body_mass / max(vertex_count, 1), 1e-3), 50000.0)


def configure_soft_body(body, settings):
    modifier = body.modifiers.new("Softbody", "SOFT_BODY")
    soft = body.soft_body
    material = settings.material
    soft.use_goal = False  # Blender pins vertices to their rest place by default
    soft.use_edges = True
    soft.pull = material.pull
    soft.push = material.push
    soft.bend = material.bend
    # The body's mass spread over its points, and air drag per kg of it (settings.py says why).
    soft.mass = point_mass(material, len(body.data.vertices))
    soft.damping = material.damping
    soft.friction = material.air_friction * soft.mass
    soft.use_stiff_quads = material.use_stiff_quads
    soft.shear = material.shear
    soft.use_self_collision = material.use_self_collision
    soft.use_auto_step = True
    soft.error_threshold = material.error_threshold
    soft.step_min = material.step_min
    soft.step_max = material.step_max
    soft.ball_size = material.ball_size
    soft.ball_stiff = material.ball_stiff
    soft.ball_damp = material.ball_damp
    modifier.point_cache.frame_start = 1
    modifier.point_cache.frame_end = settings.frame_count
    return modifier


def add_floor(scene, settings, name):
    half = 10.0 * BODY_SIZE_M  # wide enough that a body bouncing sideways stays over it
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(-half, -half, 0.0), (half, -half, 0.0), (half, half, 0.0), (-half, half, 0.0)], [], [(0, 1, 2, 3)])
    floor = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(floor)
    floor.color = (0.55, 0.57, 0.6, 1.0)  # object colours show in Workbench renders
    floor.modifiers.new("Collision", "COLLISION")
    floor.collision.damping = settings.floor.damping
    floor.collision.thickness_outer = settings.floor.thickness_outer
    floor.collision.thickness_inner = settings.floor.thickness_inner
    floor.collision.cloth_friction = settings.floor.friction
    return floor


def add_camera_and_light(scene, name):
    """A view of the drop, so the scene renders as it is."""
    camera = bpy.data.objects.new(f"{name} camera", bpy.data.cameras.new(f"{name} camera"))
    # One size above the floor, 6 sizes away, tilted 2 degrees down: the whole fall (top
    # starts 2 sizes up) and the floor contact fit in a 16:9 frame.
    camera.location = (0.0, -6.0 * BODY_SIZE_M, 1.0 * BODY_SIZE_M)
    camera.rotation_euler = (1.53, 0.0, 0.0)
    scene.collection.objects.link(camera)
    scene.camera = camera
    light = bpy.data.objects.new(f"{name} sun", bpy.data.lights.new(f"{name} sun", "SUN"))
    light.rotation_euler = (0.6, 0.2, 0.4)
    scene.collection.objects.link(light)


def new_drop_scene(name, settings):
    scene = bpy.data.scenes.new(name)
    scene.frame_start = 1
    scene.frame_end = settings.frame_count
    scene.frame_current = 1
    scene.render.fps = settings.fps
    scene.render.fps_base = 1.0
    scene.use_gravity = True
    scene.gravity = (0.0, 0.0, -9.81)
    return scene


TESTED_COLOR = (0.95, 0.45, 0.1, 1.0)
REFERENCE_COLOR = (0.15, 0.45, 0.8, 1.0)


def build_body(context, scene, mesh, settings, label, x_offset=0.0, color=TESTED_COLOR):
    """Turn `mesh` (a world-space copy) into the soft body in `scene`, which must be shown.

    Returns (body, scale, resolution). Takes ownership of `mesh`.
    """
    try:
        scale = place_body(mesh, settings.drop_height)
    except ValueError:
        bpy.data.meshes.remove(mesh)
        raise
    resolution = {"mode": "ORIGINAL", "method": "copy of the evaluated mesh", "vertex_count": len(mesh.vertices)}
    if settings.resolution.mode == "VERTEX_BUDGET":
        mesh, resolution = remesh_to_budget(context, scene, mesh, settings.resolution.vertex_budget)
    if x_offset:
        mesh.transform(Matrix.Translation(Vector((x_offset, 0.0, 0.0))))
    body = bpy.data.objects.new(f"{label} body", mesh)
    body.color = color
    scene.collection.objects.link(body)
    configure_soft_body(body, settings)
    return body, scale, resolution


def remove_drop_scene(scene):
    """Delete the scene and everything the drop test created for it."""
    for obj in list(scene.collection.objects):
        data = obj.data
        bpy.data.objects.remove(obj)
        if data is not None and data.users == 0:
            if isinstance(data, bpy.types.Mesh):
                bpy.data.meshes.remove(data)
            elif isinstance(data, bpy.types.Camera):
                bpy.data.cameras.remove(data)
            elif isinstance(data, bpy.types.Light):
                bpy.data.lights.remove(data)
    bpy.data.scenes.remove(scene)
