"""Dynamics format 2 (particles once per object per clutter) holds the same pairs as format 1 in far
fewer bytes; format 1 datasets are still read and regenerate as they were; unknown formats are refused."""

import dataclasses
import json

import numpy as np
import pytest

from clutterbench.datagen.pipeline import GenConfig, generate_stage
from clutterbench.datasets.loaders import load_pairs
from clutterbench.datasets.manifest import DatasetError, load_manifest
from clutterbench.datasets.reader import read_samples
from clutterbench.datasets.registry import open_dataset


@pytest.fixture(scope="module")
def both_formats(tiny, tmp_path_factory):
    """The tiny dynamics dataset (format 2, the default) and the same pairs made in format 1, at 256 particles."""
    out = tmp_path_factory.mktemp("formats")
    parents = {"clutters": tiny["clutters"], "directions": tiny["directions"]}
    cfg = GenConfig(particles=256)
    made = {f: generate_stage("dynamics", dataclasses.replace(cfg, dynamics_format=f), "0.1.0", parents=parents,
                              out=out / f"format{f}", progress=False) for f in (1, 2)}
    return made


def test_format_2_gives_the_same_arrays_as_format_1(both_formats):
    for split in ("train", "test"):
        for adjacent_only in (True, False):
            a = load_pairs(both_formats[1], split, adjacent_only=adjacent_only)
            b = load_pairs(both_formats[2], split, adjacent_only=adjacent_only)
            assert list(a["keys"]) == list(b["keys"]) and len(a["keys"]) > 0
            for k in ("pts_i", "pts_j", "direction", "moved"):
                assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), (split, k)


def test_format_2_is_several_times_smaller(both_formats):
    # 4x on these 3-direction sweeps (few pairs per object, so the particles weigh more); the 17-direction
    # releases give 7x (README.md, "Datasets")
    size = {f: sum(s["bytes"] for s in ds.manifest["shards"]) for f, ds in both_formats.items()}
    assert size[1] >= 4 * size[2], size
    pairs = sum(s["samples"] for s in both_formats[2].manifest["shards"] if s["stream"] == "dynamics")
    pair_bytes = sum(s["bytes"] for s in both_formats[2].manifest["shards"] if s["stream"] == "dynamics") / pairs
    assert pair_bytes <= 2560, pair_bytes  # one JSON member per pair: its tar headers, one data block, end-of-shard padding


def test_format_2_records_its_layout_and_streams(both_formats):
    m1, m2 = both_formats[1].manifest, both_formats[2].manifest
    assert m2["format_version"] == "2.0.0" and m2["generator"]["dynamics_format"] == 2
    assert m1["format_version"] == "1.0.0" and "dynamics_format" not in m1["generator"]  # as every 0.x manifest
    assert {s["stream"] for s in m2["shards"]} == {"particles", "dynamics"}
    assert {s["stream"] for s in m1["shards"]} == {"dynamics"}
    parts = list(read_samples(both_formats[2].shards("particles", "train")))
    assert all(p["particles.npy"].shape == (256, 3) and p["__key__"] == f"{p['__key__'][:10]}_o{p['json']['object']:02d}"
               for p in parts)
    # a format 1 manifest names the config that rebuilds it
    assert GenConfig.from_manifests(m1).dynamics_format == 1 and GenConfig.from_manifests(m2).dynamics_format == 2


def test_a_pair_without_its_particles_is_refused(both_formats, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(both_formats[2].dir, copy)
    m = load_manifest(copy)
    m["shards"] = [s for s in m["shards"] if not (s["stream"] == "particles" and s["split"] == "train")]
    (copy / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=r"refers to particles c\d+_o\d\d .*regenerate the dataset"):
        load_pairs(open_dataset(copy, check_lineage=False), "train", check=False)


@pytest.mark.parametrize("fmt,kind", [("3.0.0", "dynamics"), ("2.0.0", "clutters"), ("0.9", "dynamics")])
def test_unknown_formats_are_refused_with_the_regenerate_message(both_formats, tmp_path, fmt, kind):
    m = dict(both_formats[2].manifest, format_version=fmt, kind=kind)
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=rf"format version '{fmt}' for a {kind} dataset.*regenerate the dataset"):
        load_manifest(tmp_path)


def test_bad_dynamics_format_is_one_sentence():
    with pytest.raises(ValueError, match="dynamics-format must be one of 1, 2, got 3"):
        GenConfig(dynamics_format=3).validate()
