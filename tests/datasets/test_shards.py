"""Shards verify, corruption is caught, the same config and seed give the same bytes."""

import shutil

import numpy as np
import pytest

from clutterbench.datagen.pipeline import generate_dataset
from clutterbench.datasets.loaders import load_pairs
from clutterbench.datasets.manifest import DatasetError, load_manifest, verify
from clutterbench.datasets.shards import ShardSetWriter, read_samples


def test_manifest_lists_every_shard_and_verifies(tiny_dataset):
    m = load_manifest(tiny_dataset)
    assert verify(tiny_dataset) == []
    kinds = {(s["kind"], s["split"]) for s in m["shards"]}
    assert {("clutters", "train"), ("directions", "train"), ("dynamics", "train"), ("clutters", "test")} <= kinds
    files = sorted(p.name for p in tiny_dataset.iterdir() if p.name != "datasheet.md")
    assert files == sorted([s["file"] for s in m["shards"]] + ["manifest.json"])
    for s in m["shards"]:
        n = sum(1 for _ in read_samples([tiny_dataset / s["file"]]))
        assert n == s["samples"]
    assert m["thresholds"]["translation"] == 0.01


@pytest.mark.parametrize("where", [0.1, 0.5, 0.99])
def test_flipped_byte_fails_verification(tiny_dataset, tmp_path, where):
    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy)
    shard = load_manifest(copy)["shards"][0]
    p = copy / shard["file"]
    data = bytearray(p.read_bytes())
    pos = int(len(data) * where)
    data[pos] ^= 0x01
    p.write_bytes(bytes(data))
    problems = verify(copy)
    assert len(problems) == 1 and shard["file"] in problems[0] and "sha256" in problems[0]
    with pytest.raises(DatasetError, match="failed verification"):
        load_pairs(copy, "train")


def test_truncated_and_missing_shards_fail(tiny_dataset, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy)
    shards = load_manifest(copy)["shards"]
    p = copy / shards[0]["file"]
    p.write_bytes(p.read_bytes()[:-512])
    (copy / shards[1]["file"]).unlink()
    problems = verify(copy)
    assert any("bytes" in x and shards[0]["file"] in x for x in problems)
    assert any("missing" in x and shards[1]["file"] in x for x in problems)


def test_same_seed_same_bytes_and_workers_do_not_matter(tiny_dataset, tmp_path, tiny_cfg):
    again = tmp_path / "again"
    generate_dataset(again, tiny_cfg, workers=2, progress=False)
    for s in load_manifest(tiny_dataset)["shards"]:
        assert (again / s["file"]).read_bytes() == (tiny_dataset / s["file"]).read_bytes(), s["file"]
    assert (again / "manifest.json").read_bytes() == (tiny_dataset / "manifest.json").read_bytes()


def test_other_seed_other_bytes(tiny_dataset, tmp_path, tiny_cfg):
    import dataclasses

    other = tmp_path / "other"
    cfg = dataclasses.replace(tiny_cfg, seed=tiny_cfg.seed + 1, test_clutters=0, train_clutters=1)
    m = generate_dataset(other, cfg, progress=False)
    a = (tiny_dataset / "clutters-train-000000.tar").read_bytes()
    assert (other / m["shards"][0]["file"]).read_bytes() != a


def test_refuses_directory_holding_a_different_dataset(tiny_dataset, tiny_cfg):
    import dataclasses

    before = {p.name: p.stat().st_mtime_ns for p in tiny_dataset.iterdir()}
    with pytest.raises(ValueError, match="already holds a different dataset"):
        generate_dataset(tiny_dataset, dataclasses.replace(tiny_cfg, seed=99), progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in tiny_dataset.iterdir()} == before
    # the identical config is recognised and nothing is rewritten
    generate_dataset(tiny_dataset, tiny_cfg, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in tiny_dataset.iterdir()} == before


def test_refuses_non_dataset_directory(tmp_path, tiny_cfg):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty"):
        generate_dataset(tmp_path, tiny_cfg, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_writer_rejects_dotted_keys_and_leaves_no_partial_named_shard(tmp_path):
    w = ShardSetWriter(tmp_path, "dynamics", "train", maxcount=2)
    with pytest.raises(ValueError, match="no dots"):
        w.write("a.b", {"x.npy": np.zeros(3)})
    assert not list(tmp_path.glob("*.tar")), "an unfinished shard never carries its final name"
    w.write("a", {"x.npy": np.zeros(3)})
    assert not list(tmp_path.glob("*.tar"))
    shards = w.close()
    assert [s.file for s in shards] == ["dynamics-train-000000.tar"] and shards[0].samples == 1


def test_pairs_loader(tiny_dataset, tiny_cfg):
    pairs = load_pairs(tiny_dataset, "train")
    n = len(pairs["moved"])
    assert n > 0
    assert pairs["pts_i"].shape == (n, tiny_cfg.particles, 3) and pairs["direction"].shape == (n, 3)
    assert set(np.unique(pairs["moved"])) <= {0.0, 1.0}
    assert np.allclose(np.linalg.norm(pairs["direction"], axis=1), 1.0, atol=1e-5)
