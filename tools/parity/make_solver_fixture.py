"""Golden fixture for the Rust ODE solvers (native/nmf/src/ode) against torchdiffeq.

A small official-style NMF dynamics network (ODEFunc, docs/nmf-architecture.md §1.3; hidden 32,
latent 16, torch default init, seeded) is integrated with torchdiffeq exactly as the official
code calls it: dopri5 on the [x | z] state (3 + 16 channels per point, dz/dt = 0) with the time
grid torch.tensor([0, T]) cast to float32, and the same on a plain 3-D state (cond(z) applied
inside the function). Also rk4 (torchdiffeq's 3/8 rule) on a uniform grid. Every case records the
output, the number of function evaluations and accepted/rejected step counts.

Run with the torch venv:  .cache/venv-torch/bin/python tools/parity/make_solver_fixture.py
Writes native/nmf/tests/fixtures/solver/solver_fixture.json.
"""

import json
import os
import sys

import torch
import torchdiffeq
from torch import nn
from torchdiffeq import odeint

HIDDEN, LATENT, POINTS, SEED = 32, 16, 200, 20201206
OUT = os.path.join(os.path.dirname(__file__), "..", "..", "native", "nmf", "tests", "fixtures", "solver",
                   "solver_fixture.json")


class ODEFunc(nn.Module):
    """The official dynamics: v = tanh(l4(res(res(relu(l1(x)) * tanh(cond(z))))))."""

    def __init__(self, hidden, latent):
        super().__init__()
        self.l1 = nn.Linear(3, hidden)
        self.cond = nn.Linear(latent, hidden)
        self.l2 = nn.Linear(hidden, hidden)
        self.l3 = nn.Linear(hidden, hidden)
        self.l4 = nn.Linear(hidden, 3)
        self.relu = nn.ReLU()
        self.reset_counts()

    def reset_counts(self):
        self.nfe = 0
        self.accepted = 0
        self.rejected = 0

    def velocity(self, x, z):
        h = self.relu(self.l1(x)) * torch.tanh(self.cond(z))
        h = self.relu(self.l2(h)) + h
        h = self.relu(self.l3(h)) + h
        return torch.tanh(self.l4(h))

    # torchdiffeq calls these on the function module for adaptive solvers.
    def callback_accept_step(self, t0, y0, dt):
        self.accepted += 1

    def callback_reject_step(self, t0, y0, dt):
        self.rejected += 1


class Official(ODEFunc):
    """State [x | z] per point, exactly as the official DeformBlock builds it."""

    def forward(self, t, xz):
        self.nfe += 1
        x, z = xz[..., :3], xz[..., 3:]
        return torch.cat([self.velocity(x, z), torch.zeros_like(z)], dim=-1)


class Plain(ODEFunc):
    """3-D state with the code held fixed (the same mathematics)."""

    def __init__(self, hidden, latent):
        super().__init__(hidden, latent)
        self.z = None

    def forward(self, t, x):
        self.nfe += 1
        return self.velocity(x, self.z.expand(x.shape[0], -1))


def main():
    torch.manual_seed(SEED)
    official = Official(HIDDEN, LATENT)
    plain = Plain(HIDDEN, LATENT)
    plain.load_state_dict(official.state_dict())
    z = torch.randn(LATENT) * 0.8
    plain.z = z
    # Points on and around the unit sphere, like a normalised template.
    x0 = torch.randn(POINTS, 3)
    x0 = x0 / x0.norm(dim=1, keepdim=True) * (0.6 + 0.4 * torch.rand(POINTS, 1))

    # A sharper field of the same architecture (larger spatial frequency and gains), so the
    # step-size controller takes many steps and rejects some.
    sharp_sd = {k: v.clone() for k, v in official.state_dict().items()}
    sharp_sd["l1.weight"] *= 12.0
    sharp_sd["l2.weight"] *= 2.5
    sharp_sd["l3.weight"] *= 2.5
    sharp_sd["l4.weight"] *= 10.0
    sharp_official = Official(HIDDEN, LATENT)
    sharp_official.load_state_dict(sharp_sd)
    sharp_plain = Plain(HIDDEN, LATENT)
    sharp_plain.load_state_dict(sharp_sd)
    sharp_plain.z = z
    networks = {"base": official.state_dict(), "sharp": sharp_sd}
    network_of = {id(official): "base", id(plain): "base", id(sharp_official): "sharp", id(sharp_plain): "sharp"}

    cases = []

    def run(name, func, state, t, expect_1003, **kwargs):
        func.reset_counts()
        with torch.no_grad():
            sol = odeint(func, state, t, **kwargs)[-1]
        out = sol[..., :3] if expect_1003 else sol
        if expect_1003:
            assert torch.equal(sol[..., 3:], state[..., 3:]), "z must stay constant"
        case = {
            "name": name,
            "network": network_of[id(func)],
            "method": kwargs.get("method", "dopri5"),
            "norm": "official" if expect_1003 else "state",
            "rtol": kwargs.get("rtol"),
            "atol": kwargs.get("atol"),
            "steps": kwargs.get("steps"),
            "t0": float(t[0]),
            "t1": float(t[-1]),
            "nfe": func.nfe,
            "accepted": func.accepted,
            "rejected": func.rejected,
            "output": out.reshape(-1).tolist(),
        }
        cases.append(case)
        print(f"{name}: nfe {func.nfe}, accepted {func.accepted}, rejected {func.rejected}", file=sys.stderr)

    xz = torch.cat([x0, z.expand(POINTS, -1)], dim=-1).unsqueeze(0)  # B×N×(3+L), B = 1
    t_official = torch.tensor([0, 0.2]).type_as(x0)  # float32, as the official code
    for tol in (1e-3, 1e-5):
        run(f"official_dopri5_tol{tol:g}", official, xz, t_official, True, rtol=tol, atol=tol)
        run(f"plain_dopri5_tol{tol:g}", plain, x0, t_official, False, rtol=tol, atol=tol)
    # Longer horizons force more steps (and, at the loose tolerance, rejected steps).
    t_long = torch.tensor([0, 3.0]).type_as(x0)
    run("plain_dopri5_tol0.001_T3", plain, x0, t_long, False, rtol=1e-3, atol=1e-3)
    run("official_dopri5_tol1e-05_T3", official, xz, t_long, True, rtol=1e-5, atol=1e-5)
    for tol in (1e-3, 1e-5):
        run(f"sharp_plain_dopri5_tol{tol:g}_T1", sharp_plain, x0, torch.tensor([0, 1.0]).type_as(x0), False,
            rtol=tol, atol=tol)
        run(f"sharp_official_dopri5_tol{tol:g}_T1", sharp_official, xz, torch.tensor([0, 1.0]).type_as(x0), True,
            rtol=tol, atol=tol)
    t_4 = torch.tensor([0, 4.0]).type_as(x0)
    run("sharp_plain_dopri5_tol0.001_T4", sharp_plain, x0, t_4, False, rtol=1e-3, atol=1e-3)
    run("sharp_official_dopri5_tol1e-05_T4", sharp_official, xz, t_4, True, rtol=1e-5, atol=1e-5)
    run("sharp_plain_dopri5_tol1e-05_T4", sharp_plain, x0, t_4, False, rtol=1e-5, atol=1e-5)
    # Backward in time, as NODEBlock.invert does.
    run("official_dopri5_tol1e-05_backward", official, xz, torch.tensor([0.2, 0]).type_as(x0), True,
        rtol=1e-5, atol=1e-5)

    # rk4: uniform grid of `steps` intervals in float64, the last point exactly t1.
    steps, t1 = 5, 0.2
    grid = torch.tensor([i * (t1 / steps) for i in range(steps)] + [t1], dtype=torch.float64)
    run("plain_rk4_5", plain, x0, grid, False, method="rk4")
    cases[-1]["steps"] = steps
    run("official_rk4_5", official, xz, grid, True, method="rk4")
    cases[-1]["steps"] = steps
    run("sharp_plain_rk4_5", sharp_plain, x0, grid, False, method="rk4")
    cases[-1]["steps"] = steps
    for case in cases:
        if case["method"] == "rk4":
            case["accepted"] = case["steps"]  # torchdiffeq has no step callbacks for rk4

    fixture = {
        "generator": "tools/parity/make_solver_fixture.py",
        "torch": torch.__version__,
        "torchdiffeq": torchdiffeq.__version__,
        "hidden": HIDDEN,
        "latent": LATENT,
        "points": POINTS,
        "networks": {name: {k: v.reshape(-1).tolist() for k, v in sd.items()} for name, sd in networks.items()},
        "z": z.tolist(),
        "x0": x0.reshape(-1).tolist(),
        "cases": cases,
    }
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump(fixture, f)
    print(f"wrote {os.path.normpath(OUT)}", file=sys.stderr)


if __name__ == "__main__":
    main()
