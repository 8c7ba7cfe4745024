"""Stored check results, one per object, and their staleness.

A check records a fingerprint of the mesh it looked at (positions and polygon corners). A
depsgraph handler re-fingerprints an object whenever its geometry is updated and marks the
report stale when the digest differs, so the panel can say so and the rows refuse to
select elements of a mesh that has changed. Selecting in Edit Mode also counts as a
geometry update for Blender, which is why a digest is compared instead of counting updates.
"""
from dataclasses import dataclass, field

import bmesh
import bpy
import numpy as np

from . import lib

# Above this many vertices the Edit Mode digest (a Python loop over the BMesh) is skipped
# and the report's state is shown as unknown instead of stalling every selection click.
EDIT_MODE_DIGEST_LIMIT = 200_000

# One row per problem: report key, label, the element kind its indices select.
ROWS = (
    ("boundary_edges", "Boundary Edges", "EDGE"),
    ("non_manifold_edges", "Non-Manifold Edges", "EDGE"),
    ("non_manifold_vertices", "Non-Manifold Vertices", "VERT"),
    ("inconsistent_edges", "Inconsistent Normals", "EDGE"),
    ("nm_faces", "Flipped Neighbours (NM-Faces)", "FACE"),
    ("self_intersecting_faces", "Self-Intersections", "FACE"),
    ("duplicate_faces", "Duplicate Faces", "FACE"),
    ("degenerate_faces", "Degenerate Faces", "FACE"),
    ("unwelded_vertices", "Unwelded Vertices", "VERT"),
)
ROW_KINDS = {key: kind for key, _, kind in ROWS}
ROW_LABELS = {key: label for key, label, _ in ROWS}


@dataclass
class StoredCheck:
    object_name: str
    report: dict  # the native report, without "defects"
    defects: dict  # report key -> numpy index array ([K] or [K,2])
    source: str  # "EVALUATED" (with modifiers, Object Mode) or "BASE" (Edit Mode)
    checked_fingerprint: str  # of the mesh that was checked
    base_fingerprint: str  # of the object's own mesh data at check time
    indices_match_base: bool  # vertex/edge/face indices refer to the base mesh
    polygon_of_triangle: np.ndarray  # checked triangle -> polygon of the checked mesh
    stale: bool | None = False  # None: cannot tell (large mesh in Edit Mode)
    extra: dict = field(default_factory=dict)

    def count(self, key):
        value = self.report.get(key, 0)
        return int(value) if isinstance(value, (int, float, bool)) else len(value)


_STORE = {}


def store(entry):
    _STORE[entry.object_name] = entry


def get(obj):
    return _STORE.get(obj.name) if obj is not None else None


def forget(obj_name):
    _STORE.pop(obj_name, None)


def clear():
    _STORE.clear()


def current_fingerprint(obj, entry, depsgraph):
    """Digest of what the entry must be compared with now, or None when it cannot be had
    cheaply (a large mesh in Edit Mode)."""
    if obj.mode == "EDIT":
        bm = bmesh.from_edit_mesh(obj.data)
        if len(bm.verts) > EDIT_MODE_DIGEST_LIMIT:
            return None
        return lib.bmesh_fingerprint(bm)
    if entry.source == "BASE":
        return lib.mesh_fingerprint(obj.data)
    with lib.EvaluatedMesh(obj, depsgraph) as mesh:
        return lib.mesh_fingerprint(mesh)


def expected_fingerprint(obj, entry):
    # In Edit Mode only the base mesh is at hand.
    return entry.base_fingerprint if obj.mode == "EDIT" else entry.checked_fingerprint


def refresh(obj, entry, depsgraph):
    """Recompute the entry's staleness against the object as it is now."""
    now = current_fingerprint(obj, entry, depsgraph)
    entry.stale = None if now is None else (now != expected_fingerprint(obj, entry))
    return entry.stale


@bpy.app.handlers.persistent
def _on_depsgraph_update(scene, depsgraph):
    if not _STORE:
        return
    for update in depsgraph.updates:
        if not update.is_updated_geometry or not isinstance(update.id, bpy.types.Object):
            continue
        entry = _STORE.get(update.id.name)
        obj = bpy.data.objects.get(update.id.name)
        if entry is None or obj is None or obj.type != "MESH":
            continue
        try:
            refresh(obj, entry, depsgraph)
        except (ReferenceError, RuntimeError):
            entry.stale = None


@bpy.app.handlers.persistent
def _on_load(*_args):
    clear()


def register():
    bpy.app.handlers.depsgraph_update_post.append(_on_depsgraph_update)
    bpy.app.handlers.load_post.append(_on_load)


def unregister():
    for handlers, handler in ((bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
                              (bpy.app.handlers.load_post, _on_load)):
        if handler in handlers:
            handlers.remove(handler)
    clear()
