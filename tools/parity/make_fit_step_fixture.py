"""Golden fixture for the fit engine's hand-written backward (native/nmf/tests/fit_torch_parity.rs).

One fit step's loss and gradients from torch autograd, written independently of the Rust code
from the definitions in docs/fit.md: seeded random weights of the six NODE dynamics and
the four InstanceNorms (the parameters a fit optimises), a fixed shape code z, a level-1
icosphere template, a target cloud, and the fit loss

    L = (w_v Chamfer(M_p0 vertices) + w_1 Chamfer(samples on M_p1) + w_2 Chamfer(samples on M_p2)) / sum(w)
        + lambda_lap Laplacian(M_p2) + lambda_edge EdgeLength(M_p2)

with every NODE block integrated by RK4 (3/8 rule) on the engine's float32 time grid: the step
of torch_fit_step.py (the one PyTorch definition, also bench/fit/run.sh's peer). The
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

import numpy as np
import torch

from make_nmf_fixture import icosphere, write_safetensors
from torch_fit_step import fitted_keys, flow, loss, time_steps, unique_edges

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


def main():
    torch.set_default_dtype(torch.float64)
    rng = np.random.default_rng(SEED)
    vertices, faces = icosphere(TEMPLATE_LEVEL)
    params32 = {}
    for key, shape in fitted_keys(CONFIG):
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
    stages = flow(params, code, torch.tensor(vertices, dtype=torch.float64), time_steps(CONFIG["time"], RK4_STEPS))

    # The engine's own surface draws, so that both sides use the same points.
    sample_rng = SplitMix64(SAMPLE_SEED)

    def engine_draw(v, faces_t, count):
        chosen, w = draw_samples(v.numpy().astype(np.float32), faces, count, sample_rng)
        return torch.from_numpy(chosen), torch.from_numpy(w.astype(np.float64))

    total = loss(stages, target, torch.from_numpy(faces), engine_draw, SURFACE_SAMPLES, WEIGHTS,
                 laplacian_weight=LAPLACIAN, edge_weight=EDGE_LENGTH, edges=unique_edges(faces))
    total.backward()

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
        "loss": repr(total.item()),
        "torch": torch.__version__,
    }
    write_safetensors(OUT, tensors, metadata)
    print("loss", total.item(), "wrote", os.path.normpath(OUT))


if __name__ == "__main__":
    main()
