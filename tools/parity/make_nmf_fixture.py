"""Golden fixture for the Rust NMF network (native/nmf/tests/parity.rs).

An independent PyTorch implementation of the official Neural Mesh Flow architecture
(docs/nmf-architecture.md, docs/ode-solvers.md): PointNet encoder with eval-mode BatchNorm,
three DeformBlocks of two NODE blocks each, integrated by torchdiffeq dopri5 on the official
[x | z] state (3 + latent channels, z with zero derivative) over t in [0, 0.2] with
rtol = atol = tol, and the four InstanceNorms.  The weights are seeded and random, in a SMALL
config so that the fixture stays small, and are saved exactly as the authors' checkpoints are:
`torch.save` of an nn.DataParallel state_dict (every key prefixed `module.`), in the zip format
and in the pre-1.6 legacy format.

Run:  .cache/venv-torch/bin/python tools/parity/make_nmf_fixture.py
Writes native/nmf/tests/fixtures/:
  nmf_small.pt            zip-format checkpoint (module.* keys)
  nmf_small_legacy.pt     the same, _use_new_zipfile_serialization=False
  nmf_small_expected.safetensors
      points [N,3] f32, template_vertices [V,3] f32, template_faces [F,3] i64, code [Z] f32,
      dopri5_stage{0,1,2} [V,3] f32, dopri5_nfe [6] i64 (one per NODE solve, official order),
      rk4_stage{0,1,2} [V,3] f32 (torchdiffeq 'rk4' = 3/8 rule, RK4_STEPS steps per solve);
      metadata: config (JSON), tol, rk4_steps
  points.npy, template.obj  the same points and template, for the CLI
"""
import json
import math
import os
import struct

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torchdiffeq import odeint

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "..", "native", "nmf", "tests", "fixtures")

SEED = 20201206
CONFIG = {
    "hidden": 32,
    "latent": 16,
    "encoder_conv": [16, 16, 32, 16],
    "encoder_fc": [16, 16],
    "norm_hidden": 16,
    "time": 0.2,
}
TOL = 1e-5
RK4_STEPS = 5
N_POINTS = 300
TEMPLATE_LEVEL = 2


class Encoder(nn.Module):
    def __init__(self, conv, fc, zdim):
        super().__init__()
        c1, c2, c3, c4 = conv
        f1, f2 = fc
        # Declaration order = official state_dict order.
        self.conv1 = nn.Conv1d(3, c1, 1)
        self.conv2 = nn.Conv1d(c1, c2, 1)
        self.conv3 = nn.Conv1d(c2, c3, 1)
        self.conv4 = nn.Conv1d(c3, c4, 1)
        self.bn1 = nn.BatchNorm1d(c1)
        self.bn2 = nn.BatchNorm1d(c2)
        self.bn3 = nn.BatchNorm1d(c3)
        self.bn4 = nn.BatchNorm1d(c4)
        self.fc1 = nn.Linear(c4, f1)
        self.fc2 = nn.Linear(f1, f2)
        self.fc_bn1 = nn.BatchNorm1d(f1)
        self.fc_bn2 = nn.BatchNorm1d(f2)
        self.fc3 = nn.Linear(f2, zdim)

    def forward(self, points):  # B x N x 3
        x = points.transpose(1, 2)
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.relu(self.bn3(self.conv3(x)))
        x = self.bn4(self.conv4(x))  # no ReLU after bn4
        x = torch.max(x, 2)[0]
        x = F.relu(self.fc_bn1(self.fc1(x)))
        x = F.relu(self.fc_bn2(self.fc2(x)))
        return self.fc3(x)


class ODEFunc(nn.Module):
    """Autonomous dynamics on the official [x | z] state."""

    def __init__(self, hidden, latent):
        super().__init__()
        self.l1 = nn.Linear(3, hidden)
        self.cond = nn.Linear(latent, hidden)
        self.l2 = nn.Linear(hidden, hidden)
        self.l3 = nn.Linear(hidden, hidden)
        self.l4 = nn.Linear(hidden, 3)
        self.nfe = 0

    def forward(self, t, xz):
        self.nfe += 1
        x, z = xz[..., :3], xz[..., 3:]
        p = F.relu(self.l1(x))
        s = torch.tanh(self.cond(z))
        h = p * s
        h = F.relu(self.l2(h)) + h
        h = F.relu(self.l3(h)) + h
        v = torch.tanh(self.l4(h))
        return torch.cat([v, torch.zeros_like(z)], -1)


class NODEBlock(nn.Module):
    def __init__(self, odefunc, tol):
        super().__init__()
        self.odefunc = odefunc
        self.tol = tol
        self.solver = ("dopri5", None)

    def forward(self, xz, time):
        method, steps = self.solver
        if method == "dopri5":
            t = torch.tensor([0.0, time]).type_as(xz)
            out = odeint(self.odefunc, xz, t, rtol=self.tol, atol=self.tol)
        else:
            t = torch.linspace(0.0, time, steps + 1).type_as(xz)
            out = odeint(self.odefunc, xz, t, method="rk4")
        return out[-1]


class DeformBlock(nn.Module):
    def __init__(self, time, hidden, latent, tol):
        super().__init__()
        self.time = time
        self.l1 = NODEBlock(ODEFunc(hidden, latent), tol)
        self.l2 = NODEBlock(ODEFunc(hidden, latent), tol)

    def forward(self, code, x):
        n = x.shape[1]
        xz = torch.cat([x, code.repeat(1, n, 1)], -1)
        xz = self.l1(xz, self.time)
        xz = self.l2(xz, self.time)
        return xz[..., :3]


class InstanceNorm(nn.Module):
    def __init__(self, latent, hidden):
        super().__init__()
        self.norm = nn.Sequential(nn.Linear(latent, hidden), nn.ReLU(), nn.Linear(hidden, 3), nn.Sigmoid())

    def forward(self, x, code):
        return (x - x.mean(dim=1, keepdim=True)) * (1.0 - self.norm(code))


class NeuralMeshFlow(nn.Module):
    def __init__(self, cfg, tol):
        super().__init__()
        h, z, time = cfg["hidden"], cfg["latent"], cfg["time"]
        # Registration order as official: db1, db2, db3, encoder, norm0..3.
        self.db1 = DeformBlock(time, h, z, tol)
        self.db2 = DeformBlock(time, h, z, tol)
        self.db3 = DeformBlock(time, h, z, tol)
        self.encoder = Encoder(cfg["encoder_conv"], cfg["encoder_fc"], z)
        self.norm0 = InstanceNorm(z, cfg["norm_hidden"])
        self.norm1 = InstanceNorm(z, cfg["norm_hidden"])
        self.norm2 = InstanceNorm(z, cfg["norm_hidden"])
        self.norm3 = InstanceNorm(z, cfg["norm_hidden"])

    def node_blocks(self):
        return [b for db in (self.db1, self.db2, self.db3) for b in (db.l1, db.l2)]

    def forward(self, points, sphere):
        code = self.encoder(points).unsqueeze(1)
        sph = self.norm0(sphere, code)
        y1 = self.norm1(self.db1(code, sph), code)
        y2 = self.norm2(self.db2(code, y1), code)
        y3 = self.norm3(self.db3(code, y2), code)
        return code, y1, y2, y3


def icosphere(level):
    """Same construction and vertex order as meshflow_mesh::icosphere::icosphere."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    base = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
            [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    pos = [np.array(p, dtype=np.float32) / np.float32(np.linalg.norm(np.array(p, dtype=np.float32))) for p in base]
    tris = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
            [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
            [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    for _ in range(level):
        mid = {}

        def midpoint(a, b):
            key = (min(a, b), max(a, b))
            if key not in mid:
                p = (pos[a] + pos[b]) * np.float32(0.5)
                pos.append((p / np.float32(np.linalg.norm(p))).astype(np.float32))
                mid[key] = len(pos) - 1
            return mid[key]

        nxt = []
        for a, b, c in tris:
            ab, bc, ca = midpoint(a, b), midpoint(b, c), midpoint(c, a)
            nxt += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        tris = nxt
    return np.stack(pos).astype(np.float32), np.array(tris, dtype=np.int64)


def randomise_batchnorm(model, gen):
    """Non-trivial eval-mode statistics and affine parameters, so that a wrong BN is caught."""
    for m in model.modules():
        if isinstance(m, nn.BatchNorm1d):
            c = m.num_features
            m.running_mean.copy_(torch.randn(c, generator=gen) * 0.3)
            m.running_var.copy_(torch.rand(c, generator=gen) * 1.5 + 0.5)
            m.weight.data.copy_(torch.rand(c, generator=gen) + 0.5)
            m.bias.data.copy_(torch.randn(c, generator=gen) * 0.2)
            m.num_batches_tracked.fill_(1234)


def write_safetensors(path, tensors, metadata):
    header = {"__metadata__": metadata}
    blobs, offset = [], 0
    for name, arr in tensors.items():
        arr = np.ascontiguousarray(arr)
        dtype = {np.dtype(np.float32): "F32", np.dtype(np.int64): "I64"}[arr.dtype]
        data = arr.tobytes()
        header[name] = {"dtype": dtype, "shape": list(arr.shape), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
    head = json.dumps(header, separators=(",", ":")).encode()
    head += b" " * ((8 - len(head) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(head)))
        f.write(head)
        for b in blobs:
            f.write(b)


def run(model, method, steps, points, sphere):
    for blk in model.node_blocks():
        blk.solver = (method, steps)
        blk.odefunc.nfe = 0
    with torch.no_grad():
        code, y1, y2, y3 = model(points, sphere)
    nfe = [blk.odefunc.nfe for blk in model.node_blocks()]
    return code, [y[0].numpy().astype(np.float32) for y in (y1, y2, y3)], nfe


def main():
    torch.manual_seed(SEED)
    gen = torch.Generator().manual_seed(SEED + 1)
    model = NeuralMeshFlow(CONFIG, TOL)
    # Larger dynamics weights than the default init so that each flow visibly moves the
    # template (a parity test on near-identity flows would prove little).
    with torch.no_grad():
        for blk in model.node_blocks():
            for layer in (blk.odefunc.l1, blk.odefunc.l2, blk.odefunc.l3, blk.odefunc.l4):
                layer.weight.mul_(2.0)
        randomise_batchnorm(model, gen)
    model.eval()

    # An anisotropic, off-centre blob: the encoder is fed the points as given.
    rng = np.random.default_rng(SEED)
    d = rng.normal(size=(N_POINTS, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = 1.0 + 0.25 * np.sin(3.0 * d[:, 0]) * np.cos(2.0 * d[:, 1])
    pts = (d * r[:, None] * np.array([0.9, 0.5, 0.7]) + np.array([0.05, -0.1, 0.02])).astype(np.float32)

    verts, faces = icosphere(TEMPLATE_LEVEL)
    points = torch.from_numpy(pts).unsqueeze(0)
    sphere = torch.from_numpy(verts).unsqueeze(0)

    code, dopri, dopri_nfe = run(model, "dopri5", None, points, sphere)
    _, rk4, rk4_nfe = run(model, "rk4", RK4_STEPS, points, sphere)
    assert all(n == 4 * RK4_STEPS for n in rk4_nfe), rk4_nfe
    moved = [float(np.abs(a - b).max()) for a, b in zip([verts] + dopri[:2], dopri)]
    print("dopri5 nfe per solve:", dopri_nfe, " max displacement per stage:", moved)

    os.makedirs(OUT, exist_ok=True)
    # Exactly what the authors saved: the state_dict of nn.DataParallel(model), an OrderedDict
    # with `_metadata` whose keys all carry the `module.` prefix.
    state = nn.DataParallel(model).state_dict()
    assert all(k.startswith("module.") for k in state)
    torch.save(state, os.path.join(OUT, "nmf_small.pt"))
    torch.save(state, os.path.join(OUT, "nmf_small_legacy.pt"), _use_new_zipfile_serialization=False)

    tensors = {
        "points": pts,
        "template_vertices": verts,
        "template_faces": faces,
        "code": code[0, 0].numpy().astype(np.float32),
        "dopri5_nfe": np.array(dopri_nfe, dtype=np.int64),
    }
    for i in range(3):
        tensors[f"dopri5_stage{i}"] = dopri[i]
        tensors[f"rk4_stage{i}"] = rk4[i]
    write_safetensors(
        os.path.join(OUT, "nmf_small_expected.safetensors"),
        tensors,
        {"config": json.dumps(CONFIG), "tol": repr(TOL), "rk4_steps": str(RK4_STEPS),
         "torch": torch.__version__, "seed": str(SEED)},
    )
    np.save(os.path.join(OUT, "points.npy"), pts)
    with open(os.path.join(OUT, "template.obj"), "w") as f:
        f.write(f"# level-{TEMPLATE_LEVEL} icosphere, meshflow vertex order\n")
        for v in verts:
            f.write("v %.9g %.9g %.9g\n" % tuple(v))
        for a, b, c in faces:
            f.write(f"f {a + 1} {b + 1} {c + 1}\n")
    print("wrote", OUT)


if __name__ == "__main__":
    main()
