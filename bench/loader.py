"""Loader throughput: ShardIterable + pairs_view through a DataLoader against reading the raw shard bytes.

    .venv/bin/python bench/loader.py [--shards DIR] [--num-shards 8] [--per-shard 500] [--points 256] [--repeats 5] [--workers 0,2]

Without ``--shards`` it writes dynamics-format shards (random clouds, every pair adjacent) once to a
temporary directory. The page cache is warmed first, then every figure comes from the same run, each
the best of ``--repeats`` (the machine is shared). Rows: raw bytes (``read`` in 1 MiB chunks), the
shard reader alone (fast and ``tarfile`` engines, and webdataset's ``.decode()`` for reference), and
the DataLoader with shuffling (buffer 1000) and ``collate`` at each worker count, with worker start-up
inside the timing and, for workers > 0, again with persistent workers (steady state). MB/s counts shard file bytes; the ratio is to the raw read.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from clutterbench.datasets.shards import ShardSetWriter, read_samples
from clutterbench.datasets.torchdata import (
    ShardIterable,
    collate,
    pairs_view,
    read_shard,
)
from torch.utils.data import DataLoader


def write_shards(directory: Path, num_shards: int, per_shard: int, points: int) -> list[Path]:
    """``num_shards`` x ``per_shard`` dynamics samples with (points, 3) f32 clouds."""
    rng = np.random.default_rng(0)
    w = ShardSetWriter(directory, "dynamics", "train", per_shard)
    for n in range(num_shards * per_shard):
        seed, i, j, k = n // 100, n // 10 % 10, n % 10, 0
        w.write(f"c{seed:09d}_o{i:02d}_o{j:02d}_d{k:02d}", {
            "pts_i.npy": rng.random((points, 3), dtype=np.float32), "pts_j.npy": rng.random((points, 3), dtype=np.float32),
            "direction.npy": rng.random(3, dtype=np.float32),
            "json": {"i": i, "j": j, "direction_index": k, "seed": seed, "adjacent": True, "hops": 1, "best_direction": True,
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


def best(fn: Callable[[], int], repeats: int) -> tuple[float, int]:
    """(best wall seconds, samples) over ``repeats`` calls of ``fn`` (which returns its sample count)."""
    times, count = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        count = fn()
        times.append(time.perf_counter() - t0)
    return min(times), count


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shards", type=Path, help="directory of dynamics-*.tar shards to read instead of generated ones")
    p.add_argument("--num-shards", type=int, default=8)
    p.add_argument("--per-shard", type=int, default=500, help="samples per generated shard")
    p.add_argument("--points", type=int, default=256, help="particles per generated cloud")
    p.add_argument("--repeats", type=int, default=5, help="timings per row; the best is reported")
    p.add_argument("--workers", default="0,2", help="DataLoader num_workers values, comma separated")
    p.add_argument("--batch-size", type=int, default=64)
    a = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="clutterbench-loader-") as tmp:
        if a.shards is not None:
            paths, source = find_shards(a.shards), str(a.shards)
        else:
            paths = write_shards(Path(tmp), a.num_shards, a.per_shard, a.points)
            source = f"{a.num_shards} generated shards x {a.per_shard} samples, {a.points}x3 f32 clouds"
        nbytes = sum(q.stat().st_size for q in paths)
        samples = sum(1 for q in paths for _ in read_shard(q))
        for _ in range(2):
            read_raw(paths)  # warm the page cache

        def loader(workers: int, persistent: bool = False) -> Callable[[], int]:
            ds = ShardIterable(paths, view=pairs_view(), seed=0)
            kw = {"batch_size": a.batch_size, "num_workers": workers, "collate_fn": collate}
            if persistent:  # steady state: workers started once, outside the timing
                dl = DataLoader(ds, persistent_workers=True, **kw)
                sum(1 for _ in dl)
                return lambda: sum(len(b["key"]) for b in dl)
            return lambda: sum(len(b["key"]) for b in DataLoader(ds, **kw))

        rows = [("raw read, 1 MiB chunks", *best(lambda: read_raw(paths) and samples, a.repeats))]
        rows.append(("read_shard (fast reader, no torch)", *best(lambda: sum(1 for q in paths for _ in read_shard(q)), a.repeats)))
        rows.append(("read_shard engine=tarfile (reference)", *best(lambda: sum(1 for q in paths for _ in read_shard(q, engine="tarfile")), min(a.repeats, 2))))
        rows.append(("webdataset .decode() (shards.read_samples)", *best(lambda: sum(1 for _ in read_samples(paths)), min(a.repeats, 2))))
        for w in (int(x) for x in a.workers.split(",")):
            rows.append((f"ShardIterable+pairs_view, DataLoader workers={w}, bs={a.batch_size}", *best(loader(w), a.repeats)))
            if w:
                rows.append(("  same, persistent workers (start-up not timed)", *best(loader(w, persistent=True), a.repeats)))
    raw_mbs = nbytes / rows[0][1] / 1e6
    print(f"{source}: {samples} samples, {nbytes / 1e6:.1f} MB ({nbytes / samples / 1e3:.1f} kB/sample); "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; best of {a.repeats}\n")
    print("| path | samples/s | MB/s | us/sample | ratio to raw |")
    print("|---|---|---|---|---|")
    for name, sec, n in rows:
        mbs = nbytes / sec / 1e6
        print(f"| {name} | {n / sec:,.0f} | {mbs:,.0f} | {1e6 * sec / n:.1f} | {mbs / raw_mbs:.3f} |")


if __name__ == "__main__":
    main()
