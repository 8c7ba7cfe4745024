"""Golden fixture for the fit engine's hand-written backward (native/nmf/tests/fit_torch_parity.rs).

One fit step's loss and gradients from torch autograd, written independently of the Rust code
from the definitions in docs/fit.md: seeded random weights of the six NODE dynamics and
the four InstanceNorms (the parameters a fit optimises), a fixed shape code z, a level-1
icosphere template, a target cloud, and the fit loss

    L = (w_v Chamfer(M_p0 vertices) + w_1 Chamfer(samples on M_p1) + w_2 Chamfer(samples on M_p2)) / sum(w)
        + lambda_lap Laplacian(M_p2) + lambda_edge EdgeLength(M_p2)

with every NODE block integrated by RK4 (3/8 rule) on the engine's float32 time grid. The
surface samples are drawn exactly as the engine draws them (splitmix64, area-weighted face
choice in float64, square-root barycentrics in float32), so both sides use the same points.
The reference runs in float64; the Rust test compares the engine's float32 result to it.

Run:  .cache/venv-torch/bin/python tools/parity/make_fit_step_fixture.py
Writes native/nmf/tests/fixtures/fit_step_torch.safetensors:
  template_vertices [V,3] f32, template_faces [F,3] i64, code [Z] f32, target [N,3] f32,
  every fitted parameter under its checkpoint key (f32), its gradient under `grad.<key>` (f32),
  the code's gradient `grad.code` (what training back-propagates into the encoder),
  stage{0,1,2} [V,3] f32;
  metadata: config (JSON), rk4_steps, seed, surface_samples, weights (JSON), laplacian,
  edge_length, loss (repr of the float64 value)
"""
import json
import math
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from make_nmf_fixture import icosphere, write_safetensors  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "..", "native", "nmf", "tests", "fixtures", "fit_step_torch.safetensors")

SEED = 20261222
CONFIG = {"hidden": 24, "latent": 12, "encoder_conv": [8, 8, 8, 12], "encoder_fc": [8, 8], "norm_hidden": 10, "time": 0.2}
RK4_STEPS = 2
TEMPLATE_LEVEL = 1
TARGET_POINTS = 300
SURFACE_SAMPLES = 200
WEIGHTS = [1.0, 2.0, 7.0]
LAPLACIAN = 0.5
EDGE_LENGTH = 0.05
SAMPLE_SEED = 77
MASK = (1 << 64) - 1


class SplitMix64:
    """meshflow_mesh::rng::SplitMix64 (Steele, Lea, Flood 2014)."""

    def __init__(self, seed):
        self.state = seed & MASK

    def next_u64(self):
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
        return z ^ (z >> 31)

    def next_f64(self):
        return (self.next_u64() >> 11) * (1.0 / (1 << 53))

    def next_f32(self):
        return np.float32(self.next_u64() >> 40) * np.float32(1.0 / (1 << 24))


def draw_samples(vertices_f32, faces, count, rng):
    """Area-weighted points on the mesh, as the engine's SurfaceSamples::draw: face by the
    float64 cumulative doubled area (sequential sum), corner weights (1-r, r(1-t), r t) with
    r = sqrt(u) in float32. Returns face indices and float32 weights."""
    p = vertices_f32.astype(np.float64)
    a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    e1, e2 = b - a, c - a
    n0 = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    n1 = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    n2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    cumulative = np.cumsum(np.sqrt(n0 * n0 + n1 * n1 + n2 * n2))
    total = cumulative[-1]
    chosen, weights = [], []
    for _ in range(count):
        target = rng.next_f64() * total
        face = min(int(np.searchsorted(cumulative, target, side="right")), len(faces) - 1)
        r = np.sqrt(rng.next_f32()).astype(np.float32)
        t = rng.next_f32()
        one = np.float32(1.0)
        chosen.append(face)
        weights.append([one - r, r * (one - t), r * t])
    return np.array(chosen), np.array(weights, dtype=np.float32)


def chamfer(pred, target):
    d = ((pred[:, None, :] - target[None, :, :]) ** 2).sum(-1)
    return d.min(1).values.mean() + d.min(0).values.mean()


def dynamics(p, x, s):
    h = torch.relu(x @ p["l1.weight"].T + p["l1.bias"]) * s
    h = torch.relu(h @ p["l2.weight"].T + p["l2.bias"]) + h
    h = torch.relu(h @ p["l3.weight"].T + p["l3.bias"]) + h
    return torch.tanh(h @ p["l4.weight"].T + p["l4.bias"])


def rk4_38(f, y, dts):
    """torchdiffeq's 'rk4' step (the 3/8 rule) on the given step sizes."""
    third = 1.0 / 3.0
    for dt in dts:
        k1 = f(y)
        k2 = f(y + k1 * (dt * third))
        k3 = f(y + (k2 - k1 * third) * dt)
        k4 = f(y + ((k1 - k2) + k3) * dt)
        y = y + ((k2 + k3) * 3.0 + (k1 + k4)) * (dt * 0.125)
    return y


def instance_norm(p, x, z):
    scale = torch.sigmoid(torch.relu(z @ p["norm.0.weight"].T + p["norm.0.bias"]) @ p["norm.2.weight"].T + p["norm.2.bias"])
    return (x - x.mean(0, keepdim=True)) * (1.0 - scale)


def edges_of(faces):
    seen = set()
    for f in faces:
        for k in range(3):
            a, b = int(f[k]), int(f[(k + 1) % 3])
            seen.add((min(a, b), max(a, b)))
    return np.array(sorted(seen))


def laplacian(v, edges):
    n = v.shape[0]
    sums = torch.zeros_like(v).index_add(0, torch.from_numpy(edges[:, 0]), v[edges[:, 1]])
    sums = sums.index_add(0, torch.from_numpy(edges[:, 1]), v[edges[:, 0]])
    degree = np.bincount(edges.ravel(), minlength=n).astype(np.float64)
    delta = v - sums / torch.from_numpy(degree)[:, None]
    return (delta ** 2).sum(1).mean()


def edge_length(v, edges):
    return ((v[edges[:, 0]] - v[edges[:, 1]]) ** 2).sum(1).mean()


def keys(cfg):
    h, z, nh = cfg["hidden"], cfg["latent"], cfg["norm_hidden"]
    out = []
    for block in ("db1.l1", "db1.l2", "db2.l1", "db2.l2", "db3.l1", "db3.l2"):
        for name, shape in (("l1.weight", (h, 3)), ("l1.bias", (h,)), ("cond.weight", (h, z)), ("cond.bias", (h,)),
                            ("l2.weight", (h, h)), ("l2.bias", (h,)), ("l3.weight", (h, h)), ("l3.bias", (h,)),
                            ("l4.weight", (3, h)), ("l4.bias", (3,))):
            out.append((f"{block}.odefunc.{name}", shape))
    for k in range(4):
        for name, shape in (("norm.0.weight", (nh, z)), ("norm.0.bias", (nh,)), ("norm.2.weight", (3, nh)), ("norm.2.bias", (3,))):
            out.append((f"norm{k}.{name}", shape))
    return out


def main():
    torch.set_default_dtype(torch.float64)
    rng = np.random.default_rng(SEED)
    vertices, faces = icosphere(TEMPLATE_LEVEL)
    params32 = {}
    for key, shape in keys(CONFIG):
        fan_in = shape[-1] if len(shape) == 2 else CONFIG["hidden"]
        bound = 1.5 / math.sqrt(fan_in)
        params32[key] = rng.uniform(-bound, bound, size=shape).astype(np.float32)
    code32 = rng.uniform(-1.0, 1.0, size=CONFIG["latent"]).astype(np.float32)
    # A squashed, shifted ellipsoid with bumps: far enough from the template that every term
    # has a sizeable gradient.
    u = rng.normal(size=(TARGET_POINTS, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    target32 = (u * np.array([0.9, 0.5, 0.35]) + np.array([0.1, -0.05, 0.0]) + 0.05 * np.sin(4 * u)).astype(np.float32)

    params = {k: torch.tensor(v, dtype=torch.float64, requires_grad=True) for k, v in params32.items()}
    code = torch.tensor(code32, dtype=torch.float64, requires_grad=True)
    target = torch.tensor(target32, dtype=torch.float64)
    # The engine's time grid: f32 flow time, equal steps in float64, each step size rounded to f32.
    time = float(np.float32(CONFIG["time"]))
    h = time / RK4_STEPS
    grid = [time if i == RK4_STEPS else i * h for i in range(RK4_STEPS + 1)]
    dts = [float(np.float32(grid[i + 1] - grid[i])) for i in range(RK4_STEPS)]

    def sub(prefix):
        return {k[len(prefix):]: v for k, v in params.items() if k.startswith(prefix)}

    x = instance_norm(sub("norm0."), torch.tensor(vertices, dtype=torch.float64), code)
    stages = []
    for block in (1, 2, 3):
        for node in (1, 2):
            p = sub(f"db{block}.l{node}.odefunc.")
            s = torch.tanh(code @ p["cond.weight"].T + p["cond.bias"])
            x = rk4_38(lambda y, p=p, s=s: dynamics(p, y, s), x, dts)
        x = instance_norm(sub(f"norm{block}."), x, code)
        stages.append(x)

    sample_rng = SplitMix64(SAMPLE_SEED)
    faces_t = torch.from_numpy(faces)
    wsum = sum(WEIGHTS)
    loss = WEIGHTS[0] * chamfer(stages[0], target)
    for k in (1, 2):
        chosen, w = draw_samples(stages[k].detach().numpy().astype(np.float32), faces, SURFACE_SAMPLES, sample_rng)
        corners = faces_t[torch.from_numpy(chosen)]
        w = torch.from_numpy(w.astype(np.float64))
        pts = stages[k][corners[:, 0]] * w[:, 0:1] + stages[k][corners[:, 1]] * w[:, 1:2] + stages[k][corners[:, 2]] * w[:, 2:3]
        loss = loss + WEIGHTS[k] * chamfer(pts, target)
    loss = loss / wsum
    edges = edges_of(faces)
    loss = loss + LAPLACIAN * laplacian(stages[2], edges) + EDGE_LENGTH * edge_length(stages[2], edges)
    loss.backward()

    tensors = {
        "template_vertices": vertices.astype(np.float32),
        "template_faces": faces.astype(np.int64),
        "code": code32,
        "target": target32,
    }
    for k in range(3):
        tensors[f"stage{k}"] = stages[k].detach().numpy().astype(np.float32)
    tensors["grad.code"] = code.grad.numpy().astype(np.float32)
    for key, value in params32.items():
        tensors[key] = value
        tensors["grad." + key] = params[key].grad.numpy().astype(np.float32)
    metadata = {
        "config": json.dumps(CONFIG),
        "rk4_steps": str(RK4_STEPS),
        "seed": str(SAMPLE_SEED),
        "surface_samples": str(SURFACE_SAMPLES),
        "weights": json.dumps(WEIGHTS),
        "laplacian": repr(LAPLACIAN),
        "edge_length": repr(EDGE_LENGTH),
        "loss": repr(loss.item()),
        "torch": torch.__version__,
    }
    write_safetensors(OUT, tensors, metadata)
    print("loss", loss.item(), "wrote", os.path.normpath(OUT))


if __name__ == "__main__":
    main()
