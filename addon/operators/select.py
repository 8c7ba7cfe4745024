"""Report rows: in Edit Mode a click selects the offending vertices, edges or faces, as
the 3D-Print Toolbox's rows do."""
import bmesh
import bpy
import numpy as np
from bpy.props import StringProperty

from .. import report


def _select_mode(context, bm, kind):
    flags = {"VERT": (True, False, False), "EDGE": (False, True, False), "FACE": (False, False, True)}[kind]
    context.tool_settings.mesh_select_mode = flags
    bm.select_mode = {kind}


class MESHFLOW_OT_select_report_row(bpy.types.Operator):
    """Select the elements of this problem (Edit Mode)"""

    bl_idname = "meshflow.select_report_row"
    bl_label = "Select Problem Elements"
    bl_options = {"REGISTER", "UNDO"}

    row: StringProperty(name="Row", description="Report key of the problem to select, e.g. boundary_edges")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        if obj is None or obj.type != "MESH" or obj.mode != "EDIT":
            cls.poll_message_set("Selecting report rows needs a checked mesh in Edit Mode")
            return False
        return True

    def execute(self, context):
        obj = context.active_object
        if obj is None or obj.type != "MESH" or obj.mode != "EDIT":
            self.report({"ERROR"}, "Selecting report rows needs a mesh in Edit Mode")
            return {"CANCELLED"}
        if self.row not in report.ROW_KINDS:
            self.report({"ERROR"}, f'Unknown report row "{self.row}"; expected one of {", ".join(report.ROW_KINDS)}')
            return {"CANCELLED"}
        entry = report.get(obj)
        if entry is None:
            self.report({"ERROR"}, f'"{obj.name}" has not been checked yet: run Check first')
            return {"CANCELLED"}
        if not entry.indices_match_base:
            self.report({"ERROR"}, "The report was made with modifiers that change the topology, so its "
                        "indices do not match this mesh: run Check again in Edit Mode")
            return {"CANCELLED"}
        if report.refresh(obj, entry, context.evaluated_depsgraph_get()):
            self.report({"ERROR"}, "The mesh changed since it was checked: run Check again")
            return {"CANCELLED"}

        kind = report.ROW_KINDS[self.row]
        indices = np.asarray(entry.defects.get(self.row, np.empty(0, np.uint32)))
        bm = bmesh.from_edit_mesh(obj.data)
        bm.verts.ensure_lookup_table()
        bm.faces.ensure_lookup_table()
        limit = len(entry.polygon_of_triangle) if kind == "FACE" else len(bm.verts)
        if indices.size and int(indices.max()) >= limit:
            self.report({"ERROR"}, "The report's indices do not fit this mesh: run Check again")
            return {"CANCELLED"}
        for elements in (bm.verts, bm.edges, bm.faces):
            for element in elements:
                element.select = False
        _select_mode(context, bm, kind)

        selected = 0
        if kind == "VERT":
            for v in indices.ravel():
                bm.verts[int(v)].select = True
                selected += 1
        elif kind == "EDGE":
            for a, b in indices.reshape(-1, 2):
                va, vb = bm.verts[int(a)], bm.verts[int(b)]
                edge = bm.edges.get((va, vb))
                if edge is not None:
                    edge.select = True
                else:
                    # A diagonal of Blender's triangulation of an n-gon: no real edge.
                    va.select = vb.select = True
                selected += 1
        else:
            polygons = np.unique(entry.polygon_of_triangle[indices.ravel().astype(np.int64)]) if indices.size else []
            for p in polygons:
                bm.faces[int(p)].select = True
            selected = len(polygons)
        bm.select_flush_mode()
        bmesh.update_edit_mesh(obj.data, loop_triangles=False, destructive=False)
        # Our own selection is a geometry update for Blender; the digest is unchanged.
        entry.stale = False

        label = report.ROW_LABELS[self.row].lower()
        noun = {"VERT": "vertices", "EDGE": "edges", "FACE": "faces"}[kind]
        self.report({"INFO"}, f"Selected {selected} {noun} ({label})" if selected else f"No {label} to select")
        return {"FINISHED"}


classes = (MESHFLOW_OT_select_report_row,)
