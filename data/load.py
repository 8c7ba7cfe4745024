"""Reading the built data set from Python (evaluation and baseline scripts).

    from data.load import DataSet
    ds = DataSet()                       # .cache/data of this checkout
    for record in ds.records("test"):    # manifest records, id order
        points, normals = ds.points(record)

Only numpy is needed. Rust code reads the same `points/<id>.npy` files with candle's
`Tensor::read_npy` and the split lists in `splits/<split>.txt`.
"""

from __future__ import annotations

import json
import os

import numpy as np

DEFAULT_ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".cache", "data")
SPLITS = ("train", "val", "test")


class DataSet:
    def __init__(self, root: str = DEFAULT_ROOT):
        self.root = os.path.abspath(root)
        manifest_path = os.path.join(self.root, "manifest.json")
        if not os.path.exists(manifest_path):
            raise FileNotFoundError(f"no data set at {self.root} (build it with `make data`)")
        with open(manifest_path) as handle:
            self.manifest = json.load(handle)
        self.by_id = {r["id"]: r for r in self.manifest["shapes"]}

    def records(self, split: str | None = None, category: str | None = None, source: str | None = None) -> list[dict]:
        """Manifest records, optionally of one split, category and/or source."""
        if split is not None and split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
        return [r for r in self.manifest["shapes"]
                if (split is None or r["split"] == split) and (category is None or r["category"] == category)
                and (source is None or r["source"] == source)]

    def points(self, record_or_id) -> tuple[np.ndarray, np.ndarray]:
        """(points, normals), each float32 (N, 3), in the unit sphere, Y-up."""
        record = self.by_id[record_or_id] if isinstance(record_or_id, str) else record_or_id
        data = np.load(os.path.join(self.root, record["point_file"])).astype(np.float32)
        return data[:, :3], data[:, 3:]

    def stacked(self, split: str) -> tuple[list[str], np.ndarray]:
        """All shapes of a split as one float16 array (S, N, 6), with their ids in order."""
        records = self.records(split)
        return [r["id"] for r in records], np.stack([np.load(os.path.join(self.root, r["point_file"])) for r in records])
