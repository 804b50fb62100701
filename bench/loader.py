"""Loader throughput: ShardIterable + pairs_view and the batched ShardBatches against reading the raw shard bytes.

    .venv/bin/python bench/loader.py [--shards DIR] [--num-shards 8] [--per-shard 500] [--points 256] [--repeats 5] [--workers 0,2]
                                     [--cold-repeats 3] [--no-cold]

Without ``--shards`` it writes dynamics-format shards (random clouds, every pair adjacent) once to a
temporary directory. Warm table: the page cache is warmed first, then every figure comes from the
same run, each the best of ``--repeats`` (the machine is shared). Rows: raw bytes (``read`` in 1 MiB
chunks), the shard reader alone (fast and ``tarfile`` engines, and webdataset's ``.decode()`` for
reference), the DataLoader over ShardIterable with shuffling (buffer 1000) and ``collate`` at each
worker count, and ``pairs_batches`` (ShardBatches: ready batches through ``ds.loader()``, i.e.
``DataLoader(ds, batch_size=None, collate_fn=identity)``) with ``io="read"`` and ``io="mmap"`` at
each worker count, shuffling across 2 shards held in memory; worker start-up is inside the timing and,
for workers > 0, again with persistent workers (steady state). Cold table (only as root with a
writable ``/proc/sys/vm/drop_caches``): ``sync; echo 1 > drop_caches`` before every timed run, raw
read against ShardBatches, the realistic case of training from disk. MB/s counts shard file bytes;
the ratio is to the raw read of the same table. The project's aim is a ratio >= 0.8.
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
    pairs_batches,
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


DROP_CACHES = Path("/proc/sys/vm/drop_caches")
AIM = 0.8


def can_drop_caches() -> bool:
    return os.geteuid() == 0 and DROP_CACHES.exists() and os.access(DROP_CACHES, os.W_OK)


def drop_caches() -> None:
    """``sync; echo 1 > /proc/sys/vm/drop_caches``: the next reads come from the disk."""
    os.sync()
    DROP_CACHES.write_text("1\n")


def best(fn: Callable[[], int], repeats: int, cold: bool = False) -> tuple[float, int]:
    """(best wall seconds, samples) over ``repeats`` calls of ``fn`` (which returns its sample count);
    with ``cold`` the page cache is dropped before each call (not timed)."""
    times, count = [], 0
    for _ in range(repeats):
        if cold:
            drop_caches()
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
    p.add_argument("--cold-repeats", type=int, default=3, help="timings per cold-cache row (each after dropping the page cache)")
    p.add_argument("--no-cold", action="store_true", help="skip the cold-cache table")
    a = p.parse_args()
    workers = [int(x) for x in a.workers.split(",")]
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

        def batches(workers: int, io: str = "read", persistent: bool = False, plain: bool = False) -> Callable[[], int]:
            ds = pairs_batches(paths, batch_size=a.batch_size, seed=0, io=io)
            if plain:  # DataLoader(ds, batch_size=None): torch's default_convert walks each batch
                return lambda: sum(len(b["key"]) for b in DataLoader(ds, batch_size=None, num_workers=workers))
            if persistent:
                dl = ds.loader(num_workers=workers, persistent_workers=True)
                sum(1 for _ in dl)
                return lambda: sum(len(b["key"]) for b in dl)
            return lambda: sum(len(b["key"]) for b in ds.loader(num_workers=workers))

        warm = [("raw read, 1 MiB chunks", *best(lambda: read_raw(paths) and samples, a.repeats))]
        warm.append(("read_shard (fast reader, no torch)", *best(lambda: sum(1 for q in paths for _ in read_shard(q)), a.repeats)))
        warm.append(("read_shard engine=tarfile (reference)", *best(lambda: sum(1 for q in paths for _ in read_shard(q, engine="tarfile")), min(a.repeats, 2))))
        warm.append(("webdataset .decode() (shards.read_samples)", *best(lambda: sum(1 for _ in read_samples(paths)), min(a.repeats, 2))))
        for w in workers:
            warm.append((f"ShardIterable+pairs_view, DataLoader workers={w}, bs={a.batch_size}", *best(loader(w), a.repeats)))
            if w:
                warm.append(("  same, persistent workers (start-up not timed)", *best(loader(w, persistent=True), a.repeats)))
        for w in workers:
            for io in ("read", "mmap"):
                warm.append((f"ShardBatches io={io}, .loader(num_workers={w}), bs={a.batch_size}", *best(batches(w, io), a.repeats)))
                if w:
                    warm.append(("  same, persistent workers (start-up not timed)", *best(batches(w, io, persistent=True), a.repeats)))
                elif io == "read":
                    warm.append(("  same, plain DataLoader(ds, batch_size=None) (default_convert)", *best(batches(w, io, plain=True), a.repeats)))
        warm.append(("raw read again (drift check)", *best(lambda: read_raw(paths) and samples, a.repeats)))
        cold = []
        cold_note = ""
        if a.no_cold:
            cold_note = "cold-cache table skipped (--no-cold)"
        elif not can_drop_caches():
            cold_note = f"cold-cache table skipped: needs root and a writable {DROP_CACHES}"
        else:
            cold.append(("raw read, 1 MiB chunks, cold", *best(lambda: read_raw(paths) and samples, a.cold_repeats, cold=True)))
            for w in workers:
                for io in ("read", "mmap"):
                    cold.append((f"ShardBatches io={io}, workers={w}, bs={a.batch_size}, cold", *best(batches(w, io), a.cold_repeats, cold=True)))
            cold.append(("raw read again, cold (drift check)", *best(lambda: read_raw(paths) and samples, a.cold_repeats, cold=True)))
    print(f"{source}: {samples} samples, {nbytes / 1e6:.1f} MB ({nbytes / samples / 1e3:.1f} kB/sample); "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; warm: best of {a.repeats}, cold: best of {a.cold_repeats}")
    met = []
    for title, rows in (("warm page cache (shard files already in memory)", warm), ("cold page cache (dropped before every run)", cold)):
        if not rows:
            continue
        raw_mbs = nbytes / rows[0][1] / 1e6
        print(f"\n{title}\n")
        print("| path | samples/s | MB/s | us/sample | ratio to raw |")
        print("|---|---|---|---|---|")
        for name, sec, n in rows:
            mbs = nbytes / sec / 1e6
            ratio = mbs / raw_mbs
            print(f"| {name} | {n / sec:,.0f} | {mbs:,.0f} | {1e6 * sec / n:.1f} | {ratio:.3f} |")
            if ratio >= AIM and not name.startswith("raw"):
                met.append(f"{title.split(' (')[0]}: {name.strip()} ({ratio:.2f}x)")
    if cold_note:
        print(f"\n{cold_note}")
    print(f"\nrows meeting the {AIM}x aim: " + ("; ".join(met) if met else "none"))


if __name__ == "__main__":
    main()
