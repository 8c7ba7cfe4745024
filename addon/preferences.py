"""Add-on preferences: the NMF model file, the solver tolerance, the native thread count and
Fit to Points' default budgets."""
import os

import bpy
from bpy.props import FloatProperty, IntProperty, StringProperty

# The models shipped inside the extension; the point-cloud one is the default when the
# preference is empty.
_SHIPPED_MODEL_DIR = os.path.join(os.path.dirname(__file__), "models")


# The point-cloud model the extension ships (models/MODEL_CARD.md); named, not searched for,
# because the same folder also holds the single-view model.
SHIPPED_MODEL_NAME = "nmf-small.safetensors"


def shipped_model_path():
    """The point-cloud model shipped in the extension's models/ folder, or '' when absent."""
    path = os.path.join(_SHIPPED_MODEL_DIR, SHIPPED_MODEL_NAME)
    return path if os.path.isfile(path) else ""


class MeshflowPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    model_path: StringProperty(
        name="Model File",
        subtype="FILE_PATH",
        default="",
        description="NMF weights (.safetensors with its .json config, or the authors' torch checkpoint); "
        "empty: the model shipped with the extension",
    )
    solver_tolerance: FloatProperty(
        name="Solver Tolerance",
        default=1e-5,
        min=1e-9,
        max=1e-1,
        precision=7,
        description="Relative and absolute tolerance of the adaptive ODE solver (the paper uses 1e-5); "
        "smaller is slower and follows the flow more closely",
    )
    threads: IntProperty(
        name="Threads",
        default=0,
        min=0,
        max=256,
        description="Threads for native work (check, reconstruct, fit, smooth); 0 follows the scene's "
        "Performance > Threads when it is Fixed, else every core but one",
    )
    fit_time_budget: FloatProperty(
        name="Fit Time Budget",
        default=30.0,
        min=0.1,
        max=3600.0,
        unit="TIME_ABSOLUTE",
        description="Default seconds of fitting for Fit to Points",
    )
    fit_iterations: IntProperty(
        name="Fit Iterations",
        default=0,
        min=0,
        max=1_000_000,
        description="Default most optimisation steps for Fit to Points; 0: no limit (the time budget stops it)",
    )

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "model_path")
        if not self.model_path:
            shipped = shipped_model_path()
            layout.label(text=f"Using shipped model: {os.path.basename(shipped)}" if shipped
                         else "No model is shipped yet: choose a model file", icon="INFO")
        layout.prop(self, "solver_tolerance")
        layout.prop(self, "threads")
        row = layout.row()
        row.prop(self, "fit_time_budget")
        row.prop(self, "fit_iterations")


def get(context=None):
    """This add-on's preferences."""
    context = context or bpy.context
    return context.preferences.addons[__package__].preferences


def model_path(context=None):
    """The model file to use: the preference, else the shipped one; '' when there is none."""
    path = bpy.path.abspath(get(context).model_path) if get(context).model_path else shipped_model_path()
    return path


classes = (MeshflowPreferences,)
