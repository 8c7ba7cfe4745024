"""Single-view reconstruction through the installed extension: `bpy.ops.meshflow.
reconstruct_image` from a file and from an image datablock, `meshflow_native.reconstruct_image`
with arrays, and the `meshflow image` command line. Until the shipped single-view model
exists, the network is a small seeded random-weight model written here in this project's
safetensors layout (a real file loaded by the real loader): these tests check the pipeline
(framing, certification, the new object), not the fidelity of the shape."""
import json
import os
import struct
import subprocess
import zlib

import numpy as np
import pytest

from conftest import ADDON_MODULE, ROOT, undo_context

TEST_NMF_MODEL = os.path.join(ROOT, "native", "nmf", "tests", "fixtures", "nmf_small.pt")
SHIPPED_SVR_MODEL = os.path.join(ROOT, "models", "svr-small.safetensors")


def write_random_svr_model(path, seed=5, channels=(4, 8, 8, 8), feature=16, hidden=(32, 32), points=256):
    """A small SVR network (SvrConfig's `small` encoder layout) with seeded random weights."""
    rng = np.random.default_rng(seed)
    tensors = {}
    inputs = 3
    for i, outputs in enumerate(channels):
        kernel = 5 if i == 0 else 3
        bound = 1.0 / np.sqrt(inputs * kernel * kernel)
        tensors[f"encoder.conv{i + 1}.weight"] = rng.uniform(-bound, bound, (outputs, inputs, kernel, kernel))
        tensors[f"encoder.conv{i + 1}.bias"] = rng.uniform(-0.1, 0.1, outputs)
        inputs = outputs
    for name, (rows, cols) in {"encoder.fc": (feature, inputs), "decoder.0": (hidden[0], feature),
                               "decoder.2": (hidden[1], hidden[0]), "decoder.4": (points * 3, hidden[1])}.items():
        tensors[f"{name}.weight"] = rng.uniform(-1, 1, (rows, cols)) / np.sqrt(cols)
        tensors[f"{name}.bias"] = rng.uniform(-0.1, 0.1, rows)
    header, offset, blobs = {}, 0, []
    for name in sorted(tensors):
        blob = np.ascontiguousarray(tensors[name], dtype="<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(tensors[name].shape), "data_offsets": [offset, offset + len(blob)]}
        offset += len(blob)
        blobs.append(blob)
    encoded = json.dumps(header).encode()
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(encoded)) + encoded + b"".join(blobs))
    config = {"encoder": {"kind": "small", "channels": list(channels), "feature": feature},
              "decoder_hidden": list(hidden), "points": points, "preprocessing": "plain",
              "background": [1.0, 1.0, 1.0]}
    with open(os.path.splitext(path)[0] + ".json", "w", encoding="utf-8") as f:
        json.dump(config, f)
    return path


@pytest.fixture
def svr_model(tmp_path):
    return write_random_svr_model(str(tmp_path / "svr-random.safetensors"))


def disc_rgba(width=90, height=70, dtype=np.uint8):
    """An orange disc on a transparent canvas, top row first."""
    y, x = np.mgrid[0:height, 0:width]
    inside = (x - 50) ** 2 + (y - 30) ** 2 < 20 ** 2
    image = np.zeros((height, width, 4), dtype=np.float32)
    image[..., :3] = (0.8, 0.4, 0.2)  # exact in 8 and 16 bits
    image[..., 3] = inside
    if dtype == np.uint8:
        return (image * 255).round().astype(np.uint8)
    if dtype == np.uint16:
        return (image * 65535).round().astype(np.uint16)
    return image


def write_png(bpy, path, pixels_top_first):
    """Saves an RGBA float image through Blender itself (a real PNG file)."""
    height, width = pixels_top_first.shape[:2]
    image = bpy.data.images.new("to_save", width, height, alpha=True)
    image.pixels.foreach_set(np.ascontiguousarray(pixels_top_first[::-1], dtype=np.float32).ravel())
    image.filepath_raw = path
    image.file_format = "PNG"
    image.save()
    bpy.data.images.remove(image)


def set_models(bpy, nmf=TEST_NMF_MODEL):
    bpy.context.preferences.addons[ADDON_MODULE].preferences.model_path = nmf


def assert_certified_single_shell(obj):
    assert obj.get("meshflow_certified") is True
    assert "SphereUV" in obj.data.uv_layers


# --- the native function --------------------------------------------------------------

def test_native_reconstruct_image_from_arrays_and_files(blender, native, svr_model, tmp_path):
    svr = native.SvrModel(svr_model)
    assert svr.points == 256 and svr.input_size == (137, 137)
    nmf = native.Model(TEST_NMF_MODEL)
    result = native.reconstruct_image(svr, nmf, disc_rgba(), template_level=2, max_certification_rounds=1)
    assert result["certified"] and result["report"]["shells"] == 1
    assert result["vertices"].shape == (162, 3) and result["points"].shape == (256, 3)
    assert result["masked"] and result["image_size"] == (90, 70)
    # Around the origin, about unit size.
    assert np.abs(result["points"].mean(axis=0)).max() < 1e-4

    # uint16 and float32 of the same picture give the same network input, so the same mesh.
    for dtype in (np.uint16, np.float32):
        other = native.reconstruct_image(svr, nmf, disc_rgba(dtype=dtype), template_level=2, max_certification_rounds=1)
        assert np.allclose(other["points"], result["points"], atol=1e-4), dtype
    # Grayscale (H, W) and (H, W, 1) are converted, not rejected.
    gray = disc_rgba()[..., 0]
    assert not native.reconstruct_image(svr, nmf, gray, template_level=2)["masked"]
    assert native.reconstruct_image(svr, nmf, gray[..., None], template_level=2)["vertices"].shape == (162, 3)
    # The authors' quirks change what the network sees.
    quirks = native.reconstruct_image(svr, nmf, disc_rgba(), template_level=2, official_quirks=True)
    assert quirks["preprocessing"] == "authors_quirks" and not np.allclose(quirks["points"], result["points"])

    progress = native.Progress()
    progress.cancel()
    with pytest.raises(native.Cancelled):
        native.reconstruct_image(svr, nmf, disc_rgba(), template_level=2, progress=progress)


def test_native_reconstruct_image_bad_input(blender, native, svr_model, tmp_path):
    svr, nmf = native.SvrModel(svr_model), native.Model(TEST_NMF_MODEL)
    with pytest.raises(ValueError, match="1×1"):
        native.reconstruct_image(svr, nmf, np.zeros((1, 1, 3), np.uint8))
    with pytest.raises(ValueError, match="empty image"):
        native.reconstruct_image(svr, nmf, np.zeros((0, 5, 3), np.uint8))
    with pytest.raises(ValueError, match="fully transparent"):
        native.reconstruct_image(svr, nmf, np.zeros((20, 20, 4), np.uint8))
    with pytest.raises(ValueError, match="uint8, uint16 or float32"):
        native.reconstruct_image(svr, nmf, np.zeros((20, 20, 3), np.int64))
    with pytest.raises(ValueError, match="shape"):
        native.reconstruct_image(svr, nmf, np.zeros((20, 20, 7), np.uint8))
    text = tmp_path / "notes.png"
    text.write_text("not an image")
    with pytest.raises(ValueError, match="not an image"):
        native.reconstruct_image(svr, nmf, str(text))
    with pytest.raises(FileNotFoundError):
        native.reconstruct_image(svr, nmf, str(tmp_path / "missing.png"))
    with pytest.raises(OSError, match="SVR"):
        native.SvrModel(TEST_NMF_MODEL)


# --- the operator -----------------------------------------------------------------------

def test_operator_from_a_file_places_the_mesh_at_the_cursor(factory_scene, svr_model, tmp_path):
    bpy = factory_scene
    set_models(bpy)
    path = str(tmp_path / "chair_photo.png")
    write_png(bpy, path, disc_rgba(dtype=np.float32))
    before = open(path, "rb").read()
    bpy.context.scene.cursor.location = (1.0, 2.0, -0.5)
    assert bpy.ops.meshflow.reconstruct_image(filepath=path, svr_model=svr_model, template_level=2) == {"FINISHED"}
    obj = bpy.context.active_object
    assert obj.name == "chair_photo_meshflow"
    assert tuple(obj.location) == pytest.approx((1.0, 2.0, -0.5))
    assert len(obj.data.vertices) == 162 and len(obj.data.polygons) == 320
    assert_certified_single_shell(obj)
    report = tmp_path / "report.json"
    assert bpy.ops.meshflow.check(report_path=str(report)) == {"FINISHED"}
    checked = json.loads(report.read_text())
    assert checked["shells"] == 1 and checked["watertight"] and checked["self_intersecting_faces"] == 0
    assert open(path, "rb").read() == before, "the image file is untouched"


def test_operator_from_a_datablock_leaves_it_unchanged_and_undo_removes_the_result(factory_scene, svr_model):
    bpy = factory_scene
    set_models(bpy)
    image = bpy.data.images.new("Photo", 90, 70, alpha=True)
    # Blender stores the bottom row first.
    image.pixels.foreach_set(np.ascontiguousarray(disc_rgba(dtype=np.float32)[::-1]).ravel())
    before = np.empty(90 * 70 * 4, np.float32)
    image.pixels.foreach_get(before)
    with undo_context(bpy):
        bpy.ops.ed.undo_push(message="before reconstruct from image")
        assert bpy.ops.meshflow.reconstruct_image(
            "EXEC_DEFAULT", True, image_name="Photo", svr_model=svr_model, template_level=2) == {"FINISHED"}
        obj = bpy.data.objects["Photo_meshflow"]
        assert_certified_single_shell(obj)
        after = np.empty_like(before)
        bpy.data.images["Photo"].pixels.foreach_get(after)
        assert np.array_equal(after, before), "the image datablock is untouched"
        bpy.ops.ed.undo()
    assert "Photo_meshflow" not in bpy.data.objects


def test_operator_flips_datablock_rows(factory_scene, native, svr_model, tmp_path):
    """The datablock's pixels and the same picture from a file give the same mesh."""
    bpy = factory_scene
    set_models(bpy)
    picture = disc_rgba(dtype=np.float32)
    picture[5:15, 5:25, 3] = 1.0  # an asymmetric blob: a missed flip would change the crop
    path = str(tmp_path / "asym.png")
    write_png(bpy, path, picture)
    image = bpy.data.images.load(path)
    bpy.ops.meshflow.reconstruct_image(filepath=path, svr_model=svr_model, template_level=2)
    bpy.ops.meshflow.reconstruct_image(image_name=image.name, svr_model=svr_model, template_level=2)
    from_file = bpy.data.objects["asym_meshflow"].data
    from_block = bpy.data.objects[f"{image.name}_meshflow"].data
    a = np.empty(len(from_file.vertices) * 3, np.float32)
    b = np.empty_like(a)
    from_file.vertices.foreach_get("co", a)
    from_block.vertices.foreach_get("co", b)
    assert np.allclose(a, b, atol=1e-3)


def test_operator_bad_input(factory_scene, svr_model, tmp_path):
    bpy = factory_scene
    set_models(bpy)
    with pytest.raises(RuntimeError, match="No image"):
        bpy.ops.meshflow.reconstruct_image(svr_model=svr_model)
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.meshflow.reconstruct_image(filepath=str(tmp_path / "missing.png"), svr_model=svr_model)
    text = tmp_path / "notes.png"
    text.write_text("not an image")
    with pytest.raises(RuntimeError, match="not an image"):
        bpy.ops.meshflow.reconstruct_image(filepath=str(text), svr_model=svr_model)
    tiny = str(tmp_path / "tiny.png")
    write_png(bpy, tiny, np.ones((1, 1, 4), np.float32))
    with pytest.raises(RuntimeError, match="1×1"):
        bpy.ops.meshflow.reconstruct_image(filepath=tiny, svr_model=svr_model)
    with pytest.raises(RuntimeError, match='no image named "Nope"'):
        bpy.ops.meshflow.reconstruct_image(image_name="Nope", svr_model=svr_model)
    with pytest.raises(RuntimeError, match="single-view model"):
        bpy.ops.meshflow.reconstruct_image(filepath=tiny, svr_model=str(tmp_path / "none.safetensors"))
    assert not [o for o in bpy.data.objects if o.name.endswith("_meshflow")]


def png_bytes(width, height, bits, colour_type, rows):
    """A PNG of the given rows (filter bytes added), written byte by byte."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, bits, colour_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(b"".join(b"\0" + row for row in rows), 9)) + chunk(b"IEND", b""))


def test_operator_refuses_png_bombs_cleanly(factory_scene, svr_model, tmp_path):
    """A PNG of 63 bytes declaring a 20000² canvas is refused from its header; a 300 KB PNG that
    really decodes to a 6000² RGBA canvas (144 MB) is decoded under the limits, downscaled, and
    refused for what it shows (nothing: it is transparent). Nothing is created either way."""
    bpy = factory_scene
    set_models(bpy)
    declared = tmp_path / "declared.png"
    head = png_bytes(20000, 20000, 8, 6, [])
    declared.write_bytes(head[:33] + struct.pack(">I", 2) + b"IDAT\x78\x01" + struct.pack(">I", 0))
    with pytest.raises(RuntimeError, match="canvas"):
        bpy.ops.meshflow.reconstruct_image(filepath=str(declared), svr_model=svr_model)
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(png_bytes(6000, 6000, 8, 6, [bytes(6000 * 4)] * 6000))
    assert bomb.stat().st_size < 400_000
    with pytest.raises(RuntimeError, match="fully transparent"):
        bpy.ops.meshflow.reconstruct_image(filepath=str(bomb), svr_model=svr_model)
    assert not [o for o in bpy.data.objects if o.name.endswith("_meshflow")]


def write_gray_png(path, values, bits):
    """A grayscale PNG (colour type 0) of 8 or 16 bits per pixel, written byte by byte."""
    height, width = values.shape
    dtype = ">u2" if bits == 16 else "u1"
    rows = b"".join(b"\0" + row.astype(dtype).tobytes() for row in values)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, bits, 0, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def test_operator_converts_16_bit_and_grayscale_pngs(factory_scene, svr_model, tmp_path):
    bpy = factory_scene
    set_models(bpy)
    y, x = np.mgrid[0:48, 0:64]
    shape = ((x - 32) ** 2 + (y - 24) ** 2 < 15 ** 2)
    for bits, top in ((16, 65535), (8, 255)):
        path = str(tmp_path / f"gray{bits}.png")
        write_gray_png(path, np.where(shape, top // 3, top), bits)
        assert bpy.ops.meshflow.reconstruct_image(filepath=path, svr_model=svr_model, template_level=2) == {"FINISHED"}
        assert bpy.context.active_object.name == f"gray{bits}_meshflow"
        assert_certified_single_shell(bpy.context.active_object)


# --- the command line ---------------------------------------------------------------------

def test_cli_image_writes_a_certified_mesh(blender, native, svr_model, tmp_path):
    meshflow = os.environ.get("MESHFLOW_CLI", os.path.join(ROOT, "target", "release", "meshflow"))
    if not os.path.isfile(meshflow):
        pytest.skip(f"the meshflow binary is not built ({meshflow}); make test builds it")
    path = str(tmp_path / "disc.png")
    write_png(blender, path, disc_rgba(dtype=np.float32))
    out = str(tmp_path / "disc.obj")
    run = subprocess.run([meshflow, "image", path, "-o", out, "--json", "--model", TEST_NMF_MODEL,
                          "--svr-model", svr_model, "--template-level", "2", "--require-certified"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["certified"] and summary["masked"] and summary["predicted_points"] == 256
    assert native.read_mesh(out)["faces"].shape == (320, 3)
    bad = subprocess.run([meshflow, "image", str(tmp_path / "missing.png"), "-o", out, "--model", TEST_NMF_MODEL,
                          "--svr-model", svr_model], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "missing.png" in bad.stderr


def test_shipped_svr_model_reconstructs_a_render(factory_scene, tmp_path):
    """The extension's own single-view model (empty svr_model) on a rendered-like picture."""
    bpy = factory_scene
    if not os.path.isfile(SHIPPED_SVR_MODEL):
        pytest.skip("models/svr-small.safetensors is not trained and shipped yet")
    bpy.context.preferences.addons[ADDON_MODULE].preferences.model_path = ""
    path = str(tmp_path / "render.png")
    write_png(bpy, path, disc_rgba(137, 137, dtype=np.float32))
    assert bpy.ops.meshflow.reconstruct_image(filepath=path, template_level=3) == {"FINISHED"}
    assert_certified_single_shell(bpy.context.active_object)
