"""One fit step of meshflow's per-shape fit (`meshflow_nmf::fit`) in PyTorch autograd.

The one PyTorch definition of the step, used twice:
- by tools/parity/make_fit_step_fixture.py, in float64 on small seeded weights, with the
  engine's own surface draws, for the golden loss and gradients that
  native/nmf/tests/fit_torch_parity.rs holds the hand-written backward to;
- as the PyTorch peer of bench/fit/run.sh (this file's command line), in float32 on the
  shipped checkpoint, timed phase by phase.

The step, as a PyTorch user would write it well:
- the flow: InstanceNorm 0, then 3 deform blocks of 2 NODE blocks (RK4, 3/8 rule, on the
  engine's float32 time grid over [0, time], `s = tanh(cond z)` once per solve) and an
  InstanceNorm each; plain autograd through every RK4 stage (activations kept, no
  recomputation);
- the loss (w_v L_v + w_1 L_p1 + w_2 L_p2) / sum(w) (+ lambda_lap Laplacian(M_p2) +
  lambda_edge EdgeLength(M_p2) when asked): Chamfer-L2 (mean squared distance to the nearest
  point, both ways) with the nearest neighbours found under no_grad by `torch.cdist` and the
  distances of the matched pairs differentiated (the engine's formulation); L_p1, L_p2 on
  area-weighted surface samples, differentiable barycentric points of chosen faces;
- `torch.optim.Adam` (betas 0.9 / 0.999, eps 1e-8).

Benchmark use:

    torch_fit_step.py CHECKPOINT.safetensors FIXTURE_DIR [--steps N] [--threads T] [--round R]

FIXTURE_DIR is written by `fit_step --fixture` (code, template, per-step targets, and the
engine's first M_p0 as a check that both sides compute the same flow). Prints one JSON line
per step in `fit_step`'s format (backend "pytorch"), after one line with the check. The surface
draws there come from torch's seeded generator (`torch.multinomial` over the face areas), so
they are not the engine's, but their number is.
"""

import argparse
import json
import os
import struct
import time

import numpy as np
import torch
import torch.nn.functional as F

NODE_BLOCKS = ["db1.l1", "db1.l2", "db2.l1", "db2.l2", "db3.l1", "db3.l2"]


def fitted_keys(config):
    """The checkpoint keys and shapes of what a fit optimises: the six NODE dynamics and the
    four InstanceNorms' MLPs, for a config with `hidden`, `latent` and `norm_hidden`."""
    h, z, nh = config["hidden"], config["latent"], config["norm_hidden"]
    out = []
    for block in NODE_BLOCKS:
        for name, shape in (("l1.weight", (h, 3)), ("l1.bias", (h,)), ("cond.weight", (h, z)), ("cond.bias", (h,)),
                            ("l2.weight", (h, h)), ("l2.bias", (h,)), ("l3.weight", (h, h)), ("l3.bias", (h,)),
                            ("l4.weight", (3, h)), ("l4.bias", (3,))):
            out.append((f"{block}.odefunc.{name}", shape))
    for k in range(4):
        for name, shape in (("norm.0.weight", (nh, z)), ("norm.0.bias", (nh,)), ("norm.2.weight", (3, nh)),
                            ("norm.2.bias", (3,))):
            out.append((f"norm{k}.{name}", shape))
    return out


def time_steps(total_time, steps):
    """The engine's RK4 step sizes: the float32 flow time cut into equal steps in float64,
    each step size rounded to float32 (the grid of meshflow's train::rk4 and torchdiffeq's)."""
    total_time = float(np.float32(total_time))
    h = total_time / steps
    grid = [total_time if i == steps else i * h for i in range(steps + 1)]
    return [float(np.float32(grid[i + 1] - grid[i])) for i in range(steps)]


def field(p, block, code):
    """The dynamics of NODE block `block` (e.g. "db1.l1"), with s = tanh(cond z) computed once."""
    w = lambda name: p[f"{block}.odefunc.{name}"]
    s = torch.tanh(F.linear(code, w("cond.weight"), w("cond.bias")))

    def f(x):
        h = F.relu(F.linear(x, w("l1.weight"), w("l1.bias"))) * s
        h = F.relu(F.linear(h, w("l2.weight"), w("l2.bias"))) + h
        h = F.relu(F.linear(h, w("l3.weight"), w("l3.bias"))) + h
        return torch.tanh(F.linear(h, w("l4.weight"), w("l4.bias")))

    return f


def rk4(f, x, dts):
    """torchdiffeq's 'rk4' step (the 3/8 rule) over the given step sizes."""
    third = float(np.float32(1.0 / 3.0)) if x.dtype == torch.float32 else 1.0 / 3.0
    for dt in dts:
        k1 = f(x)
        k2 = f(x + k1 * (dt * third))
        k3 = f(x + (k2 - k1 * third) * dt)
        k4 = f(x + ((k1 - k2) + k3) * dt)
        x = x + ((k2 + k3) * 3.0 + (k1 + k4)) * (dt * 0.125)
    return x


def instance_norm(p, k, code, x):
    """InstanceNorm k: the points centred, scaled by 1 - sigmoid(MLP(z))."""
    u = F.linear(F.relu(F.linear(code, p[f"norm{k}.norm.0.weight"], p[f"norm{k}.norm.0.bias"])),
                 p[f"norm{k}.norm.2.weight"], p[f"norm{k}.norm.2.bias"])
    return (x - x.mean(dim=0, keepdim=True)) * (1.0 - torch.sigmoid(u))


def flow(p, code, template, dts):
    """The three stages M_p0, M_p1, M_p2 of the template's vertices."""
    x = instance_norm(p, 0, code, template)
    stages = []
    for block in range(3):
        for node in (2 * block, 2 * block + 1):
            x = rk4(field(p, NODE_BLOCKS[node], code), x, dts)
        x = instance_norm(p, block + 1, code, x)
        stages.append(x)
    return stages


def chamfer(a, b):
    """Chamfer-L2: nearest neighbours under no_grad, the matched pairs' squared distances
    differentiated, mean both ways."""
    with torch.no_grad():
        d = torch.cdist(a, b)
        ab, ba = d.argmin(dim=1), d.argmin(dim=0)
    return ((a - b[ab]) ** 2).sum(dim=1).mean() + ((b - a[ba]) ** 2).sum(dim=1).mean()


def surface_points(vertices, faces, face, weights):
    """The points of the chosen faces at the given corner weights (count × 3), differentiable
    in the vertices."""
    corners = vertices[faces[face]]  # count × 3 × 3
    return (corners * weights[:, :, None]).sum(dim=1)


def torch_draw(generator):
    """Area-weighted draws by torch's generator: a face by `torch.multinomial` over the face
    areas, corner weights (1-r, r(1-t), r t) with r = sqrt(u)."""

    def draw(vertices, faces, count):
        with torch.no_grad():
            c = vertices[faces]
            area = torch.linalg.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]).norm(dim=1)
            face = torch.multinomial(area, count, replacement=True, generator=generator)
            r = torch.rand(count, generator=generator, dtype=vertices.dtype).sqrt()
            t = torch.rand(count, generator=generator, dtype=vertices.dtype)
            return face, torch.stack([1.0 - r, r * (1.0 - t), r * t], dim=1)

    return draw


def unique_edges(faces):
    """The mesh's undirected edges, sorted, as an E × 2 int64 array."""
    seen = set()
    for f in np.asarray(faces):
        for k in range(3):
            a, b = int(f[k]), int(f[(k + 1) % 3])
            seen.add((min(a, b), max(a, b)))
    return np.array(sorted(seen))


def laplacian(v, edges):
    """Mean squared uniform-Laplacian offset of the vertices."""
    sums = torch.zeros_like(v).index_add(0, torch.from_numpy(edges[:, 0]), v[edges[:, 1]])
    sums = sums.index_add(0, torch.from_numpy(edges[:, 1]), v[edges[:, 0]])
    degree = np.bincount(edges.ravel(), minlength=v.shape[0]).astype(np.float64)
    delta = v - sums / torch.from_numpy(degree).to(v.dtype)[:, None]
    return (delta ** 2).sum(1).mean()


def edge_length(v, edges):
    """Mean squared edge length."""
    return ((v[edges[:, 0]] - v[edges[:, 1]]) ** 2).sum(1).mean()


def loss(stages, target, faces, draw, samples, weights, laplacian_weight=0.0, edge_weight=0.0, edges=None):
    """The fit loss of the three stages against the target points. `draw(vertices, faces,
    count)` chooses the surface samples (faces and corner weights) of M_p1, then of M_p2."""
    total = weights[0] * chamfer(stages[0], target)
    for k in (1, 2):
        face, w = draw(stages[k].detach(), faces, samples)
        total = total + weights[k] * chamfer(surface_points(stages[k], faces, face, w), target)
    total = total / sum(weights)
    if laplacian_weight:
        total = total + laplacian_weight * laplacian(stages[2], edges)
    if edge_weight:
        total = total + edge_weight * edge_length(stages[2], edges)
    return total


def load_safetensors(path):
    """The tensors of a safetensors file (F32 only), without the safetensors package."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
        data = f.read()
    out = {}
    for key, info in header.items():
        if key == "__metadata__":
            continue
        if info["dtype"] != "F32":
            raise SystemExit(f"{path}: {key} is {info['dtype']}, expected F32")
        begin, end = info["data_offsets"]
        out[key] = torch.from_numpy(np.frombuffer(data[begin:end], dtype="<f4").copy()).reshape(info["shape"])
    return out


def main():
    ap = argparse.ArgumentParser(description="The fit step in PyTorch autograd, timed (bench/fit/run.sh)")
    ap.add_argument("checkpoint")
    ap.add_argument("fixture")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--round", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    meta = json.load(open(os.path.join(args.fixture, "meta.json")))
    raw = lambda name, dtype: np.fromfile(os.path.join(args.fixture, name), dtype=dtype)
    code = torch.from_numpy(raw("code.f32", "<f4").copy())[None, :]
    template = torch.from_numpy(raw("template.f32", "<f4").reshape(-1, 3).copy())
    faces = torch.from_numpy(raw("faces.u32", "<u4").astype(np.int64).reshape(-1, 3))
    targets = torch.from_numpy(raw("targets.f32", "<f4").reshape(meta["steps"], meta["target_points"], 3).copy())
    stage0 = raw("stage0.f32", "<f4").reshape(-1, 3)
    steps = min(args.steps or meta["steps"], meta["steps"])

    tensors = load_safetensors(args.checkpoint)
    sizes = {"hidden": tensors["db1.l1.odefunc.l1.weight"].shape[0],
             "latent": tensors["db1.l1.odefunc.cond.weight"].shape[1],
             "norm_hidden": tensors["norm0.norm.0.weight"].shape[0]}
    p = {k: tensors[k].clone().requires_grad_(True) for k, _ in fitted_keys(sizes)}
    opt = torch.optim.Adam(list(p.values()), lr=meta["learning_rate"], betas=(0.9, 0.999), eps=1e-8)
    dts = time_steps(meta["time"], meta["rk4_steps"])
    with torch.no_grad():
        check = flow(p, code, template, dts)[0].numpy()
    print(json.dumps({"check": "stage0", "max_abs_diff_vs_engine": float(np.abs(check - stage0).max()),
                      "magnitude": float(np.abs(stage0).max()), "torch": torch.__version__,
                      "threads": torch.get_num_threads()}), flush=True)
    draw = torch_draw(torch.Generator().manual_seed(0))
    for i in range(steps):
        t0, c0 = time.perf_counter(), time.process_time()
        stages = flow(p, code, template, dts)
        t1 = time.perf_counter()
        value = loss(stages, targets[i], faces, draw, meta["surface_samples"], meta["loss_weights"])
        t2 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        value.backward()
        t3 = time.perf_counter()
        opt.step()
        t4 = time.perf_counter()
        print(json.dumps({"round": args.round, "backend": "pytorch", "step": i, "threads": args.threads,
                          "forward": round(t1 - t0, 5), "sampling": 0.0, "chamfer": round(t2 - t1, 5),
                          "backward": round(t3 - t2, 5), "adam": round(t4 - t3, 5), "total": round(t4 - t0, 5),
                          "cpu": round(time.process_time() - c0, 3), "loss": round(float(value.detach()), 6)}), flush=True)


if __name__ == "__main__":
    main()
