"""Where the shapes come from: fetching packages (cached) and listing each source's shapes.

Every source yields `ShapeSource` records. A record knows its metadata (id, licence, category,
up axis, original file, split group) and how to load its mesh already rotated into the data
set's Y-up frame. Nothing is downloaded at run time of the project: only here, into
`<out>/downloads/`, and every step is skipped when its output already exists.
"""

from __future__ import annotations

import glob
import os
import re
import subprocess
import sys
import tarfile
import zipfile
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from geometry import Z_UP_TO_Y_UP, GeometryError, TriangleSoup, parse_obj

PYBULLET_VERSION = "3.2.7"
DEBIAN_PACKAGES = {
    "sweethome3d-furniture": "sh3d",
    "flightgear-data-ai": "fgai",
}
# assimp-utils and the libraries it needs that a minimal Debian lacks; run from the extracted
# tree with LD_LIBRARY_PATH, so nothing is installed system-wide.
ASSIMP_PACKAGES = ["assimp-utils", "libassimp5", "libdraco7", "libminizip1"]


@dataclass
class ShapeSource:
    shape_id: str
    source: str
    licence: str
    category: str
    up_axis: str  # the source's up axis before conversion to Y-up
    original_file: str
    group: str  # shapes in one group always land in the same split (variants of one object)
    load: Callable[[], "LoadedShape"]
    extra: dict = field(default_factory=dict)


@dataclass
class LoadedShape:
    soup: TriangleSoup  # Y-up, original units
    # Closed convex parts making up `soup` (its faces in this order) whose union is the shape:
    # then only the union's boundary is sampled (see geometry.convex_parts_keep_outer).
    convex_parts: list[TriangleSoup] | None = None
    topology_note: str = ""
    extra: dict = field(default_factory=dict)  # per-shape facts known only after loading
    genus_known: bool = True  # False when the sampled surface is not the mesh itself


def log(msg: str) -> None:
    print(msg, flush=True)


# ---------------------------------------------------------------------------------- fetching


def _run(cmd: list[str], cwd: str | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)


def fetch_debian(names: list[str], downloads: str) -> dict[str, str]:
    """`apt-get download` each package into downloads/deb (once); returns name -> .deb path."""
    deb_dir = os.path.join(downloads, "deb")
    os.makedirs(deb_dir, exist_ok=True)
    found = {}
    missing = []
    for name in names:
        hits = sorted(glob.glob(os.path.join(deb_dir, f"{name}_*.deb")))
        if hits:
            found[name] = hits[-1]
        else:
            missing.append(name)
    if missing:
        log(f"apt-get download {' '.join(missing)}")
        result = _run(["apt-get", "download", *missing], cwd=deb_dir)
        if result.returncode != 0:
            log("apt-get download failed; running apt-get update once and retrying")
            update = _run(["apt-get", "update"])
            if update.returncode != 0:
                raise RuntimeError(f"apt-get update failed: {update.stderr.strip()[-500:]}")
            result = _run(["apt-get", "download", *missing], cwd=deb_dir)
            if result.returncode != 0:
                raise RuntimeError(f"apt-get download {' '.join(missing)} failed: {result.stderr.strip()[-500:]}")
        for name in missing:
            hits = sorted(glob.glob(os.path.join(deb_dir, f"{name}_*.deb")))
            if not hits:
                raise RuntimeError(f"apt-get download {name} produced no .deb in {deb_dir}")
            found[name] = hits[-1]
    return found


def extract_deb(deb: str, target: str) -> str:
    """`dpkg-deb -x` into target once (a stamp file marks a finished extraction)."""
    stamp = os.path.join(target, ".extracted-" + os.path.basename(deb))
    if not os.path.exists(stamp):
        os.makedirs(target, exist_ok=True)
        result = _run(["dpkg-deb", "-x", deb, target])
        if result.returncode != 0:
            raise RuntimeError(f"dpkg-deb -x {deb} failed: {result.stderr.strip()}")
        open(stamp, "w").close()
    return target


def fetch_pybullet(downloads: str) -> str:
    """`pip download --no-deps pybullet==VERSION` once; returns the archive path (wheel or sdist)."""
    pypi_dir = os.path.join(downloads, "pypi")
    os.makedirs(pypi_dir, exist_ok=True)
    pattern = os.path.join(pypi_dir, f"pybullet-{PYBULLET_VERSION}*")
    hits = sorted(glob.glob(pattern))
    if not hits:
        log(f"pip download --no-deps pybullet=={PYBULLET_VERSION}")
        result = _run([sys.executable, "-m", "pip", "download", "--no-deps", "-d", pypi_dir, f"pybullet=={PYBULLET_VERSION}"])
        if result.returncode != 0:
            raise RuntimeError(f"pip download pybullet failed: {result.stderr.strip()[-500:]}")
        hits = sorted(glob.glob(pattern))
        if not hits:
            raise RuntimeError(f"pip download left no pybullet archive in {pypi_dir}")
    return hits[0]


# ------------------------------------------------------------------------------ Sweet Home 3D

SH3D_LICENCES = {  # catalogue -> SPDX id of the licence its PluginFurnitureCatalog.properties states
    "BlendSwap-CC-0": "CC0-1.0",
    "BlendSwap-CC-BY": "CC-BY-3.0",
    "KatorLegaz": "CC-BY-3.0-US",
    "Reallusion": "CC-BY-3.0-US",
    "Scopia": "CC-BY-3.0",
}

# Object class from the furniture's English name, first match wins; the catalogue's own
# `category#N` is a room ("Living room", "Kitchen") and is kept as catalogue_category.
SH3D_CLASS_RULES = [
    ("lamp", r"lamp|light|lantern|chandelier|candle|spotlight"),
    ("bookshelf", r"bookcase|shelves|shelf"),
    ("cabinet", r"cabinet|wardrobe|cupboard|dresser|drawers|chest(?! freezer)|locker|vanity|safe|sideboard"),
    ("sofa", r"sofa|couch|futon couch"),
    ("bench", r"bench|\bbank\b"),
    ("chair", r"chair|stool|\bseat\b|ottoman|puff"),
    ("bed", r"\bbed\b|crib|futon|mattress|hammock"),
    ("table", r"table|desk(?! lamp)"),
    ("plant", r"plant|tree|ficus|palm|bamboo|tulip|flower|orchid|cactus|bonsai|bush|hedge|pine|poplar|cypress"
              r"|acacia|maple|beech|blossom|yucca|lily|spathiphyllum"),
    ("display", r"\btv\b|screen|monitor|imac|laptop|ibook|tablet|projector"),
    ("phone", r"phone"),
    ("loudspeaker", r"speaker|stereo|radio|mp3"),
    ("bottle", r"bottle|flacon"),
    ("vase", r"vase|\bpot\b|jar|pottery"),
    ("tableware", r"\bcup\b|mug|glass\b|bowl|plate|teapot|creamer|tray"),
    ("bathtub", r"bath|jacuzzi|swimming pool|shower stall"),
    ("appliance", r"fridge|refrigerator|oven|stove|cooker|microwave|washing machine|dryer|freezer|toaster"
                  r"|blender|mixer|hood|radiator|heater|boiler|furnace|coffee (machine|maker|brewer)|fryer"),
]


def _read_java_properties(text: str) -> dict[str, str]:
    props = {}
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        i += 1
        stripped = line.lstrip()
        if not stripped or stripped[0] in "#!":
            continue
        while line.endswith("\\") and i < len(lines):  # continuation line
            line = line[:-1] + lines[i].lstrip()
            i += 1
        match = re.match(r"^\s*([^=:\s]+)\s*[=:]\s*(.*)$", line)
        if match:
            value = re.sub(r"\\u([0-9a-fA-F]{4})", lambda m: chr(int(m.group(1), 16)), match.group(2))
            props[match.group(1)] = re.sub(r"\\(.)", r"\1", value)
    return props


def sh3d_class(name: str, catalogue_category: str, door_or_window: bool) -> str:
    if door_or_window or catalogue_category == "Doors and windows":
        return "door_window"
    if catalogue_category == "Characters":
        return "character"
    if catalogue_category == "Vehicles":
        return "vehicle"
    lowered = name.lower()
    for cls, pattern in SH3D_CLASS_RULES:
        if re.search(pattern, lowered):
            return cls
    return "other"


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def sweethome3d_shapes(extracted: str) -> list[ShapeSource]:
    shapes = []
    catalogues = sorted(glob.glob(os.path.join(extracted, "usr/share/sweethome3d/furniture/*.sh3f")))
    if len(catalogues) != len(SH3D_LICENCES):
        raise RuntimeError(f"expected {len(SH3D_LICENCES)} Sweet Home 3D catalogues, found {len(catalogues)}")
    for path in catalogues:
        catalogue = os.path.basename(path)[: -len(".sh3f")]
        with zipfile.ZipFile(path) as archive:
            props = _read_java_properties(archive.read("PluginFurnitureCatalog.properties").decode("latin-1"))
        numbers = sorted({int(k.split("#")[1]) for k in props if k.startswith("model#")})
        for n in numbers:
            model = props[f"model#{n}"].lstrip("/")
            name = props.get(f"name#{n}", model)
            rotation = props.get(f"modelRotation#{n}")
            matrix = np.eye(3) if rotation is None else np.array([float(x) for x in rotation.split()]).reshape(3, 3)
            size = [float(props.get(f"{k}#{n}", "nan")) for k in ("width", "height", "depth")]
            door = props.get(f"doorOrWindow#{n}", "false") == "true"
            item_id = props.get(f"id#{n}", f"{catalogue}#{n}").split("#", 1)[-1]
            shape_id = f"sh3d-{_slug(catalogue)}-{_slug(item_id)}"

            def load(path=path, model=model, matrix=matrix):
                with zipfile.ZipFile(path) as archive:
                    soup = parse_obj(archive.read(model).decode("latin-1"))
                # Sweet Home 3D applies modelRotation (row-major 3x3) to the OBJ to stand it up.
                return LoadedShape(soup.transformed(matrix))

            shapes.append(ShapeSource(
                shape_id=shape_id, source="sweethome3d-furniture", licence=SH3D_LICENCES[catalogue],
                category=sh3d_class(name, props.get(f"category#{n}", ""), door), up_axis="Y",
                original_file=f"{os.path.basename(path)}:{model}", group=shape_id, load=load,
                extra={"name": name, "catalogue": catalogue, "catalogue_category": props.get(f"category#{n}", ""),
                       "catalogue_size_whd_cm": size, "creator": props.get(f"creator#{n}", "")},
            ))
    return shapes


# ---------------------------------------------------------------------------------- FlightGear

# Files that are not a whole aircraft: light halos, beacons, detached parts, stores.
FG_PART_PATTERN = re.compile(
    r"light|flash|beacon|strobe|flare|toggle|nav|exhaust|wheels|tank|probe|refuel|banner|ssme|omspods|bomb",
    re.IGNORECASE)


def flightgear_shapes(extracted: str, assimp_root: str, converted: str) -> list[ShapeSource]:
    ai_root = os.path.join(extracted, "usr/share/games/flightgear/AI/Aircraft")
    files = sorted(glob.glob(os.path.join(ai_root, "**/*.ac"), recursive=True))
    if not files:
        raise RuntimeError(f"no FlightGear .ac files under {ai_root}")
    assimp = os.path.join(assimp_root, "usr/bin/assimp")
    env = dict(os.environ, LD_LIBRARY_PATH=os.path.join(assimp_root, "usr/lib/x86_64-linux-gnu"))
    shapes = []
    for path in files:
        rel = os.path.relpath(path, ai_root)
        if FG_PART_PATTERN.search(os.path.basename(rel)) or FG_PART_PATTERN.search(os.path.dirname(rel)):
            continue
        folder = rel.split(os.sep)[0]
        category = {"balloon": "balloon", "Ferry": "boat"}.get(folder, "aircraft")
        stem = os.path.splitext(os.path.basename(rel))[0]
        shape_id = f"fg-{_slug(folder)}-{_slug(stem)}"
        obj_path = os.path.join(converted, os.path.splitext(rel)[0] + ".obj")

        def load(path=path, obj_path=obj_path):
            if not os.path.exists(obj_path):
                os.makedirs(os.path.dirname(obj_path), exist_ok=True)
                tmp = obj_path + ".tmp.obj"
                result = _run([assimp, "export", path, tmp, "-ptv", "-tri", "-fobj"], env=env)
                if result.returncode != 0 or not os.path.exists(tmp):
                    raise GeometryError(f"assimp could not convert: {result.stdout.strip()[-200:]} {result.stderr.strip()[-200:]}")
                os.replace(tmp, obj_path)
                mtl = tmp[: -len(".obj")] + ".mtl"
                if os.path.exists(mtl):
                    os.remove(mtl)
            with open(obj_path, encoding="latin-1") as handle:
                soup = parse_obj(handle.read())  # raises GeometryError for line-only files (no faces)
            # AC3D files are Y-up and assimp keeps the file's axes.
            return LoadedShape(soup)

        shapes.append(ShapeSource(
            shape_id=shape_id, source="flightgear-data-ai", licence="GPL-2.0-or-later", category=category,
            up_axis="Y", original_file=f"AI/Aircraft/{rel}", group=f"fg-{_slug(folder)}", load=load,
            extra={"name": stem, "aircraft": folder}))
    return shapes


# ------------------------------------------------------------------------------------ pybullet

_RANDOM_URDF_OBJ = re.compile(r"pybullet_data/random_urdfs/(\d{3})/\1\.obj$")


def _archive_members(archive_path: str) -> dict[str, Callable[[], bytes]]:
    if archive_path.endswith(".whl") or archive_path.endswith(".zip"):
        archive = zipfile.ZipFile(archive_path)
        return {n: (lambda n=n: archive.read(n)) for n in archive.namelist()}
    archive = tarfile.open(archive_path)
    return {m.name: (lambda m=m: archive.extractfile(m).read()) for m in archive.getmembers() if m.isfile()}


def _split_obj_objects(text: str) -> list[str]:
    """Split an OBJ into one text per `o` record, keeping global vertex numbering valid.

    pybullet's random shapes list each convex part's vertices right after its `o` line and
    index them globally; we renumber by prefixing each part with the vertices before it.
    """
    parts, current = [], []
    for line in text.splitlines():
        if line.startswith("o ") and current:
            parts.append(current)
            current = []
        current.append(line)
    if current:
        parts.append(current)
    return ["\n".join(p) for p in parts]


def pybullet_shapes(archive_path: str) -> list[ShapeSource]:
    members = _archive_members(archive_path)
    objs = sorted((m.group(1), name) for name in members if (m := _RANDOM_URDF_OBJ.search(name)))
    if len(objs) != 1000:
        raise RuntimeError(f"expected 1000 random_urdfs OBJs in {archive_path}, found {len(objs)}")
    shapes = []
    for number, name in objs:
        def load(read=members[name]):
            text = read().decode("latin-1")
            whole = parse_obj(text)
            # Each `o convex_k` is one closed convex part; the parts overlap. Sample only the
            # boundary of their union: drop samples lying inside any other part.
            part_texts = _split_obj_objects(text)
            parts, faces_so_far, vertices_so_far = [], 0, 0
            for part_text in part_texts:
                if "\nf " not in "\n" + part_text:
                    continue
                vcount = sum(1 for l in part_text.splitlines() if l.startswith("v "))
                shifted = _shift_faces(part_text, vertices_so_far)
                part = parse_obj(shifted)
                parts.append(part.transformed(Z_UP_TO_Y_UP))
                faces_so_far += len(part.triangles)
                vertices_so_far += vcount
            if faces_so_far != len(whole.triangles):
                raise GeometryError("convex parts do not add up to the whole mesh")
            # The mesh's own topology (closed convex shells, genus 0 each) says nothing about the
            # union's genus, which is what the samples describe; so the genus is left unknown.
            return LoadedShape(whole.transformed(Z_UP_TO_Y_UP), convex_parts=parts,
                               topology_note="union of overlapping closed convex parts; union genus not computed",
                               genus_known=False)

        shapes.append(ShapeSource(
            shape_id=f"pybullet-{number}", source="pybullet", licence="Zlib", category="pybullet_blob",
            up_axis="Z", original_file=f"{os.path.basename(archive_path)}:{name}", group=f"pybullet-{number}",
            load=load))
    return shapes


def _shift_faces(part_text: str, vertices_before: int) -> str:
    """Rewrite positive face indices of one part so they count from that part's first vertex."""
    out = []
    for line in part_text.splitlines():
        if line.startswith("f "):
            tokens = []
            for token in line[2:].split():
                head, _, tail = token.partition("/")
                index = int(head)
                tokens.append(str(index - vertices_before if index > 0 else index) + ("/" + tail if tail else ""))
            line = "f " + " ".join(tokens)
        out.append(line)
    return "\n".join(out)
