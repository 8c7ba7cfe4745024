"""Golden fixture for the authors' SVR layout in Rust (native/nmf/tests/svr_parity.rs).

The authors' `PointsSVR` (docs/nmf-single-view.md): torchvision `resnet18()` (fc included,
its 1000 logits the feature) → decoder Linear 1000→2000, ReLU, Linear 2000→2000, ReLU,
Linear 2000→3072 → 1024×3 points, centred. BatchNorm in eval mode.

The weights (24 M numbers, 95 MB) are too big to commit, so they are *generated*: every tensor
of the state_dict is filled from splitmix64 seeded by SEED ^ fnv1a64(key), which the Rust test
reproduces bit for bit (`svr_parity.rs::generated_tensor`). Only the input image and the
expected outputs are committed (~70 KB). Weights: ±√(6/fan_in) uniform for convolutions and
linear layers (He; keeps the random net's activations O(1)), biases ±0.1; BatchNorm weight
in [0.5, 1.5), bias in ±0.1, running_mean in ±0.1, running_var in [0.5, 1.5).

Run:  PYTHONPATH=.cache/venv-svr-torchvision .cache/venv-torch/bin/python tools/parity/make_svr_fixture.py
(torchvision 0.29.2 + pillow installed with `pip install --no-deps --target
.cache/venv-svr-torchvision torchvision==0.29.2 pillow`.)
Writes native/nmf/tests/fixtures/svr_resnet18_expected.safetensors:
  image_u8 [3, 137, 137] u8 (network input = image_u8 / 255, as f32)
  logits [1000] f32 (the encoder's output), points [1024, 3] f32 (the decoder's, centred)
  and, with --checkpoint PATH, the generated checkpoint itself as the authors save theirs
  (torch.save of the DataParallel state_dict, `module.` keys) for a manual `SvrModel::load` check.
"""
import argparse
import json
import os
import struct

import numpy as np
import torch
import torch.nn as nn
import torchvision

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "..", "native", "nmf", "tests", "fixtures")
SEED = 0x5F20_2020_0137
GAMMA = np.uint64(0x9E3779B97F4A7C15)
MASK = (1 << 64) - 1


def fnv1a64(text: str) -> int:
    h = 0xCBF29CE484222325
    for b in text.encode():
        h = ((h ^ b) * 0x100000001B3) & MASK
    return h


def splitmix_f32(seed: int, count: int) -> np.ndarray:
    """The first `count` next_f32() of meshflow's SplitMix64::new(seed), vectorised."""
    with np.errstate(over="ignore"):
        z = np.uint64(seed) + GAMMA * np.arange(1, count + 1, dtype=np.uint64)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(40)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def generated_tensor(key: str, shape: tuple) -> np.ndarray:
    """Same rule as svr_parity.rs: uniform in [lo, hi) = u * (hi - lo) + lo, in f32."""
    count = int(np.prod(shape))
    u = splitmix_f32(SEED ^ fnv1a64(key), count)
    leaf = key.rsplit(".", 1)[1]
    is_bn = len(shape) == 1 and not key.startswith("decoder.") and not key.startswith("fc.")
    if is_bn and leaf in ("weight", "running_var"):
        lo, hi = np.float32(0.5), np.float32(1.5)
    elif leaf in ("bias", "running_mean"):
        lo, hi = np.float32(-0.1), np.float32(0.1)
    else:
        fan_in = int(np.prod(shape[1:]))
        bound = np.sqrt(np.float32(6.0) / np.float32(fan_in)).astype(np.float32)
        lo, hi = -bound, bound
    return (u * (hi - lo) + lo).astype(np.float32).reshape(shape)


class PointsSVR(nn.Module):
    def __init__(self):
        super().__init__()
        self.encoder = torchvision.models.resnet18()
        self.decoder = nn.Sequential(nn.Linear(1000, 2000), nn.ReLU(), nn.Linear(2000, 2000), nn.ReLU(),
                                     nn.Linear(2000, 3072))

    def forward(self, image):
        feature = self.encoder(image)
        points = self.decoder(feature).view(-1, 1024, 3)
        return feature, points - points.mean(1, keepdim=True)


def write_safetensors(path, tensors):
    header, blobs, offset = {}, [], 0
    for name, arr in tensors.items():
        arr = np.ascontiguousarray(arr)
        dtype = {np.dtype(np.float32): "F32", np.dtype(np.uint8): "U8"}[arr.dtype]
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


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--checkpoint", default="", help="also write the generated torch checkpoint here")
    args = parser.parse_args()
    model = PointsSVR().eval()
    state = model.state_dict()
    for key, value in state.items():
        if key.endswith("num_batches_tracked"):
            continue
        value.copy_(torch.from_numpy(generated_tensor(key, tuple(value.shape))))
    # A smooth synthetic picture (gradients and a disc) from the same generator's noise.
    yy, xx = np.mgrid[0:137, 0:137].astype(np.float32) / 136.0
    noise = splitmix_f32(SEED, 3 * 137 * 137).reshape(3, 137, 137)
    disc = ((xx - 0.55) ** 2 + (yy - 0.45) ** 2 < 0.09).astype(np.float32)
    image = np.stack([xx, yy, disc]) * 0.8 + 0.2 * noise
    image_u8 = np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
    with torch.no_grad():
        logits, points = model(torch.from_numpy(image_u8.astype(np.float32) / 255.0)[None])
    os.makedirs(OUT, exist_ok=True)
    write_safetensors(os.path.join(OUT, "svr_resnet18_expected.safetensors"),
                      {"image_u8": image_u8, "logits": logits[0].numpy(), "points": points[0].numpy()})
    print("logits: mean |.|", float(logits.abs().mean()), "points: mean |.|", float(points.abs().mean()))
    if args.checkpoint:
        torch.save(nn.DataParallel(model).state_dict(), args.checkpoint)
        print("wrote", args.checkpoint)


if __name__ == "__main__":
    main()
