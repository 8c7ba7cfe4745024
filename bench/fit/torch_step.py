"""The same fit step in PyTorch autograd, for the speed comparison in bench/fit/RESULTS.md.

The shipped network's sizes (hidden 128, latent 256, InstanceNorm MLP 64), random weights
(a step's cost does not depend on their values), the level-3 icosphere (642 vertices), 2048
target points, 2048 area-weighted samples on M_p1 and M_p2 (torch.multinomial over the face
areas), all-pairs Chamfer-L2 (torch.cdist, what a PyTorch user writes; pytorch3d's CPU
Chamfer is all pairs too), RK4 3/8 with 2 steps per NODE block, torch.optim.Adam.
Prints one JSON line per timed step.
Run:  .cache/venv-torch/bin/python bench/fit/torch_step.py [THREADS] [STEPS]
"""
import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tools", "parity"))
from make_fit_step_fixture import dynamics, instance_norm, keys, rk4_38  # noqa: E402
from make_nmf_fixture import icosphere  # noqa: E402

CONFIG = {"hidden": 128, "latent": 256, "norm_hidden": 64, "time": 0.2}


def chamfer(pred, target):
    d = torch.cdist(pred, target) ** 2
    return d.min(1).values.mean() + d.min(0).values.mean()


def sample(v, faces, count, gen):
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    area = torch.linalg.cross(b - a, c - a).norm(dim=1).detach()
    face = torch.multinomial(area, count, replacement=True, generator=gen)
    r = torch.rand(count, 1, generator=gen).sqrt()
    t = torch.rand(count, 1, generator=gen)
    f = faces[face]
    return v[f[:, 0]] * (1 - r) + v[f[:, 1]] * (r * (1 - t)) + v[f[:, 2]] * (r * t)


def main():
    threads = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 4
    torch.set_num_threads(threads)
    gen = torch.Generator().manual_seed(0)
    params = {k: (torch.rand(shape, generator=gen) * 2 - 1).mul_(1.0 / np.sqrt(shape[-1] if len(shape) == 2 else 128)).requires_grad_()
              for k, shape in keys({**CONFIG, "encoder_conv": None, "encoder_fc": None})}
    code = torch.rand(CONFIG["latent"], generator=gen) * 2 - 1
    vertices, faces = icosphere(3)
    template = torch.from_numpy(vertices)
    faces = torch.from_numpy(faces)
    cloud = torch.randn(10000, 3, generator=gen) * torch.tensor([0.8, 0.5, 0.4])
    dts = [0.1, 0.1]
    opt = torch.optim.Adam(list(params.values()), lr=1e-3)

    def sub(prefix):
        return {k[len(prefix):]: v for k, v in params.items() if k.startswith(prefix)}

    for step in range(steps + 1):
        start = time.perf_counter()
        target = cloud[torch.randint(0, cloud.shape[0], (2048,), generator=gen)]
        x = instance_norm(sub("norm0."), template, code)
        stages = []
        for block in (1, 2, 3):
            for node in (1, 2):
                p = sub(f"db{block}.l{node}.odefunc.")
                s = torch.tanh(code @ p["cond.weight"].T + p["cond.bias"])
                x = rk4_38(lambda y, p=p, s=s: dynamics(p, y, s), x, dts)
            x = instance_norm(sub(f"norm{block}."), x, code)
            stages.append(x)
        forward = time.perf_counter()
        loss = (chamfer(stages[0], target) + 2 * chamfer(sample(stages[1], faces, 2048, gen), target)
                + 7 * chamfer(sample(stages[2], faces, 2048, gen), target)) / 10
        loss_done = time.perf_counter()
        opt.zero_grad()
        loss.backward()
        backward = time.perf_counter()
        opt.step()
        end = time.perf_counter()
        if step > 0:
            print(json.dumps({"backend": "torch", "torch": torch.__version__, "threads": threads, "step": step,
                              "forward": forward - start, "chamfer": loss_done - forward, "backward": backward - loss_done,
                              "adam": end - backward, "total": end - start, "loss": loss.item()}))


if __name__ == "__main__":
    main()
