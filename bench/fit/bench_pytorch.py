"""The fit step in PyTorch autograd, for bench/fit/run.sh: the same step as meshflow's fit
engine (`meshflow_nmf::fit::engine`), on the same weights, code, template and targets.

    bench_pytorch.py CHECKPOINT.safetensors FIXTURE_DIR [--steps N] [--threads T] [--round R]

FIXTURE_DIR is written by `fit_step --fixture` (code, template, per-step targets, and the
engine's first M_p0 as a check that both sides compute the same flow). Prints one JSON line
per step in `fit_step`'s format (backend "pytorch"), after one line with the check.

The step, as a PyTorch user would write it well:
- the flow: InstanceNorm 0, then 3 deform blocks of 2 NODE blocks (RK4, 3/8 rule, the
  fixture's steps over [0, time], `s = tanh(cond z)` once per solve) and an InstanceNorm;
  plain autograd through every RK4 stage (activations kept, no recomputation);
- the loss (1 L_v + 2 L_p1 + 7 L_p2) / 10: Chamfer-L2 (mean squared distance to the nearest
  point, both ways) with the nearest neighbours found under no_grad by `torch.cdist` and the
  distances of the matched pairs differentiated (the engine's formulation); L_p1, L_p2 on
  area-weighted surface samples (multinomial face choice, differentiable barycentric points;
  torch's generator, seeded, so the draws are not the engine's but their number is);
- `torch.optim.Adam` (betas 0.9 / 0.999, eps 1e-8) at the fixture's learning rate.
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


def fitted_keys(tensors):
    keys = [k for b in NODE_BLOCKS for k in tensors if k.startswith(b + ".odefunc.")]
    keys += [k for n in range(4) for k in tensors if k.startswith(f"norm{n}.norm.")]
    return keys


def field(p, prefix, code):
    """The dynamics of NODE block `prefix`, with s = tanh(cond z) computed once."""
    w = lambda name: p[f"{prefix}.odefunc.{name}"]
    s = torch.tanh(F.linear(code, w("cond.weight"), w("cond.bias")))

    def f(x):
        h = F.relu(F.linear(x, w("l1.weight"), w("l1.bias"))) * s
        h = F.relu(F.linear(h, w("l2.weight"), w("l2.bias"))) + h
        h = F.relu(F.linear(h, w("l3.weight"), w("l3.bias"))) + h
        return torch.tanh(F.linear(h, w("l4.weight"), w("l4.bias")))

    return f


def rk4(f, x, total_time, steps):
    """torchdiffeq's rk4 (3/8 rule) on the same f32 grid as meshflow's train::rk4."""
    third = float(np.float32(1.0 / 3.0))
    h = total_time / steps
    grid = [total_time if i == steps else i * h for i in range(steps + 1)]
    for i in range(steps):
        dt = float(np.float32(grid[i + 1] - grid[i]))
        k1 = f(x)
        k2 = f(x + k1 * (dt * third))
        k3 = f(x + (k2 - k1 * third) * dt)
        k4 = f(x + ((k1 - k2) + k3) * dt)
        x = x + ((k2 + k3) * 3.0 + (k1 + k4)) * (dt * 0.125)
    return x


def norm(p, k, code, x):
    u = F.linear(F.relu(F.linear(code, p[f"norm{k}.norm.0.weight"], p[f"norm{k}.norm.0.bias"])),
                 p[f"norm{k}.norm.2.weight"], p[f"norm{k}.norm.2.bias"])
    return (x - x.mean(dim=0, keepdim=True)) * (1.0 - torch.sigmoid(u))


def flow(p, code, template, total_time, steps):
    x = norm(p, 0, code, template)
    stages = []
    for block in range(3):
        for node in (2 * block, 2 * block + 1):
            x = rk4(field(p, NODE_BLOCKS[node], code), x, total_time, steps)
        x = norm(p, block + 1, code, x)
        stages.append(x)
    return stages


def chamfer(a, b):
    with torch.no_grad():
        d = torch.cdist(a, b)
        ab, ba = d.argmin(dim=1), d.argmin(dim=0)
    return ((a - b[ab]) ** 2).sum(dim=1).mean() + ((b - a[ba]) ** 2).sum(dim=1).mean()


def sample_surface(vertices, faces, count, generator):
    corners = vertices[faces]  # F × 3 × 3
    with torch.no_grad():
        area = torch.linalg.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]).norm(dim=1)
        face = torch.multinomial(area, count, replacement=True, generator=generator)
        r = torch.rand(count, generator=generator).sqrt()
        t = torch.rand(count, generator=generator)
        w = torch.stack([1.0 - r, r * (1.0 - t), r * t], dim=1)
    c = corners[face]
    return (c * w[:, :, None]).sum(dim=1)


def main():
    ap = argparse.ArgumentParser()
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
    p = {k: tensors[k].clone().requires_grad_(True) for k in fitted_keys(tensors)}
    opt = torch.optim.Adam(list(p.values()), lr=meta["learning_rate"], betas=(0.9, 0.999), eps=1e-8)
    w = meta["loss_weights"]
    wsum = sum(w)
    T, K = float(np.float32(meta["time"])), meta["rk4_steps"]
    with torch.no_grad():
        check = flow(p, code, template, T, K)[0].numpy()
    print(json.dumps({"check": "stage0", "max_abs_diff_vs_engine": float(np.abs(check - stage0).max()),
                      "magnitude": float(np.abs(stage0).max()), "torch": torch.__version__,
                      "threads": torch.get_num_threads()}), flush=True)
    generator = torch.Generator().manual_seed(0)
    for i in range(steps):
        target = targets[i]
        t0 = time.perf_counter()
        s0, s1, s2 = flow(p, code, template, T, K)
        t1 = time.perf_counter()
        loss = (w[0] * chamfer(s0, target)
                + w[1] * chamfer(sample_surface(s1, faces, meta["surface_samples"], generator), target)
                + w[2] * chamfer(sample_surface(s2, faces, meta["surface_samples"], generator), target)) / wsum
        t2 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t3 = time.perf_counter()
        opt.step()
        t4 = time.perf_counter()
        print(json.dumps({"round": args.round, "backend": "pytorch", "step": i, "threads": args.threads,
                          "forward": round(t1 - t0, 5), "sampling": 0.0, "chamfer": round(t2 - t1, 5),
                          "backward": round(t3 - t2, 5), "adam": round(t4 - t3, 5), "total": round(t4 - t0, 5),
                          "loss": round(float(loss.detach()), 6)}), flush=True)


if __name__ == "__main__":
    main()
