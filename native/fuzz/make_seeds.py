"""Writes a small seed corpus for each fuzz target into corpus/<target>/ (ignored by git).

Seeds are valid files of each format, so that libFuzzer starts from inputs that reach
deep into the parsers instead of having to discover the headers byte by byte.
Usage: python3 make_seeds.py   (from native/fuzz)
"""
import os
import struct

HERE = os.path.dirname(os.path.abspath(__file__))


def put(target, name, data):
    folder = os.path.join(HERE, "corpus", target)
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, name), "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


TETRA = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
FACES = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]

# OBJ
obj = "".join(f"v {x} {y} {z}\n" for x, y, z in TETRA) + "".join(f"f {a+1} {b+1} {c+1}\n" for a, b, c in FACES)
put("read_obj", "tetra.obj", obj)
put("read_obj", "groups.obj", "mtllib m.mtl\nv 0 0 0\nv 1 0 0 1 0 0\nv 0 1 0 2\nvt 0 0\nvn 0 0 1\no a\nusemtl r\nf 1/1/1 2/1/1 3/1/1\ng b\nf -3//1 -2//1 -1//1\nl 1 2\nf 1 2 3 3\n")

# PLY: ascii, binary little and big endian with normals and an extra element.
ply_ascii = ("ply\nformat ascii 1.0\ncomment x\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
             "element face 4\nproperty list uchar int vertex_indices\nend_header\n"
             + "".join(f"{x} {y} {z}\n" for x, y, z in TETRA) + "".join(f"3 {a} {b} {c}\n" for a, b, c in FACES))
put("read_ply", "ascii.ply", ply_ascii)
for endian, name in (("<", "binary_little_endian"), (">", "binary_big_endian")):
    header = (f"ply\nformat {name} 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\n"
              "property float nx\nproperty float ny\nproperty float nz\nelement edge 1\nproperty int vertex1\n"
              "property list ushort uint other\nelement face 4\nproperty list uchar uint vertex_index\nproperty uchar flags\nend_header\n")
    body = b"".join(struct.pack(endian + "dddfff", *p, 0, 0, 1) for p in TETRA)
    body += struct.pack(endian + "iHII", 0, 2, 1, 2)
    body += b"".join(struct.pack(endian + "BIIIB", 3, *f, 0) for f in FACES)
    put("read_ply", name + ".ply", header.encode() + body)

# STL: ascii and binary (one binary seed starts with "solid").
def corners(f):
    return [TETRA[i] for i in f]

stl_ascii = "solid t\n" + "".join(
    "facet normal 0 0 0\nouter loop\n" + "".join(f"vertex {x} {y} {z}\n" for x, y, z in corners(f)) + "endloop\nendfacet\n"
    for f in FACES) + "endsolid t\n"
put("read_stl", "ascii.stl", stl_ascii)
for header in (b"binary", b"solid but binary"):
    data = header.ljust(80, b" ") + struct.pack("<I", len(FACES))
    for f in FACES:
        data += struct.pack("<3f", 0, 0, 0) + b"".join(struct.pack("<3f", *c) for c in corners(f)) + b"\0\0"
    put("read_stl", header.decode().replace(" ", "_") + ".stl", data)

# XYZ
put("read_points_xyz", "plain.xyz", "# scan\n0 0 0\n1,2,3\n\t4 5 6\r\n")
put("read_points_xyz", "normals.xyz", "0 0 0 0 0 1\n1 1 1 0 1 0\n")


def npy(descr, fortran, shape, payload):
    dims = "(" + ", ".join(str(d) for d in shape) + ("," if len(shape) == 1 else "") + ")"
    header = f"{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {dims}, }}"
    header += " " * ((64 - (10 + len(header) + 1) % 64) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + payload


put("read_npy", "f4.npy", npy("<f4", False, (4, 3), struct.pack("<12f", *range(12))))
put("read_npy", "f8_fortran.npy", npy(">f8", True, (2, 6), struct.pack(">12d", *range(12))))
v2_header = b"{'descr': '<f4', 'fortran_order': False, 'shape': (1, 3), }".ljust(51) + b"\n"
put("read_npy", "v2.npy", b"\x93NUMPY\x02\x00" + struct.pack("<I", len(v2_header)) + v2_header + struct.pack("<3f", 1, 2, 3))

# mesh_ops: one tolerance byte, then a PLY.
for name in ("ascii.ply", "binary_little_endian.ply"):
    with open(os.path.join(HERE, "corpus", "read_ply", name), "rb") as f:
        put("mesh_ops", name, bytes([120]) + f.read())

# Inputs that once crashed a target stay in its corpus (see README.md).
regressions = os.path.join(HERE, "regressions")
for target in sorted(os.listdir(regressions)) if os.path.isdir(regressions) else []:
    for name in sorted(os.listdir(os.path.join(regressions, target))):
        with open(os.path.join(regressions, target, name), "rb") as f:
            put(target, "regression-" + name, f.read())
