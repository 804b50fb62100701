"""A dataset's splits as what training and evaluation use: arrays of dynamics pairs, clutter
records, retrieval episodes. Shards are read by :mod:`clutterbench.datasets.reader`."""

from __future__ import annotations

import os

import numpy as np

from .manifest import DatasetError
from .registry import Dataset, open_dataset
from .reader import read_samples


def particles_key(clutter: str, obj: int) -> str:
    """The key of an object's particles record in a format 2 dynamics dataset."""
    return f"{clutter}_o{obj:02d}"


def _open(data, store, kind: str) -> Dataset:
    ds = data if isinstance(data, Dataset) else open_dataset(data, store=store)
    if ds.kind != kind:
        raise DatasetError(f"dataset {ds.ref} holds {ds.kind} records, expected a {kind} dataset (like <scenario>-{kind}@VERSION)")
    return ds


def load_pairs(data: str | os.PathLike | Dataset, split: str = "train", check: bool = True, adjacent_only: bool = True,
               store: str | os.PathLike | None = None, others: bool = False) -> dict[str, np.ndarray]:
    """The dynamics samples of a split as arrays (only pairs adjacent in the observation, the local
    dynamics predictor's view, unless ``adjacent_only`` is False), from either dynamics format.

    Returns ``pts_i``, ``pts_j`` (M,r,3) f32 m, ``direction`` (M,3) f32, ``moved`` (M,) f32 in {0,1},
    and ``keys`` (M,) str. ``check`` verifies every shard's sha256 first. ``others`` (format 2 only)
    adds ``others`` (M,) object: per pair, the tuple of the particles of every other object of its
    clutter's particles stream (its visible objects), in ascending object id (shared, not copied).
    """
    ds = _open(data, store, "dynamics")
    if check:
        problems = ds.verify()
        if problems:
            raise DatasetError(f"dataset {ds.ref} failed verification: {problems[0]}")
    shared = ds.manifest["generator"].get("dynamics_format", 1) >= 2
    if others and not shared:
        raise DatasetError(f"dataset {ds.ref} is dynamics format 1, whose pairs do not keep the other objects' "
                           "particles; regenerate it in format 2 for a model that sees the pair's surroundings")
    if shared:  # format 2: each object's particles once per clutter, pairs name their clutter and objects
        particles = {s["__key__"]: s["particles.npy"] for s in read_samples(ds.shards("particles", split))}
        pairs = read_samples(ds.shards("dynamics", split), fields=["json"])
    else:
        pairs = read_samples(ds.shards("dynamics", split))
    cols: dict[str, list] = {"pts_i": [], "pts_j": [], "direction": [], "moved": [], "keys": []}
    if others:
        cols["others"], by_clutter = [], {}
        for key in particles:  # c<seed>_o<i:02d>
            clutter, obj = key.rsplit("_o", 1)
            by_clutter.setdefault(clutter, []).append((int(obj), particles[key]))
        for objs in by_clutter.values():  # ascending object id, as the evaluator lists the visible ones
            objs.sort(key=lambda o: o[0])
    for s in pairs:
        meta = s["json"]
        if adjacent_only and not meta.get("adjacent", True):
            continue
        if shared:
            clutter = s["__key__"].split("_", 1)[0]
            try:
                cols["pts_i"].append(particles[particles_key(clutter, meta["i"])])
                cols["pts_j"].append(particles[particles_key(clutter, meta["j"])])
            except KeyError as e:
                raise DatasetError(f"dataset {ds.ref}: pair {s['__key__']} refers to particles {e.args[0]} that its "
                                   f"{split} particles stream does not hold; regenerate the dataset") from None
            cols["direction"].append(meta["direction"])
            if others:
                cols["others"].append(tuple(p for k, p in by_clutter[clutter] if k not in (meta["i"], meta["j"])))
        else:
            cols["pts_i"].append(s["pts_i.npy"])
            cols["pts_j"].append(s["pts_j.npy"])
            cols["direction"].append(s["direction.npy"])
        cols["moved"].append(float(meta["moved"]))
        cols["keys"].append(s["__key__"])
    if not cols["keys"]:
        raise DatasetError(f"dataset {ds.ref} has no dynamics samples in split {split!r}")
    out = {k: np.asarray(v, dtype=np.float32 if k != "keys" else object) for k, v in cols.items() if k != "others"}
    if others:
        out["others"] = np.empty(len(cols["others"]), dtype=object)
        out["others"][:] = cols["others"]
    return out


def load_clutters(data: str | os.PathLike | Dataset, split: str = "test", store: str | os.PathLike | None = None) -> list[dict]:
    """Decoded clutter records of a split, in shard order."""
    ds = _open(data, store, "clutters")
    return list(read_samples(ds.shards("clutters", split)))


def load_episodes(data: str | os.PathLike | Dataset, split: str = "test", store: str | os.PathLike | None = None) -> list[dict]:
    """Retrieval episodes of a split from a directions dataset: each clutter record (from its parent
    clutters dataset) with its ``graph`` record (target, support graph) attached; a dataset made with
    ``--first N`` covers the first N clutters of each split."""
    ds = _open(data, store, "directions")
    clutters = load_clutters(ds.parent("clutters", store), split)
    first = int((ds.manifest.get("generator") or {}).get("first") or 0)
    if first:  # made with --first N: the first N clutters of each split
        clutters = clutters[:first]
    graphs = {g["__key__"]: g for g in read_samples(ds.shards("graphs", split))}
    if set(graphs) != {c["__key__"] for c in clutters}:
        raise DatasetError(f"dataset {ds.ref} and its clutters parent disagree on the {split} clutters; regenerate {ds.ref}")
    for c in clutters:
        c["graph"] = graphs[c["__key__"]]
    return clutters
