"""Reconstruct from image: a certified manifold mesh from one picture (single-view NMF). The
image is a PNG/JPEG file or an image datablock; its alpha, when it has one, is the object's
mask. The new object is placed at the 3D cursor and named after the image; the image is
never modified.

A datablock's `pixels` are float RGBA with the bottom row first; the native call wants the
top row first, so the array is flipped here. Headless `execute()` does all the work; in the
UI `invoke()` runs the native call on a worker thread (GIL released), polls its Progress for
the progress bar, and Esc cancels it, as Reconstruct does."""
import os

import bpy
import numpy as np
from bpy.props import IntProperty, StringProperty

from .. import lib, preferences
from . import native_job
from .reconstruct import MESHFLOW_OT_reconstruct, load_model

SHIPPED_SVR_MODEL = os.path.join(os.path.dirname(os.path.dirname(__file__)), "models", "svr-small.safetensors")

def load_svr_model(path):
    return native_job.cached_model("SvrModel", path)


def datablock_pixels(image):
    """An image datablock's pixels as float32 [H,W,C], top row first (Blender stores the
    bottom row first). Raises lib.InputError when it has none."""
    width, height = image.size
    if width == 0 or height == 0:
        raise lib.InputError(f'The image "{image.name}" has no pixels (is its file missing?)')
    channels = image.channels
    flat = np.empty(width * height * channels, dtype=np.float32)
    image.pixels.foreach_get(flat)
    return np.ascontiguousarray(flat.reshape(height, width, channels)[::-1])


class ImageJob(native_job.NativeJob):
    """Everything a reconstruction from an image needs, gathered on the main thread."""

    def __init__(self, image, name, location, svr_path, nmf_path, rtol, threads, template_level):
        super().__init__()
        self.image = image
        self.name = name
        self.location = location
        self.svr_path = svr_path
        self.nmf_path = nmf_path
        self.rtol = rtol
        self.threads = threads
        self.template_level = template_level

    def call(self):
        return lib.native().reconstruct_image(
            load_svr_model(self.svr_path), load_model(self.nmf_path), self.image,
            template_level=self.template_level, rtol=self.rtol, progress=self.progress,
            threads=self.threads)


def _image_names(self, context, edit_text):
    return [image.name for image in bpy.data.images if edit_text.lower() in image.name.lower()]


class MESHFLOW_OT_reconstruct_image(native_job.NativeJobOperator, bpy.types.Operator):
    """Reconstruct a closed manifold mesh from one image (a PNG/JPEG file or an image
    datablock; alpha is the mask); the new object is placed at the 3D cursor"""

    bl_idname = "meshflow.reconstruct_image"
    bl_label = "Reconstruct from Image"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(
        name="Image File", subtype="FILE_PATH", default="",
        description="PNG or JPEG to reconstruct (used when no image datablock is chosen)")
    image_name: StringProperty(
        name="Image", default="", search=_image_names,
        description="An image datablock to reconstruct from (its pixels; the image is not changed)")
    svr_model: StringProperty(
        name="Single-View Model", subtype="FILE_PATH", default="",
        description="Image-to-points weights; empty: the model shipped with the extension")
    template_level: IntProperty(
        name="Template Level", default=4, min=2, max=6,
        description="Icosphere subdivision of the template: 4 gives 2562 vertices, as in the paper")

    _thread_name = "meshflow-reconstruct-image"
    _batch_types = frozenset()  # one image per run; selected objects are not its input

    @classmethod
    def poll(cls, context):
        if not os.path.isfile(SHIPPED_SVR_MODEL) and not bpy.app.background:
            cls.poll_message_set("This build of the extension has no single-view model (models/svr-small.safetensors)")
            return False
        if context.mode != "OBJECT":
            cls.poll_message_set("Reconstruct from Image works in Object Mode")
            return False
        return True

    def running_message(self):
        return "Reconstructing from the image... (Esc cancels)"

    def _gather(self, context):
        prefs = preferences.get(context)
        nmf_path = preferences.model_path(context)
        if not nmf_path or not os.path.isfile(nmf_path):
            raise lib.InputError(f"The NMF model file {nmf_path or '(none)'} does not exist: "
                                 "set one in Preferences > Add-ons > Mesh Flow")
        svr_path = bpy.path.abspath(self.svr_model) if self.svr_model else SHIPPED_SVR_MODEL
        if not os.path.isfile(svr_path):
            raise lib.InputError(f"The single-view model file {svr_path} does not exist")
        if self.image_name:
            image = bpy.data.images.get(self.image_name)
            if image is None:
                raise lib.InputError(f'There is no image named "{self.image_name}"')
            pixels, name = datablock_pixels(image), image.name
        elif self.filepath:
            pixels = bpy.path.abspath(self.filepath)
            if not os.path.isfile(pixels):
                raise lib.InputError(f"The image file {pixels} does not exist")
            name = os.path.splitext(os.path.basename(pixels))[0]
        else:
            raise lib.InputError("No image: choose an image datablock or an image file")
        return ImageJob(pixels, name, context.scene.cursor.location.copy(), svr_path, nmf_path,
                        prefs.solver_tolerance, lib.native_threads(context), self.template_level)

    def _finish(self, context, job):
        native = lib.native()
        if isinstance(job.error, native.Cancelled):
            self.report({"WARNING"}, "Reconstruction cancelled; nothing was created")
            return {"CANCELLED"}
        if job.error is not None:
            kind = "" if isinstance(job.error, (OSError, ValueError)) else f" ({type(job.error).__name__})"
            self.report({"ERROR"}, f"Reconstruction from {job.name} failed{kind}: {job.error}")
            return {"CANCELLED"}
        result = job.result
        base = job.name + "_meshflow"
        mesh = lib.new_mesh(base, result["vertices"], result["faces"], uvs=result["uvs"])
        obj = bpy.data.objects.new(lib.unique_name(base), mesh)
        lib.link_like(obj, None, context)
        obj.location = job.location
        obj["meshflow_source"] = job.name
        obj["meshflow_template_level"] = job.template_level
        obj["meshflow_certified"] = bool(result["certified"])
        for other in context.view_layer.objects.selected:
            other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        MESHFLOW_OT_reconstruct._store_report(obj, mesh, result)
        summary = (f'"{obj.name}" from the image {job.name} ({len(result["points"])} predicted points): '
                   f'{len(result["vertices"])} vertices, {len(result["faces"])} faces in {job.seconds:.1f} s')
        if result["certified"]:
            self.report({"INFO"}, summary + ", certified manifold")
        else:
            self.report({"WARNING"}, summary + ", NOT certified: " + "; ".join(result["defects"]))
        return {"FINISHED"}


classes = (MESHFLOW_OT_reconstruct_image,)
