"""Training views read from a dataset's shards."""

from __future__ import annotations

import os

import numpy as np

from .manifest import DatasetError, load_manifest, shard_paths, verify
from .shards import read_samples


def load_pairs(directory: str | os.PathLike, split: str = "train", check: bool = True, adjacent_only: bool = True) -> dict[str, np.ndarray]:
    """The dynamics samples of a split as arrays (only pairs adjacent in the observation, the local
    dynamics predictor's view, unless ``adjacent_only`` is False).

    Returns ``pts_i``, ``pts_j`` (M,r,3) f32 m, ``direction`` (M,3) f32, ``moved`` (M,) f32 in {0,1},
    and ``keys`` (M,) str. ``check`` verifies every shard's sha256 first.
    """
    m = load_manifest(directory)
    if check:
        problems = verify(directory)
        if problems:
            raise DatasetError(f"dataset {directory} failed verification: {problems[0]}")
    paths = shard_paths(directory, m, "dynamics", split)
    cols: dict[str, list] = {"pts_i": [], "pts_j": [], "direction": [], "moved": [], "keys": []}
    for s in read_samples(paths):
        if adjacent_only and not s["json"].get("adjacent", True):
            continue
        cols["pts_i"].append(s["pts_i.npy"])
        cols["pts_j"].append(s["pts_j.npy"])
        cols["direction"].append(s["direction.npy"])
        cols["moved"].append(float(s["json"]["moved"]))
        cols["keys"].append(s["__key__"])
    if not cols["keys"]:
        raise DatasetError(f"dataset {directory} has no dynamics samples in split {split!r}")
    return {k: np.asarray(v, dtype=np.float32 if k != "keys" else object) for k, v in cols.items()}


def load_clutters(directory: str | os.PathLike, split: str = "test") -> list[dict]:
    """Decoded clutter records of a split, in shard order."""
    m = load_manifest(directory)
    return list(read_samples(shard_paths(directory, m, "clutters", split)))
