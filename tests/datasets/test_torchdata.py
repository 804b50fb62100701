"""Torch streaming datasets over shards: the tar reader, exact cover over ranks x workers, seeded order, views."""

from __future__ import annotations

import io
import json
import pickle
import tarfile
from pathlib import Path

import numpy as np
import pytest
import torch
from clutterbench.datasets.shards import ShardSetWriter
from clutterbench.datasets.torchdata import (
    ShardBatches,
    ShardIterable,
    collate,
    decode_npy,
    directions_view,
    grasps_view,
    identity,
    load_scenes,
    pairs_batches,
    pairs_view,
    read_shard,
    scenes_view,
    split_plan,
)
from torch.utils.data import DataLoader

R = 4  # particles per cloud: tiny arrays keep the file fast


def dynamics_record(seed: int, i: int, j: int, k: int) -> tuple[str, dict]:
    rng = np.random.default_rng([seed, i, j, k])
    key = f"c{seed:09d}_o{i:02d}_o{j:02d}_d{k:02d}"
    return key, {
        "pts_i.npy": rng.random((R, 3), dtype=np.float32), "pts_j.npy": rng.random((R, 3), dtype=np.float32),
        "direction.npy": rng.random(3, dtype=np.float32),
        "json": {"i": i, "j": j, "direction_index": k, "seed": seed, "adjacent": (i + j + k) % 3 != 0, "hops": 1,
                 "best_direction": k == 0, "moved": (i * j + k) % 2 == 1, "translation": 0.01 * k, "rotation": 0.02 * k},
    }


def write_dynamics(directory: Path, count: int, maxcount: int) -> tuple[list[Path], list[int], list[str]]:
    """``count`` dynamics samples in shards of ``maxcount``: (paths, per-shard counts, keys in file order)."""
    directory.mkdir(parents=True, exist_ok=True)
    w = ShardSetWriter(directory, "dynamics", "train", maxcount)
    keys = []
    for n in range(count):
        key, fields = dynamics_record(100 + n // 12, n // 4 % 3, 3 + n % 4, n % 2)
        w.write(key, fields)
        keys.append(key)
    infos = w.close()
    return [directory / s.file for s in infos], [s.samples for s in infos], keys


@pytest.fixture(scope="module")
def shard_sets(tmp_path_factory) -> dict[int, tuple[list[Path], list[int], list[str]]]:
    """Shard sets of 1, 3 and 7 shards (fewer and more than the up to 6 consumers below)."""
    root = tmp_path_factory.mktemp("torchdata")
    sets = {1: write_dynamics(root / "s1", 23, 50), 3: write_dynamics(root / "s3", 50, 17), 7: write_dynamics(root / "s7", 67, 10)}
    for n, (paths, counts, _) in sets.items():
        assert len(paths) == n, counts
    return sets


def loader_keys(ds: ShardIterable, num_workers: int, batch_size: int = 5) -> list[str]:
    out = []
    for batch in DataLoader(ds, batch_size=batch_size, num_workers=num_workers, collate_fn=collate):
        out.extend(batch["key"])
    return out


# --- reader ----------------------------------------------------------------------------------


def test_fast_reader_matches_tarfile_reader(shard_sets):
    paths, counts, keys = shard_sets[3]
    got = []
    for p, count in zip(paths, counts):
        fast, ref = list(read_shard(p)), list(read_shard(p, engine="tarfile"))
        assert len(fast) == len(ref) == count
        for a, b in zip(fast, ref):
            assert a.keys() == b.keys() == {"__key__", "__shard__", "__index__", "pts_i.npy", "pts_j.npy", "direction.npy", "json"}
            for k in a:
                if isinstance(a[k], np.ndarray):
                    assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and np.array_equal(a[k], b[k])
                    assert a[k].flags.writeable
                else:
                    assert a[k] == b[k]
            assert a["__shard__"] == p.name
        got += [s["__key__"] for s in fast]
    assert got == keys
    _, fields = dynamics_record(100, 0, 3, 0)
    first = next(read_shard(paths[0]))
    assert first["json"] == fields["json"] and np.array_equal(first["pts_i.npy"], fields["pts_i.npy"])


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


@pytest.mark.parametrize("fmt", [tarfile.USTAR_FORMAT, tarfile.GNU_FORMAT, tarfile.PAX_FORMAT])
def test_reader_handles_long_names_and_prefixes(tmp_path, fmt):
    key = "deep/" * 12 + "k" * 90 if fmt == tarfile.USTAR_FORMAT else "k" * 150  # ustar: name prefix; gnu/pax: long-name headers
    members = [(f"{key}.a.npy", _npy(np.arange(6, dtype=np.int16).reshape(2, 3))), (f"{key}.json", b'{"x":1}'),
               ("short.a.npy", _npy(np.asfortranarray(np.arange(6.0).reshape(2, 3)))), ("noext", b"skipped")]
    path = tmp_path / "t.tar"
    with tarfile.open(path, "w", format=fmt) as tar:
        d = tarfile.TarInfo("adir")
        d.type = tarfile.DIRTYPE
        tar.addfile(d)
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    fast, ref = list(read_shard(path)), list(read_shard(path, engine="tarfile"))
    assert [s["__key__"] for s in fast] == [s["__key__"] for s in ref] == [key, "short"]
    assert fast[0]["json"] == {"x": 1} and fast[0]["a.npy"].dtype == np.int16
    assert fast[1]["a.npy"].flags.f_contiguous and np.array_equal(fast[1]["a.npy"], ref[1]["a.npy"])


def test_reader_rejects_truncated_and_corrupt_shards(shard_sets, tmp_path):
    data = shard_sets[1][0][0].read_bytes()
    cut = tmp_path / "cut.tar"
    cut.write_bytes(data[: len(data) // 2 + 100])
    with pytest.raises(ValueError, match="ends inside a tar"):
        list(read_shard(cut))
    bad = bytearray(data)
    bad[257:262] = b"xxxxx"  # first header loses its magic and no longer matches its checksum
    (tmp_path / "bad.tar").write_bytes(bytes(bad))
    with pytest.raises(ValueError, match="checksum"):
        list(read_shard(tmp_path / "bad.tar"))
    with pytest.raises(ValueError, match="npy magic"):
        decode_npy(b"not an npy payload")


def test_reader_rejects_repeated_field(tmp_path):
    path = tmp_path / "dup.tar"
    with tarfile.open(path, "w") as tar:
        for _ in range(2):
            info = tarfile.TarInfo("k.json")
            info.size = 2
            tar.addfile(info, io.BytesIO(b"{}"))
    with pytest.raises(ValueError, match="repeats field 'json'"):
        list(read_shard(path))


# --- split -----------------------------------------------------------------------------------


@pytest.mark.parametrize("n_shards", range(13))
def test_split_plan_is_an_exact_cover(n_shards):
    sizes = [5 + (s * 7) % 11 for s in range(n_shards)]
    every = sorted((s, i) for s in range(n_shards) for i in range(sizes[s]))
    for n in range(1, 9):
        got = []
        for c in range(n):
            for s, stride, offset in split_plan(n_shards, n, c):
                got += [(s, i) for i in range(sizes[s]) if i % stride == offset]
        assert sorted(got) == every, (n_shards, n)
        if n_shards % n == 0:  # whole shards only, each read once
            assert all(stride == 1 for c in range(n) for _, stride, _ in split_plan(n_shards, n, c))


@pytest.mark.parametrize("n_shards", [1, 3, 7])
@pytest.mark.parametrize("num_workers", [0, 2])
@pytest.mark.parametrize("world_size", [1, 2, 3])
def test_epoch_is_exact_cover_over_ranks_and_workers(shard_sets, n_shards, num_workers, world_size):
    paths, counts, keys = shard_sets[n_shards]
    got = []
    for rank in range(world_size):
        ds = ShardIterable(paths, view=pairs_view(adjacent_only=False), seed=3, buffer_size=8, rank=rank, world_size=world_size,
                           samples=counts)
        ds.set_epoch(1)
        got += loader_keys(ds, num_workers)
    assert len(got) == len(keys) == ds.num_samples()
    assert sorted(got) == sorted(keys)


def test_filter_runs_after_split(shard_sets):
    paths, _, keys = shard_sets[3]
    adjacent = {k for p in paths for k, s in ((s["__key__"], s) for s in read_shard(p)) if s["json"]["adjacent"]}
    assert 0 < len(adjacent) < len(keys)
    got = []
    for rank in range(2):
        got += loader_keys(ShardIterable(paths, view=pairs_view(), rank=rank, world_size=2), num_workers=2)
    assert sorted(got) == sorted(adjacent)


def test_bad_arguments_are_refused(shard_sets):
    paths, counts, _ = shard_sets[3]
    with pytest.raises(ValueError, match=r"rank 2 must be in \[0, world_size 2\)"):
        ShardIterable(paths, rank=2, world_size=2)
    with pytest.raises(ValueError, match="given together"):
        ShardIterable(paths, rank=0)
    with pytest.raises(ValueError, match="empty"):
        ShardIterable([])
    with pytest.raises(ValueError, match="one count per shard"):
        ShardIterable(paths, samples=counts[:1])
    with pytest.raises(ValueError, match="per-shard sample counts"):
        ShardIterable(paths).num_samples()
    with pytest.raises(ValueError, match="epoch -1"):
        ShardIterable(paths).set_epoch(-1)


# --- order -----------------------------------------------------------------------------------


@pytest.mark.parametrize("num_workers", [0, 2])
def test_order_is_seeded_per_epoch(shard_sets, num_workers):
    paths, _, keys = shard_sets[7]
    ds = ShardIterable(paths, view=pairs_view(adjacent_only=False), seed=11, buffer_size=16)
    first, again = loader_keys(ds, num_workers), loader_keys(ds, num_workers)
    assert first == again and sorted(first) == sorted(keys) and first != keys
    ds.set_epoch(1)
    other = loader_keys(ds, num_workers)
    assert sorted(other) == sorted(first) and other != first
    ds.set_epoch(0)
    assert loader_keys(ds, num_workers) == first
    reseeded = ShardIterable(paths, view=pairs_view(adjacent_only=False), seed=12, buffer_size=16)
    assert loader_keys(reseeded, num_workers) != first


def test_shard_order_is_shared_by_ranks_and_changes_with_epoch(shard_sets):
    paths = shard_sets[7][0]
    a, b = ShardIterable(paths, seed=5, rank=0, world_size=2), ShardIterable(paths, seed=5, rank=1, world_size=2)
    orders = set()
    for epoch in range(4):
        a.set_epoch(epoch)
        b.set_epoch(epoch)
        assert a.shard_order() == b.shard_order()
        orders.add(tuple(a.shard_order()))
    assert len(orders) > 1


def test_no_shuffle_is_file_order(shard_sets):
    paths, _, keys = shard_sets[7]
    ds = ShardIterable(paths, view=identity, shuffle=False)
    assert [s["__key__"] for s in ds] == keys
    ds.set_epoch(3)
    assert [s["__key__"] for s in ds] == keys
    assert loader_keys(ShardIterable(paths, view=pairs_view(adjacent_only=False), shuffle=False), 0) == keys


# --- DDP -------------------------------------------------------------------------------------


def _ddp_rank(rank: int, world_size: int, init_file: str, paths: list[str], out_dir: str) -> None:
    torch.distributed.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world_size)
    try:
        ds = ShardIterable(paths, view=pairs_view(adjacent_only=False), seed=7, buffer_size=8)  # rank from the process group
        assert ds.rank_world() == (rank, world_size)
        assert pickle.loads(pickle.dumps(ds)).rank_world() == (rank, world_size)  # what spawned workers would see
        keys = loader_keys(ds, num_workers=2)
        gathered: list = [None] * world_size
        torch.distributed.all_gather_object(gathered, keys)
        if rank == 0:
            Path(out_dir, "keys.json").write_text(json.dumps(gathered))
    finally:
        torch.distributed.destroy_process_group()


def test_ddp_two_ranks_gloo_cover_the_epoch(shard_sets, tmp_path):
    paths, _, keys = shard_sets[3]  # 3 shards < 2 ranks x 2 workers: sample-level split
    torch.multiprocessing.spawn(_ddp_rank, args=(2, str(tmp_path / "init"), [str(p) for p in paths], str(tmp_path)), nprocs=2, join=True)
    per_rank = json.loads((tmp_path / "keys.json").read_text())
    assert len(per_rank) == 2 and all(per_rank)
    assert not set(per_rank[0]) & set(per_rank[1])
    assert sorted(per_rank[0] + per_rank[1]) == sorted(keys)


# --- views -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def record_sets(tmp_path_factory) -> dict[str, list[Path]]:
    """One clutter (seed 5, 3 objects) with matching directions, grasps and dynamics shards."""
    root = tmp_path_factory.mktemp("records")
    rng = np.random.default_rng(0)
    n, q, N = 3, 4, 30
    labels = (np.arange(N) % n).astype(np.int32)
    ws = {k: ShardSetWriter(root, k, "train", 2) for k in ("clutters", "directions", "grasps", "dynamics")}
    ws["clutters"].write("c000000005", {"points.npy": rng.random((N, 3), dtype=np.float32), "labels.npy": labels,
                                        "adjacency.npy": np.eye(n, dtype=np.uint8), "contact.npy": np.zeros((n, n), np.uint8),
                                        "json": {"clutter": {"scenario": "demo"}, "n": n, "visible": [0, 1, 2], "seed": 5}})
    for i in range(n):
        ws["directions"].write(f"c000000005_o{i:02d}", {
            "directions.npy": rng.random((q, 3), dtype=np.float32), "translation.npy": rng.random((q, n), dtype=np.float32),
            "rotation.npy": rng.random((q, n), dtype=np.float32), "moved.npy": np.zeros((q, n), np.uint8),
            "scores.npy": rng.random(q, dtype=np.float32), "json": {"object": i, "best": i % q, "seed": 5}})
        for gi in range(2):
            ws["grasps"].write(f"c000000005_o{i:02d}_g{gi:02d}", {
                "point.npy": rng.random(3, dtype=np.float32), "rotation.npy": np.eye(3, dtype=np.float32),
                "json": {"object": i, "index": gi, "seed": 5, "success": gi == 0, "reason": "ok", "lifted": True, "moved": [],
                         "disturbance": 0.5 * gi, "safe": gi == 0}})
    for k in range(6):
        key, fields = dynamics_record(5, k % 3, (k + 1) % 3, k // 3)
        ws["dynamics"].write(key, fields)
    return {k: [root / s.file for s in w.close()] for k, w in ws.items()}


def test_pairs_view_and_collate(record_sets):
    paths = record_sets["dynamics"]
    raw = [s for p in paths for s in read_shard(p)]
    ds = ShardIterable(paths, view=pairs_view(), shuffle=False)
    (batch,) = list(DataLoader(ds, batch_size=64, collate_fn=collate))
    kept = [s for s in raw if s["json"]["adjacent"]]
    assert 0 < len(kept) < len(raw) and batch["key"] == [s["__key__"] for s in kept]
    b = len(kept)
    assert batch["pts_i"].shape == (b, R, 3) and batch["pts_i"].dtype == torch.float32
    assert batch["pts_j"].shape == (b, R, 3) and batch["direction"].shape == (b, 3)
    assert batch["moved"].dtype == torch.float32 and batch["moved"].tolist() == [float(s["json"]["moved"]) for s in kept]
    assert torch.equal(batch["pts_j"][0], torch.from_numpy(kept[0]["pts_j.npy"]))
    everything = ShardIterable(paths, view=pairs_view(adjacent_only=False), shuffle=False)
    assert len(list(everything)) == len(raw)


def test_directions_and_grasps_views_with_scenes(record_sets):
    scenes = load_scenes(record_sets["clutters"])
    assert list(scenes) == ["c000000005"] and scenes["c000000005"]["labels"].dtype == np.int32
    labels = torch.from_numpy(scenes["c000000005"]["labels"])
    items = list(ShardIterable(record_sets["directions"], view=directions_view(scenes), shuffle=False))
    assert [it["object"].item() for it in items] == [0, 1, 2]
    for it in items:
        assert it["directions"].shape == (4, 3) and it["scores"].shape == (4,) and it["object"].dtype == torch.int64
        assert it["points"].shape == (30, 3) and torch.equal(it["mask"], labels == it["object"])
    batch = collate(items)
    assert batch["directions"].shape == (3, 4, 3) and batch["mask"].shape == (3, 30) and batch["key"][2] == "c000000005_o02"
    plain = next(iter(ShardIterable(record_sets["directions"], view=directions_view(), shuffle=False)))
    assert "points" not in plain and plain["best"].item() == 0

    grasps = list(ShardIterable(record_sets["grasps"], view=grasps_view(scenes), shuffle=False))
    assert len(grasps) == 6
    g = collate(grasps)
    assert g["point"].shape == (6, 3) and g["rotation"].shape == (6, 3, 3) and g["object"].tolist() == [0, 0, 1, 1, 2, 2]
    assert g["success"].tolist() == [1.0, 0.0] * 3 and g["safe"].dtype == torch.float32 and g["disturbance"].tolist() == [0.0, 0.5] * 3
    assert torch.equal(g["mask"][2], labels == 1)
    with pytest.raises(KeyError, match="c000000005"):
        grasps_view({})(next(read_shard(record_sets["grasps"][0])))


def test_scenes_view(record_sets):
    (batch,) = list(DataLoader(ShardIterable(record_sets["clutters"], view=scenes_view()), batch_size=1, collate_fn=collate))
    assert batch["points"].shape == (1, 30, 3) and batch["labels"].dtype == torch.int32
    assert batch["adjacency"].dtype == torch.bool and torch.equal(batch["adjacency"][0], torch.eye(3, dtype=torch.bool))
    assert batch["n"].tolist() == [3] and batch["key"] == ["c000000005"]


def test_collate_names_mismatched_shapes():
    with pytest.raises(ValueError, match="field 'points' has shapes"):
        collate([{"points": torch.zeros(3, 3)}, {"points": torch.zeros(4, 3)}])
    with pytest.raises(ValueError, match="empty batch"):
        collate([])
    out = collate([{"a": np.zeros(2), "b": 1.5, "c": "x"}, {"a": np.ones(2), "b": 2.5, "c": "y"}])
    assert out["a"].shape == (2, 2) and out["b"].tolist() == [1.5, 2.5] and out["c"] == ["x", "y"]


def test_dataset_pickles_for_spawned_workers(shard_sets):
    ds = ShardIterable(shard_sets[3][0], view=directions_view(scenes={"c0": {}}), seed=2)
    copy = pickle.loads(pickle.dumps(ds))
    assert copy.rank_world() == (0, 1) and copy.seed == 2 and copy.view.scenes == {"c0": {}}


def test_worker_batches_match_in_process_batches(shard_sets):
    paths = shard_sets[7][0]
    ds = ShardIterable(paths, view=pairs_view(adjacent_only=False), shuffle=False)
    by_key = {}
    for batch in DataLoader(ds, batch_size=8, num_workers=2, collate_fn=collate):  # batches cross the worker pipe pickled
        assert isinstance(batch, dict) and batch["pts_i"].shape[1:] == (R, 3)
        for n, key in enumerate(batch["key"]):
            by_key[key] = (batch["pts_i"][n], batch["moved"][n])
    for s in (s for p in paths for s in read_shard(p)):
        pts, moved = by_key.pop(s["__key__"])
        assert torch.equal(pts, torch.from_numpy(s["pts_i.npy"])) and moved.item() == float(s["json"]["moved"])
    assert not by_key
    batch = collate([pairs_view(adjacent_only=False)(s) for s in read_shard(paths[0])])
    copy = pickle.loads(pickle.dumps(batch))
    assert list(copy) == list(batch) and copy["key"] == batch["key"]
    assert all(torch.equal(copy[k], batch[k]) and copy[k].dtype == batch[k].dtype for k in batch if k != "key")
    copy["pts_i"] += 1  # rebuilt tensors are writable


# --- ShardBatches (batched fast path) ----------------------------------------------------------


PAIR_FIELDS = ("pts_i", "pts_j", "direction", "moved")


def batch_rows(batches) -> dict[str, dict[str, torch.Tensor]]:
    """key -> {field: row} over batches (every key once)."""
    rows = {}
    for b in batches:
        assert set(b) == {*PAIR_FIELDS, "key"} and all(len(b[f]) == len(b["key"]) for f in PAIR_FIELDS)
        for i, key in enumerate(b["key"]):
            assert key not in rows, key
            rows[key] = {f: b[f][i] for f in PAIR_FIELDS}
    return rows


def batch_keys(ds, num_workers: int) -> list[str]:
    return [k for b in DataLoader(ds, batch_size=None, num_workers=num_workers) for k in b["key"]]


@pytest.mark.parametrize("n_shards", [1, 3, 7])
@pytest.mark.parametrize("num_workers", [0, 2])
@pytest.mark.parametrize("world_size", [1, 2, 3])
def test_shard_batches_epoch_is_exact_cover(shard_sets, n_shards, num_workers, world_size):
    paths, counts, keys = shard_sets[n_shards]
    adjacent = {k for p in paths for s in read_shard(p) if s["json"]["adjacent"] for k in [s["__key__"]]}
    for adjacent_only, expected in ((False, keys), (True, adjacent)):
        got = []
        for rank in range(world_size):
            ds = pairs_batches(paths, batch_size=4, adjacent_only=adjacent_only, seed=3, rank=rank, world_size=world_size, samples=counts)
            ds.set_epoch(1)
            got += batch_keys(ds, num_workers)
        assert len(got) == len(expected) and sorted(got) == sorted(expected), (adjacent_only, ds.num_samples())


def test_shard_batches_equal_shard_iterable_with_pairs_view(shard_sets):
    for n_shards, adjacent_only in ((7, True), (3, False)):  # shards of 10 (fewer samples than a batch) and 17
        paths = shard_sets[n_shards][0]
        ref = batch_rows(DataLoader(ShardIterable(paths, view=pairs_view(adjacent_only), seed=1), batch_size=6, collate_fn=collate))
        for io_ in ("read", "mmap"):
            batches = list(pairs_batches(paths, batch_size=16, adjacent_only=adjacent_only, seed=5, io=io_))
            assert all(len(b["key"]) == 16 for b in batches[:-1]) and 0 < len(batches[-1]["key"]) <= 16
            b0 = batches[0]
            assert b0["pts_i"].dtype == torch.float32 and b0["pts_i"].shape == (16, R, 3) and b0["direction"].shape == (16, 3)
            assert b0["moved"].dtype == torch.float32 and b0["moved"].shape == (16,)
            got = batch_rows(batches)
            assert got.keys() == ref.keys()
            for key, row in ref.items():
                for f in PAIR_FIELDS:
                    assert torch.equal(got[key][f], row[f]) and got[key][f].dtype == row[f].dtype, (key, f)
    # without shuffle: ShardIterable's order, in full batches across shard boundaries
    plain = pairs_batches(paths, batch_size=7, shuffle=False)
    assert batch_keys(plain, 0) == loader_keys(ShardIterable(paths, view=pairs_view(), shuffle=False), 0)
    assert [len(b["key"]) for b in plain][:-1] == [7] * (len(batch_keys(plain, 0)) // 7 - (len(batch_keys(plain, 0)) % 7 == 0))


def test_shard_batches_drop_last_and_worker_batches(shard_sets):
    paths, _, keys = shard_sets[3]
    sizes = [len(b["key"]) for b in DataLoader(pairs_batches(paths, batch_size=8, adjacent_only=False, drop_last=True),
                                                 batch_size=None, num_workers=2)]
    assert set(sizes) == {8} and len(keys) - 2 * 8 < sum(sizes) <= len(keys)  # each worker drops less than a batch
    (batch,) = list(pairs_batches(shard_sets[1][0], batch_size=64, adjacent_only=False, shuffle=False))
    copy = pickle.loads(pickle.dumps(batch))  # what a worker sends
    assert copy["key"] == batch["key"] and all(torch.equal(copy[f], batch[f]) for f in PAIR_FIELDS)


@pytest.mark.parametrize("num_workers", [0, 2])
def test_shard_batches_order_is_seeded_per_epoch(shard_sets, num_workers):
    paths, _, keys = shard_sets[7]

    def run(ds):
        return [(b["key"], b["pts_i"]) for b in DataLoader(ds, batch_size=None, num_workers=num_workers)]

    ds = pairs_batches(paths, batch_size=5, adjacent_only=False, seed=11)
    first, again = run(ds), run(ds)
    assert [k for k, _ in first] == [k for k, _ in again] and all(torch.equal(a, b) for (_, a), (_, b) in zip(first, again))
    order = [k for ks, _ in first for k in ks]
    assert sorted(order) == sorted(keys) and order != keys
    ds.set_epoch(1)
    other = [k for ks, _ in run(ds) for k in ks]
    assert sorted(other) == sorted(order) and other != order
    ds.set_epoch(0)
    assert [k for ks, _ in run(ds) for k in ks] == order
    assert [k for ks, _ in run(pairs_batches(paths, batch_size=5, adjacent_only=False, seed=12)) for k in ks] != order


def _raw_pairs(key: str, pts_i: bytes, moved) -> dict[str, bytes]:
    return {"direction.npy": _npy(np.ones(3, np.float32)), "json": json.dumps({"moved": moved, "adjacent": True}).encode(),
            "pts_i.npy": pts_i, "pts_j.npy": _npy(np.zeros((R, 3), np.float32))}


def _npy_v2(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, a, version=(2, 0))
    return buf.getvalue()


def test_shard_batches_heterogeneous_npy_headers_fall_back(tmp_path):
    rng = np.random.default_rng(4)
    arrays = [rng.random((R, 3), dtype=np.float32) for _ in range(9)]
    payloads = [_npy(a) for a in arrays]
    payloads[2] = _npy_v2(arrays[2])  # same array, another header (format 2.0)
    payloads[5] = _npy(np.asfortranarray(arrays[5]))  # Fortran order: decoded one by one
    payloads[7] = _npy(arrays[7].astype(np.float64))  # another dtype: promoted in the batch, like torch.stack
    w = ShardSetWriter(tmp_path, "dynamics", "train", 100)
    for i, p in enumerate(payloads):
        w.write_raw(f"c{i:09d}_o00_o01_d00", _raw_pairs(f"c{i:09d}", p, i % 2 == 1))
    paths = [tmp_path / s.file for s in w.close()]
    (batch,) = list(pairs_batches(paths, batch_size=64, shuffle=False))
    assert batch["key"] == [f"c{i:09d}_o00_o01_d00" for i in range(9)]
    assert batch["pts_i"].dtype == torch.float64
    for i, a in enumerate(arrays):
        assert np.array_equal(batch["pts_i"][i].numpy(), a.astype(np.float64)), i
    assert batch["moved"].tolist() == [float(i % 2) for i in range(9)]
    # a different shape cannot share a batch: the error names the field
    (tmp_path / "bad").mkdir()
    w = ShardSetWriter(tmp_path / "bad", "dynamics", "train", 100)
    for i in range(3):
        w.write_raw(f"c{i:09d}_o00_o01_d00", _raw_pairs("", _npy(np.zeros((R + i % 2, 3), np.float32)), False))
    bad = [tmp_path / "bad" / s.file for s in w.close()]
    with pytest.raises(ValueError, match="field 'pts_i' has shapes"):
        list(pairs_batches(bad, batch_size=4, shuffle=False))
    assert [len(b["key"]) for b in pairs_batches(bad, batch_size=1, shuffle=False)] == [1, 1, 1]


def test_shard_batches_truncated_or_incomplete_shard_is_named(shard_sets, tmp_path):
    from clutterbench.datasets.torchdata import _index_tar

    path = shard_sets[3][0][0]
    data = path.read_bytes()
    index = _index_tar(np.fromfile(path, np.uint8), path)
    member_end = -(-int((index.start[4] + index.size[4]).max()) // 512) * 512  # right after the 5th sample
    for cut_at, says in ((len(data) // 2 + 100, "ends inside a tar (member|header)"), (member_end + 300, "ends inside a tar header"),
                         (member_end, "ends at byte .* without an end-of-archive block")):
        cut = tmp_path / "cut.tar"
        cut.write_bytes(data[:cut_at])
        for io_ in ("read", "mmap"):
            with pytest.raises(ValueError, match=rf"shard .*cut\.tar {says}"):
                list(pairs_batches([cut], io=io_))
    (tmp_path / "empty.tar").write_bytes(b"")
    for io_ in ("read", "mmap"):
        with pytest.raises(ValueError, match=r"shard .*empty\.tar ends at byte 0 without an end-of-archive block"):
            list(pairs_batches([tmp_path / "empty.tar"], io=io_))
    w = ShardSetWriter(tmp_path, "dynamics", "train", 100)
    w.write_raw("c000000000_o00_o01_d00", {"json": b'{"moved":true}', "pts_i.npy": _npy(np.zeros((R, 3), np.float32))})
    (path,) = [tmp_path / s.file for s in w.close()]
    with pytest.raises(ValueError, match=rf"shard .*{path.name} has no 'pts_j.npy' members"):
        list(pairs_batches([path], adjacent_only=False))
    with pytest.raises(ValueError, match="has no json field 'speed'"):
        list(ShardBatches([path], fields=["pts_i.npy"], json_fields={"speed": torch.float32}))


def test_shard_batches_json_scan_matches_json(tmp_path):
    from clutterbench.datasets.torchdata import _index_tar, _scan_json

    scannable = [  # compact writer JSON: the vectorised scan reads these (nesting, arrays, braces in strings, null, numbers)
        {"moved": True, "adjacent": False, "x": {"moved": False, "adjacent": True}}, {"adjacent": True, "moved": 0, "note": "{b}[c]"},
        {"moved": 2.5e-3, "k": [1, {"adjacent": False}, "moved"], "note": "moved"}, {"moved": None, "adjacent": 1},
        {"note": "no adjacent key", "moved": -7}, {"moved": 1e300, "adjacent": True, "deep": [[{"moved": 3}]]}]
    fallback = [  # json.loads reads these: a colon in a string, escapes
        {"moved": 1, "adjacent": True, "note": "a:b"}, {"moved": 0.5, "note": 'say "moved":2'}, {"moved": 4, "adjacent": False, "s": "\u00e9"}]
    for n, metas in enumerate((scannable, fallback)):
        (tmp_path / str(n)).mkdir()
        w = ShardSetWriter(tmp_path / str(n), "t", "train", 100)
        for i, m in enumerate(metas):
            w.write(f"k{i}", {"a.npy": np.full(2, i, np.int16), "json": m})
        paths = [w.dir / s.file for s in w.close()]
        index = _index_tar(np.fromfile(paths[0], np.uint8), paths[0])
        col = index.fields.index("json")
        scan = _scan_json(np.fromfile(paths[0], np.uint8), index.start[:, col], index.size[:, col], ["moved", "adjacent"])
        assert (scan is not None) == (n == 0)
        for flt in (None, {"adjacent": True}, lambda m: m["moved"] is not None and m["moved"] > 0):
            ds = ShardBatches(paths, fields=["a.npy"], json_fields={"moved": torch.float64}, filter=flt, batch_size=64, shuffle=False)
            kept = [i for i, m in enumerate(metas) if flt is None or (flt(m) if callable(flt) else m.get("adjacent", True) == True)]
            (b,) = list(ds)
            assert b["key"] == [f"k{i}" for i in kept] and b["a"].tolist() == [[i, i] for i in kept]
            want = [np.nan if metas[i]["moved"] is None else float(metas[i]["moved"]) for i in kept]
            np.testing.assert_array_equal(b["moved"].numpy(), np.array(want))
    # JSON with spaces (another writer) takes json.loads: same values
    (tmp_path / "spaced").mkdir()
    w = ShardSetWriter(tmp_path / "spaced", "t", "train", 100)
    for i, m in enumerate(scannable[:5]):
        w.write_raw(f"k{i}", {"a.npy": _npy(np.zeros(1, np.uint8)), "json": json.dumps(m).encode()})
    (b,) = list(ShardBatches([w.dir / s.file for s in w.close()], fields={"z": "a.npy"}, json_fields=["moved"],
                             filter={"adjacent": True}, shuffle=False))
    assert b["key"] == ["k1", "k2", "k3", "k4"] and b["moved"].dtype == torch.float32 and b["z"].shape == (4, 1)
    np.testing.assert_array_equal(b["moved"].numpy(), np.array([0, 2.5e-3, np.nan, -7], np.float32))


def test_vectorised_index_matches_sequential_walk(shard_sets, record_sets, tmp_path):
    from clutterbench.datasets.torchdata import _index_sequential, _index_vectorised

    paths = [*shard_sets[3][0], *shard_sets[7][0], *(p for ps in record_sets.values() for p in ps)]
    for fmt in (tarfile.USTAR_FORMAT, tarfile.GNU_FORMAT, tarfile.PAX_FORMAT):  # other writers: vectorised or sequential, same result
        path = tmp_path / f"f{fmt}.tar"
        with tarfile.open(path, "w", format=fmt) as tar:
            for name, data in [("a.x.bin", b"1"), ("a.json", b"{}"), ("sub/b.x.bin", b"22"), ("noext", b""), ("c.x.bin", b"333")]:
                info = tarfile.TarInfo(name)
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
        paths.append(path)
    w = ShardSetWriter(tmp_path, "uneven", "train", 100)  # one sample's json spans two blocks: no fixed stride, the scan finds the headers
    for i in range(5):
        w.write(f"k{i}", {"a.npy": np.zeros(3), "json": {"note": "x" * (600 if i == 2 else 5)}})
    paths += [tmp_path / s.file for s in w.close()]
    vectorised = 0
    for p in paths:
        buf = np.fromfile(p, np.uint8)
        seq = _index_sequential(buf, p)
        assert seq.keys == [s["__key__"] for s in read_shard(p)]
        vec = _index_vectorised(buf)
        if vec is None:
            continue
        vectorised += 1
        order = [vec.fields.index(f) for f in seq.fields]
        assert vec.keys == seq.keys and sorted(vec.fields) == seq.fields
        assert np.array_equal(vec.start[:, order], seq.start) and np.array_equal(vec.size[:, order], seq.size)
    assert vectorised >= len(paths) - 3  # every ShardSetWriter shard takes the vectorised path


def test_shard_batches_bad_arguments(shard_sets):
    paths = shard_sets[3][0]
    with pytest.raises(ValueError, match="batch_size 0"):
        ShardBatches(paths, fields=["pts_i.npy"], batch_size=0)
    with pytest.raises(ValueError, match="shuffle_shards_in_memory 0"):
        ShardBatches(paths, fields=["pts_i.npy"], shuffle_shards_in_memory=0)
    with pytest.raises(ValueError, match="io 'aio'"):
        ShardBatches(paths, fields=["pts_i.npy"], io="aio")
    with pytest.raises(ValueError, match="repeat"):
        ShardBatches(paths, fields=["pts_i.npy"], json_fields=["pts_i"])
    with pytest.raises(TypeError, match="one string"):
        ShardBatches(paths, fields="pts_i.npy")
    with pytest.raises(ValueError, match=r"rank 3 must be in \[0, world_size 2\)"):
        pairs_batches(paths, rank=3, world_size=2)
    with pytest.raises(ValueError, match="empty"):
        pairs_batches([])
