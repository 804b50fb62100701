"""Shared tiny fixtures: a dataset of a few small clutters made on the spot (no network)."""

from __future__ import annotations

import pytest

TINY = dict(scenario="demo", train_clutters=2, test_clutters=1, seed=3, directions=3, num_points=1024, particles=64, shard_size=50, grasps=2)


@pytest.fixture(scope="session")
def tiny_cfg():
    from clutterbench.datagen.pipeline import GenConfig

    return GenConfig(**TINY)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory, tiny_cfg):
    from clutterbench.datagen.pipeline import generate_dataset

    out = tmp_path_factory.mktemp("data") / "tiny"
    generate_dataset(out, tiny_cfg, progress=False)
    return out
