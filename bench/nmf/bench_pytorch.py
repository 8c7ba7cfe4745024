"""PyTorch side of the NMF speed benchmark (bench/nmf/, RESULTS.md).

Two formulations of the paper-size network (docs/nmf-architecture.md §1, encoder 128-128-256-1000,
3 deform blocks × 2 NODE blocks with hidden 512, latent 1000, 4 instance norms), seeded random
weights, eval mode, 2 threads:

* official  — exactly the authors' code path: the ODE state is [x | z] (1003 channels per
              point), cond(z) runs on every point at every evaluation, and the solve is
              torchdiffeq's odeint_adjoint, dopri5, rtol = atol = 1e-5, t = [0, 0.2] in float32.
* optimized — what a careful PyTorch user writes: cond(z) once per solve, a 3-D state, plain
              odeint, and an error norm that reproduces the official run's diluted norm
              (RMS over 3N + 1000N elements of which the latent ones have zero error), so both
              formulations take essentially the same steps.

Subcommands (each prints one JSON line):
  prepare  — writes the checkpoint in the official format (torch.save({'module.' + k: v})),
             the input points (N×3 float32 .npy) and the level-4 icosphere template (.obj)
  full     — times full inference (median of --repeats) for --formulation official|optimized
  eval     — times one dynamics evaluation (N = 2520, median of --repeats) for both
             formulations and one optimized dopri5 solve
"""

import argparse
import json
import math
import os
import statistics
import sys
import time

import numpy as np
import torch
from torch import nn
from torchdiffeq import odeint, odeint_adjoint

HIDDEN, LATENT, TIME, TOL = 512, 1000, 0.2, 1e-5


class Encoder(nn.Module):
    """PointNet encoder, official key names (docs/nmf-architecture.md §1.2)."""

    def __init__(self, zdim=LATENT):
        super().__init__()
        self.conv1 = nn.Conv1d(3, 128, 1)
        self.conv2 = nn.Conv1d(128, 128, 1)
        self.conv3 = nn.Conv1d(128, 256, 1)
        self.conv4 = nn.Conv1d(256, zdim, 1)
        self.bn1 = nn.BatchNorm1d(128)
        self.bn2 = nn.BatchNorm1d(128)
        self.bn3 = nn.BatchNorm1d(256)
        self.bn4 = nn.BatchNorm1d(zdim)
        self.fc1 = nn.Linear(zdim, 256)
        self.fc2 = nn.Linear(256, 128)
        self.fc_bn1 = nn.BatchNorm1d(256)
        self.fc_bn2 = nn.BatchNorm1d(128)
        self.fc3 = nn.Linear(128, zdim)

    def forward(self, x):
        x = x.transpose(1, 2)
        x = torch.relu(self.bn1(self.conv1(x)))
        x = torch.relu(self.bn2(self.conv2(x)))
        x = torch.relu(self.bn3(self.conv3(x)))
        x = self.bn4(self.conv4(x))
        x = torch.max(x, 2)[0]
        x = torch.relu(self.fc_bn1(self.fc1(x)))
        x = torch.relu(self.fc_bn2(self.fc2(x)))
        return self.fc3(x)


class ODEFunc(nn.Module):
    """Official dynamics on the [x | z] state (docs/nmf-architecture.md §1.3)."""

    def __init__(self):
        super().__init__()
        self.l1 = nn.Linear(3, HIDDEN)
        self.cond = nn.Linear(LATENT, HIDDEN)
        self.l2 = nn.Linear(HIDDEN, HIDDEN)
        self.l3 = nn.Linear(HIDDEN, HIDDEN)
        self.l4 = nn.Linear(HIDDEN, 3)
        self.nfe = 0

    def forward(self, t, xz):
        self.nfe += 1
        x, z = xz[..., :3], xz[..., 3:]
        h = torch.relu(self.l1(x)) * torch.tanh(self.cond(z))
        h = torch.relu(self.l2(h)) + h
        h = torch.relu(self.l3(h)) + h
        return torch.cat([torch.tanh(self.l4(h)), torch.zeros_like(z)], dim=-1)


class ConditionedFunc(nn.Module):
    """The optimized dynamics: s = tanh(cond(z)) computed once, 3-D state."""

    def __init__(self, f, z):
        super().__init__()
        self.f = f
        self.s = torch.tanh(f.cond(z))
        self.nfe = 0

    def forward(self, t, x):
        self.nfe += 1
        f = self.f
        h = torch.relu(f.l1(x)) * self.s
        h = torch.relu(f.l2(h)) + h
        h = torch.relu(f.l3(h)) + h
        return torch.tanh(f.l4(h))


class NODEBlock(nn.Module):
    def __init__(self):
        super().__init__()
        self.odefunc = ODEFunc()


class DeformBlock(nn.Module):
    def __init__(self):
        super().__init__()
        self.l1 = NODEBlock()
        self.l2 = NODEBlock()


class InstanceNorm(nn.Module):
    def __init__(self):
        super().__init__()
        self.norm = nn.Sequential(nn.Linear(LATENT, 256), nn.ReLU(), nn.Linear(256, 3), nn.Sigmoid())

    def forward(self, x, code):
        return (x - x.mean(dim=1, keepdim=True)) * (1 - self.norm(code))


class NMF(nn.Module):
    """Registration order as the official model: db1..3, encoder, norm0..3."""

    def __init__(self):
        super().__init__()
        self.db1, self.db2, self.db3 = DeformBlock(), DeformBlock(), DeformBlock()
        self.encoder = Encoder()
        self.norm0, self.norm1, self.norm2, self.norm3 = (InstanceNorm() for _ in range(4))


def diluted_norm(extra_per_point):
    """torchdiffeq norm that equals RMS over the official [x | z] state with zero z error."""

    def norm(t):
        n = t.numel()
        return t.pow(2).sum().div(n + (n // 3) * extra_per_point).sqrt()

    return norm


def forward(model, points, template, formulation, tol=TOL):
    """Returns (final vertices, nfe per solve)."""
    code = model.encoder(points).unsqueeze(1)  # B×1×Z
    t = torch.tensor([0, TIME]).type_as(points)
    x = model.norm0(template, code)
    nfe = []
    for db, norm in ((model.db1, model.norm1), (model.db2, model.norm2), (model.db3, model.norm3)):
        for node in (db.l1, db.l2):
            f = node.odefunc
            if formulation == "official":
                f.nfe = 0
                xz = torch.cat([x, code.repeat(1, x.shape[1], 1)], dim=-1)
                x = odeint_adjoint(f, xz, t, rtol=tol, atol=tol)[1][..., :3]
                nfe.append(f.nfe)
            else:
                g = ConditionedFunc(f, code[:, 0])
                x = odeint(g, x, t, rtol=tol, atol=tol, method="dopri5",
                           options={"norm": diluted_norm(LATENT)})[1]
                nfe.append(g.nfe)
        x = norm(x, code)
    return x, nfe


def icosphere(level):
    phi = (1 + 5 ** 0.5) / 2
    verts = [(-1, phi, 0), (1, phi, 0), (-1, -phi, 0), (1, -phi, 0), (0, -1, phi), (0, 1, phi),
             (0, -1, -phi), (0, 1, -phi), (phi, 0, -1), (phi, 0, 1), (-phi, 0, -1), (-phi, 0, 1)]
    verts = [np.array(v, dtype=np.float64) / np.linalg.norm(v) for v in verts]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
             (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
             (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(level):
        cache, new_faces = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new_faces += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new_faces
    return np.array(verts, dtype=np.float32), np.array(faces)


def build(seed):
    torch.manual_seed(seed)
    model = NMF()
    # Non-trivial BatchNorm statistics so eval-mode BN is not an identity.
    g = torch.Generator().manual_seed(seed + 1)
    for m in model.modules():
        if isinstance(m, nn.BatchNorm1d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
    return model.eval()


def load(args):
    model = NMF()
    sd = torch.load(args.checkpoint, map_location="cpu", weights_only=True)
    model.load_state_dict({k[len("module."):]: v for k, v in sd.items()})
    model.eval()
    points = torch.from_numpy(np.load(args.points)).unsqueeze(0)
    template = torch.from_numpy(read_obj_vertices(args.template)).unsqueeze(0)
    return model, points, template


def read_obj_vertices(path):
    with open(path) as f:
        return np.array([[float(v) for v in line.split()[1:4]] for line in f if line.startswith("v ")],
                        dtype=np.float32)


def timed(fn, repeats):
    times, result = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times), times, result


def cpu_ms_per_call(fn, repeats):
    """Process CPU time per call (all threads; includes OpenMP spin-waiting)."""
    t = time.process_time()
    for _ in range(repeats):
        fn()
    return (time.process_time() - t) * 1e3 / repeats


def cmd_prepare(args):
    model = build(args.seed)
    os.makedirs(os.path.dirname(os.path.abspath(args.checkpoint)), exist_ok=True)
    torch.save({"module." + k: v for k, v in model.state_dict().items()}, args.checkpoint)
    # Input: 2562 points on a lumpy, anisotropic closed surface inside the unit sphere.
    rng = np.random.default_rng(args.seed)
    d = rng.normal(size=(args.n_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = 1 + 0.25 * np.sin(3 * d[:, 0]) * np.cos(2 * d[:, 1])
    p = d * r[:, None] * np.array([1.0, 0.6, 0.8])
    p /= np.linalg.norm(p, axis=1).max()
    np.save(args.points, p.astype(np.float32))
    v, f = icosphere(4)
    with open(args.template, "w") as out:
        out.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in v)
        out.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    print(json.dumps({"checkpoint": args.checkpoint, "params": sum(t.numel() for t in model.state_dict().values()),
                      "points": args.points, "template": args.template, "template_vertices": len(v)}))


def cmd_full(args):
    model, points, template = load(args)
    with torch.no_grad():
        forward(model, points, template, args.formulation)  # warm-up
        median, times, (out, nfe) = timed(lambda: forward(model, points, template, args.formulation), args.repeats)
    if args.out:
        np.save(args.out, out[0].numpy())
    print(json.dumps({"formulation": args.formulation, "threads": torch.get_num_threads(), "median_ms": median,
                      "times_ms": times, "nfe": nfe, "nfe_total": sum(nfe)}))


def cmd_eval(args):
    model, _, _ = load(args)
    f = model.db1.l1.odefunc
    n = args.eval_points
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, n, 3, generator=g)
    x = x / x.norm(dim=-1, keepdim=True)
    code = model.encoder(torch.from_numpy(np.load(args.points)).unsqueeze(0)).detach()
    result = {"threads": torch.get_num_threads(), "points": n, "hidden": HIDDEN}
    with torch.no_grad():
        xz = torch.cat([x, code.unsqueeze(1).repeat(1, n, 1)], dim=-1)
        for _ in range(3):
            f(0, xz)
        result["official_eval_ms"], _, _ = timed(lambda: f(0, xz), args.repeats)
        result["official_eval_cpu_ms"] = cpu_ms_per_call(lambda: f(0, xz), max(3, args.repeats // 3))
        cf = ConditionedFunc(f, code)
        for _ in range(3):
            cf(0, x)
        result["optimized_eval_ms"], _, _ = timed(lambda: cf(0, x), args.repeats)
        result["optimized_eval_cpu_ms"] = cpu_ms_per_call(lambda: cf(0, x), args.repeats)
        t = torch.tensor([0, TIME])
        solve = lambda: odeint(cf, x, t, rtol=TOL, atol=TOL, options={"norm": diluted_norm(LATENT)})
        solve()
        cf.nfe = 0
        result["optimized_solve_ms"], _, _ = timed(solve, max(3, args.repeats // 5))
        result["optimized_solve_nfe"] = cf.nfe // max(3, args.repeats // 5)
    flops = 2 * n * (3 * HIDDEN + 2 * HIDDEN * HIDDEN + 3 * HIDDEN)
    result["optimized_gflops"] = flops / (result["optimized_eval_ms"] * 1e-3) / 1e9
    print(json.dumps(result))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("command", choices=["prepare", "full", "eval"])
    ap.add_argument("--checkpoint", default=".cache/bench/nmf_paper_random.pt")
    ap.add_argument("--points", default=".cache/bench/points.npy")
    ap.add_argument("--template", default=".cache/bench/template_ico4.obj")
    ap.add_argument("--formulation", choices=["official", "optimized"], default="optimized")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2020)
    ap.add_argument("--n-points", type=int, default=2562)
    ap.add_argument("--eval-points", type=int, default=2520)
    ap.add_argument("--out", default=None, help="full: save the final vertices (.npy)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    {"prepare": cmd_prepare, "full": cmd_full, "eval": cmd_eval}[args.command](args)


if __name__ == "__main__":
    main()
