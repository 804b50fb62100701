"""Shared tiny fixtures: a store with one small dataset of every kind, made on the spot (no network)."""

from __future__ import annotations

import pytest

TINY = dict(scenario="demo", train_clutters=2, test_clutters=1, seed=3, directions=3, num_points=1024, particles=64, shard_size=50, grasps=2)
TINY_VERSION = "0.1.0"


@pytest.fixture(scope="session")
def tiny_cfg():
    from clutterbench.datagen.pipeline import GenConfig

    return GenConfig(**TINY)


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory, tiny_cfg):
    from clutterbench.datagen.pipeline import generate_all

    store = tmp_path_factory.mktemp("store")
    generate_all(tiny_cfg, TINY_VERSION, store, progress=False)
    return store


@pytest.fixture(scope="session")
def tiny(tiny_store):
    """kind -> opened Dataset (demo-clutters@0.1.0, demo-directions, demo-dynamics, demo-grasps)."""
    from clutterbench.datasets.registry import open_dataset

    return {k: open_dataset(f"demo-{k}@{TINY_VERSION}", store=tiny_store) for k in ("clutters", "directions", "dynamics", "grasps")}


@pytest.fixture(autouse=True)
def _empty_registry(tmp_path_factory, monkeypatch):
    """Tests make their own datasets (often named demo-*@0.1.0 with tiny configs): keep the repository's
    committed registry out of their way unless a test asks for it (see `real_registry`)."""
    monkeypatch.setenv("CLUTTERBENCH_REGISTRY", str(tmp_path_factory.mktemp("registry")))


@pytest.fixture
def real_registry(monkeypatch):
    monkeypatch.delenv("CLUTTERBENCH_REGISTRY", raising=False)
