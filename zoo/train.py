"""Training a dynamics predictor from a dataset's shards into a checkpoint folder."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ..datasets.loaders import load_pairs
from ..datasets.registry import Dataset, open_dataset
from ..models import create_model
from .checkpoint import save_checkpoint


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """``steps`` Adam steps of ``batch_size`` pairs drawn by a seeded generator (learning rate
    ``lr``, cosine-annealed to 0 unless ``schedule='constant'``); the positive class is re-weighted
    by negatives/positives of the training split (``balance``)."""

    steps: int = 200
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 0.0
    seed: int = 0
    balance: bool = True
    schedule: str = "cosine"  # or "constant"

    def validate(self) -> None:
        for name in ("steps", "batch_size"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name.replace('_', '-')} must be a positive integer, got {v!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr!r}")
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"schedule must be 'cosine' or 'constant', got {self.schedule!r}")


def classification_metrics(prob: np.ndarray, label: np.ndarray, threshold: float = 0.5) -> dict:
    pred = prob > threshold
    lab = label > 0.5
    tp, fp, fn = int(np.sum(pred & lab)), int(np.sum(pred & ~lab)), int(np.sum(~pred & lab))
    prec = tp / (tp + fp) if tp + fp else 0.0
    rec = tp / (tp + fn) if tp + fn else 0.0
    return {"accuracy": float(np.mean(pred == lab)), "precision": prec, "recall": rec,
            "f1": 2 * prec * rec / (prec + rec) if prec + rec else 0.0, "samples": int(len(lab)),
            "positive_rate": float(np.mean(lab))}


def predict(model, data: dict, batch: int = 64) -> np.ndarray:
    out = []
    for s in range(0, len(data["moved"]), batch):
        sl = slice(s, s + batch)
        out.append(model.predict_proba(torch.from_numpy(data["pts_i"][sl]), torch.from_numpy(data["pts_j"][sl]),
                                       torch.from_numpy(data["direction"][sl])).numpy())
    return np.concatenate(out)


def train(arch: str, data: str | Path | Dataset, out: str | Path, cfg: TrainConfig = TrainConfig(), overrides: dict | None = None,
          progress: bool = True, store: str | Path | None = None) -> dict:
    """Train ``arch`` on the dynamics pairs of ``data`` (a dynamics dataset: ``NAME@VERSION`` or a
    directory); writes a checkpoint folder to ``out``."""
    cfg.validate()
    ds = data if isinstance(data, Dataset) else open_dataset(data, store=store)
    torch.manual_seed(cfg.seed)
    model = create_model(arch, **(overrides or {}))  # bad names fail before any data is read
    train_set = load_pairs(ds, "train")
    has_test = bool(ds.shards("dynamics", "test"))
    test_set = load_pairs(ds, "test", check=False) if has_test else None
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.steps) if cfg.schedule == "cosine" else None
    gen = np.random.default_rng(cfg.seed)
    y = train_set["moved"]
    pos = float(y.sum())
    pos_weight = torch.tensor((len(y) - pos) / max(pos, 1.0)) if cfg.balance else None

    from tqdm import tqdm

    losses, t0 = [], time.perf_counter()
    bar = tqdm(range(cfg.steps), desc=f"train {arch}", unit="step", disable=not progress, file=sys.stderr)
    for step in bar:
        idx = gen.choice(len(y), size=min(cfg.batch_size, len(y)), replace=False)
        logits = model(torch.from_numpy(train_set["pts_i"][idx]), torch.from_numpy(train_set["pts_j"][idx]),
                       torch.from_numpy(train_set["direction"][idx]))
        loss = model.loss(logits, torch.from_numpy(y[idx]), pos_weight=pos_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
        losses.append(loss.item())
        if step % 10 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-10:]):.3f}")
    wall = time.perf_counter() - t0
    model.eval()
    metrics = {"train_loss_first10": float(np.mean(losses[:10])), "train_loss_last10": float(np.mean(losses[-10:])),
               "train": classification_metrics(predict(model, train_set), y),
               "samples_per_s": cfg.steps * cfg.batch_size / wall, "wall_s": wall, "loss_curve": losses}
    if test_set is not None:
        metrics["test"] = classification_metrics(predict(model, test_set), test_set["moved"])
    training = {"config": dataclasses.asdict(cfg), "data": ds.ref, "dataset": ds.name,
                "manifest_sha256": ds.manifest_sha256, "train_samples": int(len(y))}
    save_checkpoint(model, out, training, metrics)
    return metrics
