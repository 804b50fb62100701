"""Training tasks, one per model role: what data a role trains on, how a batch becomes a loss, and
how a split is scored. The trainer (:mod:`clutterbench.zoo.train`) only talks to a task.

Validation: a fixed share of the *training* clutters (chosen by a hash of the clutter key, so the
same clutters on every run and every machine) is held back for per-epoch validation and
best-checkpoint selection; the dataset's ``test`` split stays untouched until the final report.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch

from ..datasets.loaders import load_pairs
from ..datasets.registry import Dataset


def classification_metrics(prob: np.ndarray, label: np.ndarray, threshold: float = 0.5) -> dict:
    pred = prob > threshold
    lab = label > 0.5
    tp, fp, fn = int(np.sum(pred & lab)), int(np.sum(pred & ~lab)), int(np.sum(~pred & lab))
    prec = tp / (tp + fp) if tp + fp else 0.0
    rec = tp / (tp + fn) if tp + fn else 0.0
    return {"accuracy": float(np.mean(pred == lab)) if len(lab) else 0.0, "precision": prec, "recall": rec,
            "f1": 2 * prec * rec / (prec + rec) if prec + rec else 0.0, "samples": int(len(lab)),
            "positive_rate": float(np.mean(lab)) if len(lab) else 0.0}


def is_validation_clutter(clutter_key: str, fraction: float) -> bool:
    h = int(hashlib.sha256(clutter_key.encode()).hexdigest()[:8], 16)
    return h % 10_000 < round(fraction * 10_000)


class Task:
    """Interface. ``data`` objects are dicts of numpy arrays with a ``keys`` column."""

    role = ""
    kind = ""  # the dataset kind the task reads
    primary = ("f1", "max")  # metric used to pick the best checkpoint

    def __init__(self, arch: str):
        self.arch = arch

    def load(self, ds: Dataset, split: str) -> dict:
        raise NotImplementedError

    def size(self, data: dict) -> int:
        return len(data["keys"])

    def subset(self, data: dict, mask: np.ndarray) -> dict:
        return {k: v[mask] for k, v in data.items()}

    def split_validation(self, data: dict, fraction: float) -> tuple[dict, dict | None]:
        if fraction <= 0:
            return data, None
        val = np.array([is_validation_clutter(str(k).split("_", 1)[0], fraction) for k in data["keys"]])
        if val.all() or not val.any():
            return data, None
        return self.subset(data, ~val), self.subset(data, val)

    def pos_weight(self, data: dict) -> torch.Tensor | None:
        return None

    def loss(self, model, batch: dict, pos_weight=None) -> torch.Tensor:
        raise NotImplementedError

    def batch(self, data: dict, idx: np.ndarray) -> dict:
        return {k: torch.from_numpy(v[idx]) for k, v in data.items() if k != "keys"}

    @torch.no_grad()
    def evaluate(self, model, data: dict) -> dict:
        raise NotImplementedError


class DynamicsTask(Task):
    """Pairs -> P(moved). The LDPs train on pairs adjacent in the observation (local dynamics);
    ``allpairs`` trains on every visible pair. Balancing: the positive class is weighted by
    negatives/positives of the training pairs (BCE ``pos_weight``)."""

    role, kind = "dynamics", "dynamics"
    ALL_PAIRS = frozenset({"allpairs"})

    def load(self, ds: Dataset, split: str) -> dict:
        d = load_pairs(ds, split, check=(split == "train"), adjacent_only=self.arch not in self.ALL_PAIRS)
        return {"pts_i": d["pts_i"], "pts_j": d["pts_j"], "direction": d["direction"], "moved": d["moved"], "keys": d["keys"]}

    def pos_weight(self, data: dict) -> torch.Tensor:
        y = data["moved"]
        pos = float(y.sum())
        return torch.tensor((len(y) - pos) / max(pos, 1.0))

    def loss(self, model, batch: dict, pos_weight=None) -> torch.Tensor:
        logits = model(batch["pts_i"], batch["pts_j"], batch["direction"])
        core = model.module if hasattr(model, "module") else model
        return core.loss(logits, batch["moved"], pos_weight=pos_weight)

    @torch.no_grad()
    def predict(self, model, data: dict, batch: int = 64) -> np.ndarray:
        out = []
        for s in range(0, self.size(data), batch):
            sl = slice(s, s + batch)
            out.append(model.predict_proba(torch.from_numpy(data["pts_i"][sl]), torch.from_numpy(data["pts_j"][sl]),
                                           torch.from_numpy(data["direction"][sl])).numpy())
        return np.concatenate(out) if out else np.zeros(0, np.float32)

    @torch.no_grad()
    def evaluate(self, model, data: dict) -> dict:
        return classification_metrics(self.predict(model, data), data["moved"])


TASKS: dict[str, type[Task]] = {"dynamics": DynamicsTask}


def task_for(model) -> Task:
    from ..models.roles import role_of

    role = role_of(model)
    if role not in TASKS:
        raise ValueError(f"training for role {role!r} ({model.arch}) is not available yet; trainable roles: {', '.join(sorted(TASKS))}")
    return TASKS[role](model.arch)
