"""Shards verify, corruption is caught, the same config and seed give the same bytes."""

import dataclasses
import shutil

import numpy as np
import pytest

from clutterbench.datagen.pipeline import generate_all, generate_stage
from clutterbench.datasets.loaders import load_pairs
from clutterbench.datasets.manifest import DatasetError, load_manifest, verify
from clutterbench.datasets.registry import open_dataset
from clutterbench.datasets.reader import iter_raw, read_samples
from clutterbench.datasets.shards import ShardSetWriter, encode_tar

STREAMS = {"clutters": {"clutters"}, "directions": {"directions", "graphs"}, "dynamics": {"particles", "dynamics"}, "grasps": {"grasps"}}


@pytest.mark.parametrize("kind", sorted(STREAMS))
def test_manifest_lists_every_shard_and_verifies(tiny, kind):
    ds = tiny[kind]
    m = ds.manifest
    assert m["name"] == f"demo-{kind}" and m["version"] == "0.1.0" and m["kind"] == kind
    assert verify(ds.dir) == []
    assert {s["stream"] for s in m["shards"]} == STREAMS[kind]
    assert {s["split"] for s in m["shards"]} == {"train", "test"}
    files = sorted(p.name for p in ds.dir.iterdir() if p.name != "datasheet.md")
    assert files == sorted([s["file"] for s in m["shards"]] + ["manifest.json"])
    for s in m["shards"]:
        assert sum(1 for _ in read_samples([ds.dir / s["file"]])) == s["samples"]
    assert m["thresholds"]["translation"] == 0.01 and m["sapien_version"] == "3.0.3"


def test_splits_come_from_disjoint_seed_ranges(tiny):
    sp = tiny["clutters"].manifest["splits"]
    (a0, a1), (b0, b1) = sp["train"]["seed_range"], sp["test"]["seed_range"]
    assert a1 <= b0 or b1 <= a0
    for split in ("train", "test"):
        seeds = [c["json"]["seed"] for c in read_samples(tiny["clutters"].shards("clutters", split))]
        lo, hi = sp[split]["seed_range"]
        assert all(lo <= s < hi for s in seeds) and len(seeds) == sp[split]["clutters"]


@pytest.mark.parametrize("where", [0.0, 0.1, 0.5, 0.99, 1.0])
def test_flipped_byte_fails_verification(tiny_store, tmp_path, where):
    shutil.copytree(tiny_store, tmp_path / "store")
    copy = tmp_path / "store" / "demo-dynamics" / "0.1.0"
    shard = load_manifest(copy)["shards"][0]
    p = copy / shard["file"]
    data = bytearray(p.read_bytes())
    pos = min(len(data) - 1, int(len(data) * where))
    data[pos] ^= 0x01
    p.write_bytes(bytes(data))
    problems = verify(copy)
    assert len(problems) == 1 and shard["file"] in problems[0] and "sha256" in problems[0]
    with pytest.raises(DatasetError, match="failed verification"):
        load_pairs(copy, "train")


def test_truncated_and_missing_shards_fail(tiny, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(tiny["dynamics"].dir, copy)
    shards = load_manifest(copy)["shards"]
    p = copy / shards[0]["file"]
    p.write_bytes(p.read_bytes()[:-512])
    (copy / shards[1]["file"]).unlink()
    problems = verify(copy)
    assert any("bytes" in x and shards[0]["file"] in x for x in problems)
    assert any("missing" in x and shards[1]["file"] in x for x in problems)


def test_same_seed_same_bytes_and_workers_do_not_matter(tiny, tmp_path, tiny_cfg):
    again = generate_all(tiny_cfg, "0.1.0", tmp_path, workers=2, progress=False)
    for kind, ds in tiny.items():
        for s in ds.manifest["shards"]:
            assert (again[kind].dir / s["file"]).read_bytes() == (ds.dir / s["file"]).read_bytes(), s["file"]
        assert (again[kind].dir / "manifest.json").read_bytes() == (ds.dir / "manifest.json").read_bytes()


def test_other_seed_other_bytes(tiny, tmp_path, tiny_cfg):
    cfg = dataclasses.replace(tiny_cfg, seed=tiny_cfg.seed + 1, test_clutters=0, train_clutters=1)
    ds = generate_stage("clutters", cfg, "0.1.0", tmp_path, progress=False)
    assert (ds.dir / "clutters-train-000000.tar").read_bytes() != (tiny["clutters"].dir / "clutters-train-000000.tar").read_bytes()


def test_refuses_a_different_config_at_the_same_version(tiny, tiny_store, tiny_cfg):
    d = tiny["clutters"].dir
    before = {p.name: p.stat().st_mtime_ns for p in d.iterdir()}
    with pytest.raises(ValueError, match="already exists .* different config.*bump --version"):
        generate_stage("clutters", dataclasses.replace(tiny_cfg, seed=99), "0.1.0", tiny_store, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in d.iterdir()} == before
    # the identical config is recognised and nothing is rewritten
    generate_stage("clutters", tiny_cfg, "0.1.0", tiny_store, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in d.iterdir()} == before


def test_refuses_non_dataset_directory(tmp_path, tiny_cfg):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty"):
        generate_stage("clutters", tiny_cfg, "0.1.0", out=out, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_writer_rejects_dotted_keys_and_leaves_no_partial_named_shard(tmp_path):
    w = ShardSetWriter(tmp_path, "dynamics", "train", maxcount=2)
    with pytest.raises(ValueError, match="no dots"):
        w.write("a.b", {"x.npy": np.zeros(3)})
    assert not list(tmp_path.glob("*.tar")), "an unfinished shard never carries its final name"
    w.write("a", {"x.npy": np.zeros(3)})
    assert not list(tmp_path.glob("*.tar"))
    shards = w.close()
    assert [s.file for s in shards] == ["dynamics-train-000000.tar"] and shards[0].samples == 1


def test_raw_round_trip_is_byte_identical(tmp_path):
    samples = [(f"k{i}", {"a.npy": np.arange(i + 1), "json": {"i": i}}) for i in range(5)]
    w = ShardSetWriter(tmp_path, "x", "train", maxcount=10)
    for k, f in samples:
        w.write(k, f)
    direct = (tmp_path / w.close()[0].file).read_bytes()
    w2 = ShardSetWriter(tmp_path / "b", "x", "train", maxcount=10) if (tmp_path / "b").mkdir() is None else None
    for k, fields in iter_raw(encode_tar(samples)):
        w2.write_raw(k, fields)
    assert (tmp_path / "b" / w2.close()[0].file).read_bytes() == direct


def test_pairs_loader(tiny, tiny_cfg):
    pairs = load_pairs(tiny["dynamics"], "train")
    n = len(pairs["moved"])
    assert n > 0
    assert pairs["pts_i"].shape == (n, tiny_cfg.particles, 3) and pairs["direction"].shape == (n, 3)
    assert set(np.unique(pairs["moved"])) <= {0.0, 1.0}
    assert np.allclose(np.linalg.norm(pairs["direction"], axis=1), 1.0, atol=1e-5)
    with pytest.raises(DatasetError, match="holds clutters records, expected a dynamics dataset"):
        load_pairs(tiny["clutters"])


def test_first_n_clutters_of_a_parent(tiny, tmp_path, tiny_cfg):
    """--first N derives from a prefix of the parent's clutters; the dynamics stage follows its
    directions parent's prefix; ``first`` is recorded only when set."""
    import shutil

    store = tmp_path / "store"
    shutil.copytree(tiny["clutters"].dir, store / "demo-clutters" / "0.1.0")
    clutters = open_dataset("demo-clutters@0.1.0", store=store)
    cfg = dataclasses.replace(tiny_cfg, first=1)
    d = generate_stage("directions", cfg, "0.2.0", store, {"clutters": clutters}, progress=False)
    assert d.manifest["generator"]["first"] == 1 and {s["clutters"] for s in d.manifest["splits"].values()} == {1}
    dyn = generate_stage("dynamics", tiny_cfg, "0.2.0", store, {"clutters": clutters, "directions": d}, progress=False)
    assert "first" not in dyn.manifest["generator"] and dyn.manifest["splits"]["train"]["clutters"] == 1
    keys = {s["__key__"].split("_")[0] for s in read_samples(dyn.shards("dynamics", "train"))}
    full = {s["__key__"].split("_")[0] for s in read_samples(tiny["dynamics"].shards("dynamics", "train"))}
    assert len(keys) == 1 and keys < full
    assert "first" not in tiny["directions"].manifest["generator"]
    # it regenerates from its manifest as it was made: ``first`` is its own, not its parent's
    from clutterbench.datagen.pipeline import compare_manifests, regenerate

    again = regenerate("demo-dynamics@0.2.0", dyn.manifest, store, out=tmp_path / "again", progress=False)
    assert compare_manifests(again.manifest, dyn.manifest) == []
    from clutterbench.datasets.loaders import load_clutters, load_episodes

    eps = load_episodes(d, "train")  # the evaluator's episodes: the prefix the directions cover
    assert [e["__key__"] for e in eps] == [load_clutters(clutters, "train")[0]["__key__"]] and "graph" in eps[0]


def test_one_split_of_a_parent(tiny, tmp_path, tiny_cfg):
    """--split test derives an evaluation release from the parent's test clutters only; dynamics
    follows the split its directions parent covers; ``split`` is recorded only when set."""
    import shutil

    store = tmp_path / "store"
    shutil.copytree(tiny["clutters"].dir, store / "demo-clutters" / "0.1.0")
    clutters = open_dataset("demo-clutters@0.1.0", store=store)
    assert set(clutters.manifest["splits"]) == {"train", "test"}
    d = generate_stage("directions", dataclasses.replace(tiny_cfg, split="test"), "0.2.0", store, {"clutters": clutters},
                       progress=False)
    assert d.manifest["generator"]["split"] == "test" and set(d.manifest["splits"]) == {"test"}
    assert {s["split"] for s in d.manifest["shards"]} == {"test"}
    same = [s for s in tiny["directions"].manifest["shards"] if s["split"] == "test"]
    assert sorted(s["sha256"] for s in d.manifest["shards"]) == sorted(s["sha256"] for s in same)
    dyn = generate_stage("dynamics", tiny_cfg, "0.2.0", store, {"clutters": clutters, "directions": d}, progress=False)
    assert "split" not in dyn.manifest["generator"] and set(dyn.manifest["splits"]) == {"test"}
    assert "split" not in tiny["directions"].manifest["generator"]
    with pytest.raises(ValueError, match="split must be one of train, test .*got 'val'"):
        dataclasses.replace(tiny_cfg, split="val").validate()
