"""Shard reading speed: the project's one reader (:mod:`clutterbench.datasets.reader`) against
reading the raw bytes and against webdataset's own per-sample decoder, on the same shards in one run.

    .venv/bin/python bench/loader.py [--shards DIR] [--num-shards 8] [--per-shard 500] [--points 256] [--repeats 3]

Without ``--shards`` it writes dynamics-format shards (random clouds) once to a temporary directory.
The page cache is warmed first; every figure is the best of ``--repeats`` (the machine is shared).
Rows: the raw bytes (``read`` in 1 MiB chunks), ``reader.read_samples`` (tar iteration + decoding),
and webdataset's ``WebDataset(...).decode()`` (the reference whose samples the reader must equal;
the run checks that they do). The last column is each row's speed over webdataset's.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import webdataset as wds
from clutterbench.datasets.reader import read_samples
from clutterbench.datasets.shards import ShardSetWriter


def write_shards(directory: Path, num_shards: int, per_shard: int, points: int) -> list[Path]:
    """``num_shards`` x ``per_shard`` dynamics samples with (points, 3) f32 clouds."""
    rng = np.random.default_rng(0)
    w = ShardSetWriter(directory, "dynamics", "train", per_shard)
    for n in range(num_shards * per_shard):
        seed, i, j = n // 100, n // 10 % 10, n % 10
        w.write(f"c{seed:09d}_o{i:02d}_o{j:02d}_d00", {
            "pts_i.npy": rng.random((points, 3), dtype=np.float32), "pts_j.npy": rng.random((points, 3), dtype=np.float32),
            "direction.npy": rng.random(3, dtype=np.float32),
            "json": {"i": i, "j": j, "direction_index": 0, "seed": seed, "adjacent": True, "hops": 1, "best_direction": True,
                     "moved": bool(n % 2), "translation": 0.0, "rotation": 0.0}})
    return [directory / s.file for s in w.close()]


def find_shards(directory: Path) -> list[Path]:
    paths = sorted(directory.glob("dynamics-*.tar"))
    if not paths:
        raise SystemExit(f"{directory} holds no dynamics-*.tar shards; expected a dataset directory (or leave out --shards)")
    return paths


def read_raw(paths: list[Path]) -> int:
    total = 0
    for p in paths:
        with open(p, "rb", buffering=0) as f:
            while block := f.read(1 << 20):
                total += len(block)
    return total


def webdataset_samples(paths: list[Path]):
    return iter(wds.WebDataset([str(p) for p in paths], shardshuffle=False, empty_check=False,
                               nodesplitter=lambda urls: urls).decode())


def best(fn: Callable[[], object], repeats: int) -> float:
    out = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shards", type=Path, help="a directory of dynamics-*.tar shards (default: write synthetic ones)")
    p.add_argument("--num-shards", type=int, default=8)
    p.add_argument("--per-shard", type=int, default=500)
    p.add_argument("--points", type=int, default=256)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        paths = find_shards(a.shards) if a.shards else write_shards(Path(tmp), a.num_shards, a.per_shard, a.points)
        nbytes = read_raw(paths)  # warms the page cache
        ours, ref = list(read_samples(paths)), list(webdataset_samples(paths))
        same = len(ours) == len(ref) and all(
            x["__key__"] == y["__key__"] and x.keys() <= y.keys() and all(
                (np.array_equal(x[k], y[k]) and x[k].dtype == y[k].dtype) if isinstance(x[k], np.ndarray) else x[k] == y[k]
                for k in x) for x, y in zip(ours, ref))
        n = len(ours)
        rows = [("raw read (1 MiB chunks)", best(lambda: read_raw(paths), a.repeats)),
                ("reader.read_samples", best(lambda: sum(1 for _ in read_samples(paths)), a.repeats)),
                ("webdataset .decode() (reference)", best(lambda: sum(1 for _ in webdataset_samples(paths)), a.repeats))]
        ref_s = rows[2][1]
        print(f"{len(paths)} shards, {n} samples, {nbytes / 1e6:.1f} MB; reader samples equal webdataset's: {same}")
        print("| path | seconds | samples/s | MB/s | x webdataset |\n|---|---|---|---|---|")
        for name, s in rows:
            print(f"| {name} | {s:.3f} | {n / s:,.0f} | {nbytes / 1e6 / s:,.0f} | {ref_s / s:.2f} |")
        return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
