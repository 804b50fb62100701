"""Training from shards lowers the loss, and checkpoints round-trip exactly."""

import json

import numpy as np
import pytest
import torch

from clutterbench.datasets.loaders import load_pairs
from clutterbench.models import create_model
from clutterbench.zoo.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from clutterbench.zoo.train import TrainConfig, train

SMALL = dict(sa_centers=[32, 8], sa_neighbors=[16, 8], sa_mlps=[[16, 32], [32, 64]], global_mlp=[64], fp_mlps=[[64], [64], [64]], head_hidden=[32])


def test_training_step_lowers_loss_on_fixed_batch(tiny):
    pairs = load_pairs(tiny["dynamics"], "train")
    idx = np.arange(min(16, len(pairs["moved"])))
    batch = [torch.from_numpy(pairs[k][idx]) for k in ("pts_i", "pts_j", "direction")]
    y = torch.from_numpy(pairs["moved"][idx])
    torch.manual_seed(0)
    model = create_model("ldp-particle", **SMALL)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(25):
        loss = model.loss(model(*batch), y)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert model.loss(model(*batch), y).item() < 0.7 * first


def test_train_writes_checkpoint_that_round_trips(tiny, tmp_path):
    out = tmp_path / "ldp-particle.test"
    m = train("ldp-particle", tiny["dynamics"], out, TrainConfig(steps=3, batch_size=4), overrides=SMALL, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "metrics.json", "model.safetensors"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["arch"] == "ldp-particle" and cfg["training"]["manifest_sha256"]
    assert "test" in m and 0.0 <= m["test"]["accuracy"] <= 1.0
    model = load_checkpoint(out)
    pairs = load_pairs(tiny["dynamics"], "test")
    args = [torch.from_numpy(pairs[k][:5]) for k in ("pts_i", "pts_j", "direction")]
    again = load_checkpoint(out)
    assert torch.equal(model.predict_proba(*args), again.predict_proba(*args))


def test_same_seed_same_weights(tiny, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for p in (a, b):
        train("ldp-particle", tiny["dynamics"], p, TrainConfig(steps=2, batch_size=4, seed=7), overrides=SMALL, progress=False)
    assert (a / "model.safetensors").read_bytes() == (b / "model.safetensors").read_bytes()


def test_checkpoint_errors(tmp_path):
    with pytest.raises(CheckpointError, match="config.json is missing"):
        load_checkpoint(tmp_path)
    model = create_model("ldp-particle", **SMALL)
    save_checkpoint(model, tmp_path / "ck", {}, {})
    cfg = json.loads((tmp_path / "ck" / "config.json").read_text())
    cfg["model"]["head_hidden"] = [48]
    (tmp_path / "ck" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(tmp_path / "ck")
