"""Small helpers between Blender data and the native module: numpy views of meshes and
point clouds (always through `foreach_get`/`foreach_set`, never per-element Python loops),
fingerprints for staleness, and new objects from arrays."""
import hashlib
import os

import bpy
import numpy as np

# Above this many points the input is subsampled before it crosses into the native call:
# the encoder sees a few thousand points, and 10 million float32 points are already 120 MB.
MAX_INPUT_POINTS = 10_000_000


def native():
    """The native module, installed by Blender from the extension's wheel."""
    try:
        import meshflow_native
    except ImportError as error:  # pragma: no cover - only when the wheel is missing
        raise RuntimeError(
            f"the native module meshflow_native is not installed ({error}); reinstall the Mesh Flow extension"
        ) from error
    return meshflow_native


def native_threads(context=None):
    """The `threads` argument of a native call: the add-on preference when it is set (> 0),
    else Blender's own setting (Scene > Render > Performance > Threads) when that is Fixed,
    else 0, which the native module reads as every core but one (one left to Blender's UI).
    The native module keeps one pool and resizes it only when this number changes."""
    from . import preferences

    context = context or bpy.context
    threads = preferences.get(context).threads
    if threads > 0:
        return threads
    scene = getattr(context, "scene", None)
    if scene is not None and scene.render.threads_mode == "FIXED":
        return scene.render.threads
    return 0


# --- meshes -> arrays --------------------------------------------------------------------
# The generic attribute API reads Blender's arrays directly; the legacy per-element RNA
# collections (`mesh.loops`, `mesh.loop_triangles`) are 20-80x slower for the same data
# (0.53 s against 0.007 s for the corners of 1.3M triangles).

def positions(mesh):
    """Vertex positions float32 [V,3] of a Mesh datablock."""
    out = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    attribute = mesh.attributes.get("position")
    if attribute is not None:
        attribute.data.foreach_get("vector", out)
    else:
        mesh.vertices.foreach_get("co", out)
    return out.reshape(-1, 3)


def corner_vertices(mesh):
    """The vertex of every face corner (loop), int32 [L]."""
    out = np.empty(len(mesh.loops), dtype=np.int32)
    attribute = mesh.attributes.get(".corner_vert")
    if attribute is not None:
        attribute.data.foreach_get("value", out)
    else:
        mesh.loops.foreach_get("vertex_index", out)
    return out


def all_triangles(mesh):
    # Every polygon has at least three corners, so 3 per polygon means exactly three each.
    return len(mesh.loops) == 3 * len(mesh.polygons)


def triangle_arrays(mesh):
    """(vertices float32 [V,3], triangles int32 [T,3], polygon of each triangle int32 [T]) of a
    Mesh datablock. A triangle mesh is read as it is; otherwise the triangles are Blender's
    own loop triangulation, so n-gons are checked as the triangles Blender renders and
    simulates."""
    vertices = positions(mesh)
    if all_triangles(mesh):
        triangles = corner_vertices(mesh).reshape(-1, 3)
        return vertices, triangles, np.arange(len(triangles), dtype=np.int32)
    mesh.calc_loop_triangles()
    triangles = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", triangles)
    polygon_of_triangle = np.empty(len(mesh.loop_triangles), dtype=np.int32)
    mesh.loop_triangle_polygons.foreach_get("value", polygon_of_triangle)
    return vertices, triangles.reshape(-1, 3), polygon_of_triangle


def mesh_fingerprint(mesh):
    """Digest of positions and polygon corners: equal exactly when the geometry is."""
    corners = corner_vertices(mesh)
    starts = None
    if not all_triangles(mesh):
        starts = np.empty(len(mesh.polygons), dtype=np.int32)
        mesh.polygons.foreach_get("loop_start", starts)
    return _digest(positions(mesh), corners, len(mesh.polygons), starts)


def bmesh_fingerprint(bm):
    """The same digest as `mesh_fingerprint`, for the edit-mode BMesh (the Mesh datablock
    is not synced while in Edit Mode). Python loops: used only for moderate sizes."""
    bm.verts.index_update()
    vertices = np.array([v.co[:] for v in bm.verts], dtype=np.float32).reshape(-1, 3)
    corners = np.array([loop.vert.index for face in bm.faces for loop in face.loops], dtype=np.int32)
    starts = None
    if len(corners) != 3 * len(bm.faces):
        sizes = np.array([len(face.loops) for face in bm.faces], dtype=np.int32)
        starts = (np.cumsum(sizes) - sizes).astype(np.int32)
    return _digest(vertices, corners, len(bm.faces), starts)


def _digest(vertices, corners, polygon_count, starts):
    digest = hashlib.blake2b(digest_size=16)
    # Arrays go in through the buffer protocol: no copies.
    digest.update(np.array([len(vertices), len(corners), polygon_count], dtype=np.int64))
    digest.update(np.ascontiguousarray(vertices, dtype=np.float32))
    digest.update(np.ascontiguousarray(corners, dtype=np.int32))
    if starts is not None:
        digest.update(np.ascontiguousarray(starts, dtype=np.int32))
    return digest.hexdigest()


class EvaluatedMesh:
    """The object's mesh with modifiers applied, for the duration of a `with` block."""

    def __init__(self, obj, depsgraph):
        self.evaluated = obj.evaluated_get(depsgraph)
        self.mesh = None

    def __enter__(self):
        self.mesh = self.evaluated.to_mesh()
        return self.mesh

    def __exit__(self, *exc):
        self.evaluated.to_mesh_clear()
        return False


# --- point clouds -> arrays ---------------------------------------------------------------

def kind_of(obj):
    """'an empty object', 'a camera object', 'a point cloud object': an object's type in words,
    with the right article."""
    words = obj.type.lower().replace("_", " ")
    return f"{'an' if words[0] in 'aeiou' else 'a'} {words} object"


class InputError(Exception):
    """Input an operator cannot use; the message is shown to the artist as it is."""


def point_array(obj, depsgraph):
    """Points (float32 [N,3], object space) of a Point Cloud object or a mesh without faces,
    evaluated with modifiers. Raises InputError with the reason otherwise."""
    evaluated = obj.evaluated_get(depsgraph)
    if obj.type == "POINTCLOUD":
        cloud = evaluated.data
        points = np.empty(len(cloud.points) * 3, dtype=np.float32)
        if len(cloud.points):
            cloud.attributes["position"].data.foreach_get("vector", points)
        return points.reshape(-1, 3)
    if obj.type == "MESH":
        with EvaluatedMesh(obj, depsgraph) as mesh:
            return positions(mesh)
    raise InputError(f'"{obj.name}" is {kind_of(obj)}; use a mesh or a point cloud')


def validated_points(points):
    """Checks a point array for what reconstruction needs, and subsamples above
    MAX_INPUT_POINTS. Returns (points, note) where note says what was done, or ''."""
    if len(points) == 0:
        raise InputError("the input has no points")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        bad = int((~finite).sum())
        first = int(np.flatnonzero(~finite)[0])
        raise InputError(f"{bad} of {len(points)} points have NaN or infinite coordinates (first: point {first})")
    if len(points) < 4:
        raise InputError(f"the input has only {len(points)} points; at least 4 are needed for a surface")
    note = ""
    if len(points) > MAX_INPUT_POINTS:
        keep = np.random.default_rng(0).choice(len(points), MAX_INPUT_POINTS, replace=False)
        note = f"subsampled {len(points):,} points to {MAX_INPUT_POINTS:,}"
        points = points[np.sort(keep)]
    return np.ascontiguousarray(points, dtype=np.float32), note


# --- arrays -> objects --------------------------------------------------------------------

def new_mesh(name, vertices, faces, uvs=None, uv_name="SphereUV"):
    """A Mesh datablock from float32 [V,3] vertices and [F,3] triangles; per-vertex uvs
    [V,2] become a UV map, with the u seam unwrapped per face so no face spans the sphere."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float32)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", vertices.ravel())
    mesh.loops.add(faces.size)
    mesh.loops.foreach_set("vertex_index", faces.ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(faces), 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    if uvs is not None:
        corner_uvs = seam_unwrapped_corner_uvs(np.asarray(uvs, dtype=np.float32), faces)
        layer = mesh.uv_layers.new(name=uv_name)
        layer.data.foreach_set("uv", corner_uvs.ravel())
    return mesh


def seam_unwrapped_corner_uvs(uvs, faces):
    """Per-corner UVs [F*3,2] from per-vertex sphere UVs: a face whose corners straddle the
    u = 0/1 seam gets its small u values shifted by +1, so it maps to a thin strip instead of
    a band across the whole texture."""
    corner = uvs[faces]  # [F,3,2]
    u = corner[:, :, 0]
    straddles = (u.max(axis=1) - u.min(axis=1)) > 0.5
    u_fixed = np.where(straddles[:, None] & (u < 0.5), u + 1.0, u)
    corner = np.stack([u_fixed, corner[:, :, 1]], axis=2)
    return corner.reshape(-1, 2).astype(np.float32)


def link_like(new_obj, source, context):
    """Put `new_obj` in the collections of `source` (or the active collection)."""
    collections = list(source.users_collection) if source is not None else []
    if not collections:
        collections = [context.collection or context.scene.collection]
    for collection in collections:
        collection.objects.link(new_obj)


def unique_name(base):
    """`base` if free among objects, else `base.001`, like Blender would name it."""
    if base not in bpy.data.objects:
        return base
    index = 1
    while f"{base}.{index:03d}" in bpy.data.objects:
        index += 1
    return f"{base}.{index:03d}"


# --- far from the origin -------------------------------------------------------------------
# A georeferenced scan sits 1e6-1e7 units from its origin, where float32 (Blender's storage)
# resolves 0.06-1 unit: a mesh built and stored there is quantised into zero-area and
# self-intersecting faces. Work in a frame centred on the cloud instead, and carry the centre
# in the new object's transform (float32 too, but a transform only moves the mesh rigidly).

def centred(points):
    """(points float32 [N,3] relative to their bounding-box centre, the centre float64 [3]).

    Contract: the subtraction runs in float64, so the local points are the stored float32
    coordinates minus the centre with one rounding; the centre of an empty array is 0."""
    if len(points) == 0:
        return np.ascontiguousarray(points, dtype=np.float32), np.zeros(3)
    wide = np.asarray(points, dtype=np.float64)
    # Rounded to float32 first: the object's transform stores it so, and then the transform
    # adds back exactly what was subtracted.
    centre = ((wide.min(axis=0) + wide.max(axis=0)) / 2.0).astype(np.float32).astype(np.float64)
    return np.ascontiguousarray(wide - centre, dtype=np.float32), centre


def place_like(new_obj, source, matrix_world):
    """Give `new_obj` the parent (and parent inverse) of `source`, then `matrix_world`, so it
    sits in the outliner where its source does and moves with the same parent."""
    if source is not None and source.parent is not None:
        new_obj.parent = source.parent
        new_obj.parent_type = source.parent_type
        if source.parent_type == "BONE":
            new_obj.parent_bone = source.parent_bone
        new_obj.matrix_parent_inverse = source.matrix_parent_inverse.copy()
    if matrix_world is not None:
        new_obj.matrix_world = matrix_world


# --- what a result was made from -------------------------------------------------------------
# Recorded on every reconstruction so that Fit to Points, pressed next with the result active,
# fits the cloud the result came from rather than re-meshing the result itself.
SOURCE_OBJECT_KEY = "meshflow_source_object"
SOURCE_FILE_KEY = "meshflow_source_file"


def record_source(new_obj, source, filepath):
    """Record the source object (an ID reference: it follows renames) or the point file."""
    if source is not None:
        new_obj[SOURCE_OBJECT_KEY] = source
    elif filepath:
        new_obj[SOURCE_FILE_KEY] = filepath


def recorded_source(obj):
    """('OBJECT', object) / ('FILE', path) a reconstruction was made from, ('MISSING', what)
    when that is gone, or (None, None) when `obj` is not a reconstruction."""
    if obj is None:
        return None, None
    if SOURCE_OBJECT_KEY in obj.keys():
        source = obj[SOURCE_OBJECT_KEY]
        if isinstance(source, bpy.types.Object) and source.name in bpy.data.objects and source.users:
            return "OBJECT", source
        return "MISSING", f'the object it was reconstructed from ("{obj.get("meshflow_source", "?")}")'
    if SOURCE_FILE_KEY in obj.keys():
        path = obj[SOURCE_FILE_KEY]
        return ("FILE", path) if os.path.isfile(path) else ("MISSING", f"the point file {path}")
    return None, None
