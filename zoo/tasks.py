"""Training tasks, one per model role: what data a role trains on, how a batch becomes a loss, and
how a split is scored. The trainer (:mod:`clutterbench.zoo.train`) only talks to a task.

Validation: a fixed share of the *training* clutters (chosen by a hash of the clutter key, so the
same clutters on every run and every machine) is held back for per-epoch validation and
best-checkpoint selection; the dataset's ``test`` split stays untouched until the final report.
"""

from __future__ import annotations

import abc
import hashlib

import numpy as np
import torch

from ..common.configs import MISS_COSTS
from ..common.directions import DIRECTION_TOLERANCE
from ..datasets.loaders import load_pairs
from ..datasets.registry import Dataset


def classification_metrics(prob: np.ndarray, label: np.ndarray, cutoff: float = 0.5) -> dict:
    """Accuracy, precision, recall and F1 of ``prob > cutoff`` against ``label > 0.5``."""
    pred = prob > cutoff
    lab = label > 0.5
    tp, fp, fn = int(np.sum(pred & lab)), int(np.sum(pred & ~lab)), int(np.sum(~pred & lab))
    prec = tp / (tp + fp) if tp + fp else 0.0
    rec = tp / (tp + fn) if tp + fn else 0.0
    return {"accuracy": float(np.mean(pred == lab)) if len(lab) else 0.0, "precision": prec, "recall": rec,
            "f1": 2 * prec * rec / (prec + rec) if prec + rec else 0.0, "samples": int(len(lab)),
            "positive_rate": float(np.mean(lab)) if len(lab) else 0.0,
            "predicted_positive_rate": float(np.mean(pred)) if len(lab) else 0.0}


def relation_metrics(prob: np.ndarray, label: np.ndarray, groups: np.ndarray, relation_threshold: float = 0.5) -> dict:
    """:func:`classification_metrics` plus ``accuracy_ci``, the 95% bootstrap interval of the
    accuracy over whole clutters (``groups``: each sample's clutter; a clutter's pairs are not
    independent), and ``clutters``, how many there are."""
    from ..common.stats import cluster_bootstrap

    out = classification_metrics(prob, label, relation_threshold)
    iv = cluster_bootstrap((prob > relation_threshold) == (label > 0.5), groups)
    return {**out, "accuracy_ci": iv.bounds(), "clutters": iv.n}


def calibrate_relation_threshold(prob: np.ndarray, label: np.ndarray, miss_costs: tuple = MISS_COSTS) -> dict:
    """The relation threshold (P(moved) above which a relation counts) in [0.05, 0.95] (steps of 0.01)
    with the highest accuracy on these validation predictions; ties go to the one nearest 0.5. Returns
    it and the accuracy at it and at 0.5, with the sample count.

    ``by_miss_cost`` gives, for each cost K of ``miss_costs``, the threshold that minimises
    K · (missed relations) + (false relations) on the same predictions (K = 1 is the most accurate
    one). In an episode the two errors do not cost the same: a missed relation leaves a neighbour that
    the removal disturbs (a failed episode), a false one only adds a removal the solver did not need.
    ``recall`` and ``false_positive_rate`` are at each of those thresholds."""
    grid = np.round(np.arange(0.05, 0.951, 0.01), 2)
    lab = label > 0.5
    pred = prob[None, :] > grid[:, None] if len(lab) else np.zeros((len(grid), 0), bool)
    fn, fp = (~pred & lab).sum(axis=1), (pred & ~lab).sum(axis=1)
    acc = 1.0 - (fn + fp) / len(lab) if len(lab) else np.zeros(len(grid))
    best = np.flatnonzero(acc == acc.max())
    t = float(grid[best[np.argmin(np.abs(grid[best] - 0.5))]])
    by_cost = {}
    for k in miss_costs:
        cost = k * fn + fp
        cand = np.flatnonzero(cost == cost.min())
        i = int(cand[np.argmin(np.abs(grid[cand] - 0.5))])
        by_cost[str(k)] = {"relation_threshold": float(grid[i]),
                           "recall": float(pred[i][lab].mean()) if lab.any() else 0.0,
                           "false_positive_rate": float(pred[i][~lab].mean()) if (~lab).any() else 0.0}
    return {"relation_threshold": t, "accuracy": float(acc.max()), "accuracy_at_0.5": float(np.mean((prob > 0.5) == lab)) if len(lab) else 0.0,
            "samples": int(len(lab)), "by_miss_cost": by_cost}


def is_validation_clutter(clutter_key: str, fraction: float) -> bool:
    h = int(hashlib.sha256(clutter_key.encode()).hexdigest()[:8], 16)
    return h % 10_000 < round(fraction * 10_000)


def _loss_batches(task, model, data: dict, parts: dict, size: int = 32):
    """Yield ``(indices, batch)`` over ``data`` in order, adding each batch's loss terms (times its
    size) to ``parts[name]``."""
    for start in range(0, task.size(data), size):
        idx = np.arange(start, min(start + size, task.size(data)))
        b = task.batch(data, idx)
        _, p = model.loss(b)
        for name, v in p.items():
            parts.setdefault(name, []).append(float(v) * len(idx))
        yield idx, b


def balance_weight(total: int, positives: float) -> torch.Tensor:
    """The trainer's class balance for a BCE term: negatives/positives (``pos_weight``)."""
    return torch.tensor((total - positives) / max(positives, 1.0))


class TaskLoss(torch.nn.Module):
    """``forward(batch) -> loss`` around a model, so that DDP wraps the whole loss computation."""

    def __init__(self, task: "Task", model: torch.nn.Module, pos_weight=None):
        super().__init__()
        self.task, self.model, self.pos_weight = task, model, pos_weight

    def forward(self, batch: dict) -> torch.Tensor:
        return self.task.loss(self.model, batch, pos_weight=self.pos_weight)


class Task(abc.ABC):
    """Interface. ``data`` objects are dicts of numpy arrays with a ``keys`` column. ``loss`` gets
    the bare model (the trainer wraps :class:`TaskLoss` in DDP)."""

    role = ""
    kind = ""  # the dataset kind the task reads
    primary = ("f1", "max")  # metric used to pick the best checkpoint

    def __init__(self, arch: str):
        self.arch = arch
        self.device = torch.device("cpu")  # where batches go (the trainer sets it)

    @abc.abstractmethod
    def load(self, ds: Dataset, split: str) -> dict:
        """Implemented by each role's task."""

    def load_all(self, datasets: list[Dataset], split: str) -> dict:
        """The split of one dataset, or of several (a cross-scenario ``.all`` model) as one: each
        dataset's keys prefixed with its ``NAME@VERSION`` and ``/`` (so its clutters stay apart), see :meth:`concat`."""
        if len(datasets) == 1:
            return self.load(datasets[0], split)
        return self.concat([self.load(ds, split) for ds in datasets], [ds.ref for ds in datasets])

    # per-scene tables: the observed clouds must agree in size; other columns are zero-padded
    SCENE_TABLES = ("scene_points", "scene_labels")

    def concat(self, parts: list[dict], names: list[str]) -> dict:
        """Data dicts of several datasets as one. A ``scene`` column (an index into the ``scene_*``
        tables) is offset by the scenes before it; arrays whose trailing shape differs between the
        parts (per-scene object matrices of piles of different sizes) are zero-padded, as each load
        pads its own piles, except the observed clouds, which must agree."""
        out = {}
        for k in parts[0]:
            cols = [p[k] for p in parts]
            if k == "keys":
                out[k] = np.array([f"{n}/{x}" for n, c in zip(names, cols) for x in c], dtype=object)
                continue
            if k == "scene":
                offsets = np.cumsum([0] + [len(p["scene_points"]) for p in parts[:-1]])
                cols = [c + o for c, o in zip(cols, offsets)]
            shape = np.max([c.shape[1:] for c in cols], axis=0) if cols[0].ndim > 1 else ()
            if k in self.SCENE_TABLES and any(c.shape[1:] != tuple(shape) for c in cols):
                raise ValueError(f"cannot train on {', '.join(names)} together: their observed clouds differ in size "
                                 f"({', '.join(str(c.shape[1]) for c in cols)} points)")
            out[k] = np.concatenate([np.pad(c, [(0, 0)] + [(0, int(m) - n) for m, n in zip(shape, c.shape[1:])]) for c in cols])
        return out

    def size(self, data: dict) -> int:
        return len(data["keys"])

    def subset(self, data: dict, mask: np.ndarray) -> dict:
        return {k: v[mask] for k, v in data.items()}

    def split_validation(self, data: dict, fraction: float) -> tuple[dict, dict | None]:
        if fraction <= 0:
            return data, None
        # a union's keys carry their dataset's name: the clutter alone decides, as for its own dataset
        val = np.array([is_validation_clutter(str(k).split("_", 1)[0].rsplit("/", 1)[-1], fraction) for k in data["keys"]])
        if val.all() or not val.any():
            return data, None
        return self.subset(data, ~val), self.subset(data, val)

    def first_clutters(self, data: dict, n: int, ref: str = "the dataset") -> dict:
        """The samples of the first ``n`` clutters (sorted by key) of ``data``."""
        clutters = np.array([str(k).split("_", 1)[0] for k in data["keys"]])
        have = sorted(set(clutters.tolist()))
        if n > len(have):
            raise ValueError(f"train-clutters {n} is more than the {len(have)} training clutters of {ref} "
                             "(after the validation share)")
        return self.subset(data, np.isin(clutters, have[:n]))

    def pos_weight(self, data: dict) -> torch.Tensor | None:
        return None

    def model_overrides(self, ds: Dataset) -> dict:
        """Model config fields the dataset fixes (applied unless the user set them)."""
        return {}

    @abc.abstractmethod
    def loss(self, model, batch: dict, pos_weight=None) -> torch.Tensor:
        """Implemented by each role's task."""

    def batch(self, data: dict, idx: np.ndarray) -> dict:
        return {k: torch.from_numpy(v[idx]).to(self.device) for k, v in data.items() if k != "keys"}

    @torch.no_grad()
    @abc.abstractmethod
    def evaluate(self, model, data: dict) -> dict:
        """Implemented by each role's task."""

    def relation_probabilities(self, model, data: dict) -> tuple[np.ndarray, np.ndarray] | None:
        """(P(relation), label) per sample for roles whose output a threshold turns into a relation, else None."""
        return None

    def relation_groups(self, data: dict) -> np.ndarray:
        """The clutter of each sample of :meth:`relation_probabilities`, in the same order."""
        return np.array([str(k).split("_", 1)[0] for k in data["keys"]])

    def calibrate(self, model, data: dict) -> dict | None:
        """A decision setting fitted on the validation ``data`` that the checkpoint then carries
        (:meth:`calibrated`), or None for roles without one."""
        return None

    def calibrated(self, model, calibration: dict):
        """``model`` with :meth:`calibrate`'s setting applied to its config (a copy; ``model`` is unchanged)."""
        return model


class DynamicsTask(Task):
    """Pairs -> P(moved). The LDPs train on pairs adjacent in the observation (local dynamics);
    ``allpairs`` trains on every visible pair. Balancing: the positive class is weighted by
    negatives/positives of the training pairs (BCE ``pos_weight``). A model with ``context_points``
    also gets each pair's context cloud (``context``), built once at load."""

    role, kind = "dynamics", "dynamics"
    ALL_PAIRS = frozenset({"allpairs"})
    INPUTS = ("pts_i", "pts_j", "direction")

    def __init__(self, arch: str, context_points: int = 0, context_margin: float = 0.03):
        super().__init__(arch)
        self.context_points, self.context_margin = int(context_points), float(context_margin)

    def load(self, ds: Dataset, split: str) -> dict:
        d = load_pairs(ds, split, check=(split == "train"), adjacent_only=self.arch not in self.ALL_PAIRS,
                       others=bool(self.context_points))
        out = {"pts_i": d["pts_i"], "pts_j": d["pts_j"], "direction": d["direction"], "moved": d["moved"], "keys": d["keys"]}
        if self.context_points:
            from ..models.context import context_cloud

            out["context"] = np.stack([context_cloud(pi, pj, o, self.context_points, self.context_margin)
                                       for pi, pj, o in zip(d["pts_i"], d["pts_j"], d["others"])])
        return out

    def inputs(self, batch: dict) -> list:
        """The model's positional inputs from a batch (or a data dict's slice)."""
        return [batch[k] for k in self.INPUTS + (("context",) if self.context_points else ())]

    def pos_weight(self, data: dict) -> torch.Tensor:
        return balance_weight(len(data["moved"]), float(data["moved"].sum()))

    def loss(self, model, batch: dict, pos_weight=None) -> torch.Tensor:
        logits = model(*self.inputs(batch))
        return model.loss(logits, batch["moved"], pos_weight=pos_weight)

    @torch.no_grad()
    def predict(self, model, data: dict, batch: int = 64) -> np.ndarray:
        out = []
        for s in range(0, self.size(data), batch):
            sl = slice(s, s + batch)
            args = [torch.from_numpy(v[sl]).to(self.device) for v in self.inputs(data)]
            out.append(model.predict_proba(*args).cpu().numpy())
        return np.concatenate(out) if out else np.zeros(0, np.float32)

    @torch.no_grad()
    def evaluate(self, model, data: dict, cutoff: float = 0.5) -> dict:
        return classification_metrics(self.predict(model, data), data["moved"], cutoff)

    def relation_probabilities(self, model, data: dict) -> tuple[np.ndarray, np.ndarray]:
        return self.predict(model, data), data["moved"]


class _SceneTask(Task):
    """Tasks whose samples refer to a whole observed scene: scenes are stored once per clutter and
    gathered per batch (``scene`` column = index into the scene table)."""

    def _scenes(self, ds: Dataset, split: str) -> tuple[dict[str, int], np.ndarray, np.ndarray, list[dict]]:
        from ..datasets.loaders import load_clutters

        clutters = load_clutters(ds.parent("clutters"), split)
        index = {c["__key__"]: k for k, c in enumerate(clutters)}
        points = np.stack([c["points.npy"] for c in clutters]).astype(np.float32) if clutters else np.zeros((0, 0, 3), np.float32)
        labels = np.stack([c["labels.npy"] for c in clutters]).astype(np.int64) if clutters else np.zeros((0, 0), np.int64)
        return index, points, labels, clutters

    def subset(self, data: dict, mask: np.ndarray) -> dict:
        return {k: (v if k.startswith("scene_") else v[mask]) for k, v in data.items()}

    def batch(self, data: dict, idx: np.ndarray) -> dict:
        sc = data["scene"][idx]
        out = {"points": torch.from_numpy(data["scene_points"][sc])}
        labels = data["scene_labels"][sc]
        if "object" in data:
            out["mask"] = torch.from_numpy(labels == data["object"][idx][:, None])
        else:
            out["labels"] = torch.from_numpy(labels)
        for k, v in data.items():
            if k not in ("keys", "scene", "object") and not k.startswith("scene_"):
                out[k] = torch.from_numpy(v[idx])
        return {k: v.to(self.device) for k, v in out.items()}


class GraphTask(_SceneTask):
    """Whole scenes -> the support matrix (``rd-gnn``), from a directions dataset's graphs records."""

    role, kind = "graph", "directions"

    def load(self, ds: Dataset, split: str) -> dict:
        from ..datasets.loaders import load_episodes

        eps = load_episodes(ds, split)
        nmax = max((e["json"]["n"] for e in eps), default=1)
        support = np.zeros((len(eps), nmax, nmax), np.float32)
        for k, e in enumerate(eps):
            n = e["json"]["n"]
            support[k, :n, :n] = e["graph"]["support.npy"]
        return {"keys": np.array([e["__key__"] for e in eps], dtype=object), "scene": np.arange(len(eps)),
                "scene_points": np.stack([e["points.npy"] for e in eps]).astype(np.float32),
                "scene_labels": np.stack([e["labels.npy"] for e in eps]).astype(np.int64),
                "n_objects": np.array([e["json"]["n"] for e in eps], np.int64), "support": support}

    def pos_weight(self, data: dict) -> torch.Tensor:
        valid = sum(int(k) * (int(k) - 1) for k in data["n_objects"])
        return balance_weight(valid, float(data["support"].sum()))

    def loss(self, model, batch: dict, pos_weight=None) -> torch.Tensor:
        logits = model(batch["points"], batch["labels"], batch["n_objects"])
        n = logits.shape[-1]
        return model.loss(logits, batch["support"][:, :n, :n], batch["n_objects"], pos_weight=pos_weight)

    @torch.no_grad()
    def relation_probabilities(self, model, data: dict) -> tuple[np.ndarray, np.ndarray]:
        probs, labels = [], []
        for s in range(0, self.size(data), 8):
            idx = np.arange(s, min(s + 8, self.size(data)))
            b = self.batch(data, idx)
            p = torch.sigmoid(model(b["points"], b["labels"], b["n_objects"])).cpu().numpy()
            for k, n in enumerate(b["n_objects"].tolist()):
                off = ~np.eye(n, dtype=bool)
                probs.append(p[k, :n, :n][off])
                labels.append(b["support"].cpu().numpy()[k, :n, :n][off])
        return np.concatenate(probs), np.concatenate(labels)

    def relation_groups(self, data: dict) -> np.ndarray:
        return np.repeat(np.asarray(data["keys"]).astype(str), [int(n) * (int(n) - 1) for n in data["n_objects"]])

    @torch.no_grad()
    def evaluate(self, model, data: dict, cutoff: float = 0.5) -> dict:
        return classification_metrics(*self.relation_probabilities(model, data), cutoff)


# Direction success (DESIGN.md section 5): the chosen direction's true disturbance is within
# DIRECTION_TOLERANCE of the best probed one. The chosen direction is scored by its nearest probed direction.


def direction_success(chosen: np.ndarray, directions: np.ndarray, scores: np.ndarray, tol: float = DIRECTION_TOLERANCE) -> np.ndarray:
    """chosen (B,3), directions (B,q,3), scores (B,q) -> (B,) bool."""
    nearest = np.argmax(np.einsum("bqd,bd->bq", directions, chosen), axis=1)
    dist = -np.log(np.clip(scores, 1e-12, None))
    return dist[np.arange(len(chosen)), nearest] <= dist.min(1) + tol


class DirectionTask(_SceneTask):
    """Object + scene -> directions and scores (``direction-cvae``), from a directions dataset."""

    role, kind = "direction", "directions"
    primary = ("direction_success", "max")

    def __init__(self, arch: str, objects: str = "all"):
        super().__init__(arch)
        self.objects = objects  # "all" visible objects, or "leaves" (TrainConfig.train_objects)

    def load(self, ds: Dataset, split: str) -> dict:
        from ..datasets.reader import read_samples

        index, points, labels, clutters = self._scenes(ds, split)
        keep = {c["__key__"]: set(c["json"]["visible"]) for c in clutters}  # hidden objects have no points to condition on
        leaves = {}  # per clutter: the objects that support nothing in its ground-truth graph
        for g in read_samples(ds.shards("graphs", split)):
            support = g["support.npy"].astype(bool)
            np.fill_diagonal(support, False)
            leaves[g["__key__"]] = set(np.flatnonzero(~support.any(1)).tolist())
        if self.objects == "leaves":
            keep = {c: v & leaves.get(c, set()) for c, v in keep.items()}
        rows = [r for r in read_samples(ds.shards("directions", split))
                if r["json"]["object"] in keep[r["__key__"].split("_", 1)[0]]]
        clutter = [r["__key__"].split("_", 1)[0] for r in rows]
        return {"keys": np.array([r["__key__"] for r in rows], dtype=object),
                "scene": np.array([index[c] for c in clutter], np.int64),
                "object": np.array([r["json"]["object"] for r in rows], np.int64),
                "leaf": np.array([r["json"]["object"] in leaves.get(c, set()) for r, c in zip(rows, clutter)], bool),
                "directions": np.stack([r["directions.npy"] for r in rows]).astype(np.float32),
                "scores": np.stack([r["scores.npy"] for r in rows]).astype(np.float32),
                "scene_points": points, "scene_labels": labels}

    def loss(self, model, batch: dict, pos_weight=None) -> torch.Tensor:
        total, _ = model.loss(batch)
        return total

    @torch.no_grad()
    def _choices(self, model, data: dict, k: int = 16):
        """One pass over ``data`` (proposals seeded by ``torch.manual_seed(0)``): the loss terms, the
        score L1 per item, and per item the success of the best non-up candidate, of straight up, and
        that candidate's logit minus up's (the margin :meth:`select`'s ``up_margin`` compares)."""
        import dataclasses

        parts, l1, best_ok, gap = {}, [], [], []
        torch.manual_seed(0)
        saved = model.config
        model.config = dataclasses.replace(saved, up_margin=0.0)  # score up as the last candidate
        try:
            for idx, b in _loss_batches(self, model, data, parts):
                pred = model.score(b["points"], b["mask"], b["directions"])
                l1.append(torch.abs(pred - b["scores"]).mean(1).cpu().numpy())
                cands, logits = model.candidate_logits(b["points"], b["mask"], k)
                best = logits[:, :-1].argmax(dim=1)
                rows = torch.arange(len(idx))
                chosen = cands[rows, best].cpu().numpy()
                best_ok.append(direction_success(chosen, b["directions"].cpu().numpy(), b["scores"].cpu().numpy()))
                gap.append((logits[rows, best] - logits[:, -1]).cpu().numpy())
        finally:
            model.config = saved
        n = self.size(data)
        up = direction_success(np.tile([0.0, 0.0, 1.0], (n, 1)), data["directions"], data["scores"]) if n else np.zeros(0, bool)
        cat = (lambda v, dt: np.concatenate(v).astype(dt) if v else np.zeros(0, dt))
        return parts, cat(l1, float), cat(best_ok, bool), np.asarray(up, bool), cat(gap, float)

    @staticmethod
    def _rule(best_ok: np.ndarray, up_ok: np.ndarray, gap: np.ndarray, margin: float | None) -> np.ndarray:
        """Success per item of :meth:`DirectionCVAE.select`'s rule: the paper's (``margin`` None,
        the best proposal) or up unless the best non-up candidate beats it by ``margin`` (>= 0)."""
        if margin is None:
            return best_ok
        return np.where(gap >= margin, best_ok, up_ok)

    def successes(self, model, data: dict, k: int = 16) -> tuple[np.ndarray, np.ndarray]:
        """Per item of ``data``: whether the model's chosen direction (by its own ``up_margin``)
        succeeds, and whether straight up does (1/0 floats), for paired comparisons."""
        _, _, best_ok, up_ok, gap = self._choices(model, data, k)
        return self._rule(best_ok, up_ok, gap, model.config.up_margin).astype(float), up_ok.astype(float)

    @torch.no_grad()
    def evaluate(self, model, data: dict, k: int = 16) -> dict:
        """Direction success (the chosen direction's against the best probed one's disturbance) on
        all objects of ``data`` and on its leaves (what the solver retrieves), each beside always-up,
        with 95% intervals over whole clutters and the paired gain over up. ``select``'s rule is the
        model's own (its ``up_margin``)."""
        parts, l1, best_ok, up_ok, gap = self._choices(model, data, k)
        n = max(1, self.size(data))
        out = {name: sum(v) / n for name, v in parts.items()}
        out.update({"score_l1": float(l1.mean()) if len(l1) else 0.0, "samples": self.size(data),
                    "up_margin": model.config.up_margin})
        chosen_ok = self._rule(best_ok, up_ok, gap, model.config.up_margin).astype(float)
        from ..common.stats import cluster_bootstrap

        for prefix, sel in (("", np.ones(len(chosen_ok), bool)), ("leaf_", data["leaf"])):
            c, u = chosen_ok[sel], up_ok[sel].astype(float)
            out[prefix + "direction_success"] = float(c.mean()) if len(c) else 0.0
            out[prefix + "up_direction_success"] = float(u.mean()) if len(u) else 0.0
            out[prefix + "samples"] = int(sel.sum())
            if len(c):  # 95% intervals over whole clutters (an object's directions share its pile), and the paired gain over "up"
                for name, v in (("direction_success", c), ("up_direction_success", u), ("gain_over_up", c - u)):
                    out[prefix + name + "_ci"] = cluster_bootstrap(v, data["scene"][sel]).bounds()
                out[prefix + "gain_over_up"] = float((c - u).mean())
                out[prefix + "clutters"] = len(np.unique(data["scene"][sel]))
        return out

    def calibrate(self, model, data: dict, k: int = 16) -> dict | None:
        """The ``up_margin`` (>= 0) that maximises direction success on the leaves of these
        validation objects (:func:`calibrate_up_margin`), or None when they hold no leaf."""
        _, _, best_ok, up_ok, gap = self._choices(model, data, k)
        leaf = data["leaf"]
        return calibrate_up_margin(best_ok[leaf], up_ok[leaf], gap[leaf]) if leaf.any() else None

    def calibrated(self, model, calibration: dict):
        import copy
        import dataclasses

        out = copy.copy(model)  # the same weights; the given model keeps its own config
        out.config = dataclasses.replace(model.config, up_margin=calibration["up_margin"])
        return out


def calibrate_up_margin(best_ok: np.ndarray, up_ok: np.ndarray, gap: np.ndarray) -> dict:
    """The margin by which a direction's logit must beat straight up's to be chosen over it, picked on
    validation items: ``best_ok``/``up_ok``, whether the best non-up candidate / up succeeds, and
    ``gap``, the candidate's logit minus up's. Candidates: 0 and the midpoints between the sorted
    positive gaps, and one above the largest (always up); the most successful wins, ties to the
    larger margin (closer to up, which is safe for most leaves). Returns it with the success at it,
    the paper's rule's (no margin) and always-up's, and the sample count."""
    pos = np.unique(gap[gap > 0])
    grid = np.concatenate([[0.0], (pos[:-1] + pos[1:]) / 2 if len(pos) > 1 else [], [pos[-1] + 1.0] if len(pos) else []])
    succ = np.array([np.mean(np.where(gap >= m, best_ok, up_ok)) for m in grid])
    m = float(grid[np.flatnonzero(succ == succ.max())[-1]])
    return {"up_margin": round(m, 6), "direction_success": float(succ.max()), "direction_success_no_margin": float(np.mean(best_ok)),
            "up_direction_success": float(np.mean(up_ok)), "samples": int(len(gap))}


class AffordanceTask(_SceneTask):
    """Object + scene -> grasp point scores and poses (``affordance``), from a grasps dataset."""

    role, kind = "affordance", "grasps"
    # safe_f1, not pick_safe: pick_safe differs from the first candidate's only on objects with more than
    # one candidate (a third of desk's), so on a validation split of ~130 objects it is too coarse to
    # pick an epoch (at lr 3e-4 it peaked at epoch 0, before the scorer had learnt anything)
    primary = ("safe_f1", "max")

    def load(self, ds: Dataset, split: str) -> dict:
        from ..datasets.reader import read_samples

        index, points, labels, _ = self._scenes(ds, split)
        rows = list(read_samples(ds.shards("grasps", split)))
        return {"keys": np.array([r["__key__"] for r in rows], dtype=object),
                "scene": np.array([index[r["__key__"].split("_", 1)[0]] for r in rows], np.int64),
                "object": np.array([r["json"]["object"] for r in rows], np.int64),
                "point": np.stack([r["point.npy"] for r in rows]).astype(np.float32),
                "rotation": np.stack([r["rotation.npy"] for r in rows]).astype(np.float32),
                "success": np.array([r["json"]["success"] for r in rows], np.float32),
                "safe": np.array([r["json"]["safe"] for r in rows], np.float32),
                "disturbance": np.array([r["json"]["disturbance"] for r in rows], np.float32),
                "index": np.array([r["json"]["index"] for r in rows], np.int64),
                "scene_points": points, "scene_labels": labels}

    # A sample is one (clutter, object) with all its grasp records: the records of a step share their
    # object's backbone pass (Affordance.point_features' ``group``), about as many times cheaper as
    # an object has candidates. ``--batch-size`` counts objects.

    @staticmethod
    def _groups(data: dict) -> tuple[np.ndarray, np.ndarray]:
        """Per record its group (index of its (scene, object) in order of first appearance) and the
        records sorted by group (stable)."""
        pairs = data["scene"].astype(np.int64) * 100_000 + data["object"].astype(np.int64)
        _, first, inverse = np.unique(pairs, return_index=True, return_inverse=True)
        group = np.argsort(np.argsort(first, kind="stable"), kind="stable")[inverse.reshape(-1)]
        return group, np.argsort(group, kind="stable")

    def size(self, data: dict) -> int:
        return int(self._groups(data)[0].max()) + 1 if len(data["keys"]) else 0

    def batch(self, data: dict, idx: np.ndarray) -> dict:
        group, order = self._groups(data)
        rows = order[np.isin(group[order], idx)]
        out = super().batch(data, rows)
        out["group"] = torch.from_numpy(group[rows]).to(self.device)
        return out

    def pos_weight(self, data: dict) -> torch.Tensor:
        """negatives/positives of ``safe`` (8-33% of the candidates are): the scorer's BCE weight,
        without which it learns to call every grasp unsafe."""
        return balance_weight(len(data["safe"]), float(data["safe"].sum()))

    def loss(self, model, batch: dict, pos_weight=None) -> torch.Tensor:
        total, _ = model.loss(batch, pos_weight=pos_weight)
        return total

    @staticmethod
    def pick_metrics(prob: np.ndarray, data: dict) -> dict:
        """What a planner that takes one candidate per object gets: the scorer's best-scored
        candidate (``pick_*``) against the dataset's first candidate (``first_*``, the analytic
        planner's choice: pile candidates come in its order, and where none is clear of the cloud the
        least obstructed one is alone), held and safe per object, with 95% intervals over clutters
        and the paired gain of the pick over the first in safe grasps."""
        from ..common.stats import cluster_bootstrap

        group, order = AffordanceTask._groups(data)
        if not len(group):
            return {}
        starts = np.flatnonzero(np.r_[True, np.diff(group[order]) != 0])
        pick, first = [], []
        for rows in np.split(order, starts[1:]):
            pick.append(rows[np.argmax(prob[rows])])  # ties: the earlier candidate
            first.append(rows[np.argmin(data["index"][rows])])
        pick, first = np.array(pick), np.array(first)
        scene = data["scene"][first]
        out = {"pick_objects": int(len(pick)), "pick_clutters": int(len(np.unique(scene)))}
        for name, col in (("held", "success"), ("safe", "safe")):
            for who, rows in (("pick", pick), ("first", first)):
                v = data[col][rows].astype(float)
                out[f"{who}_{name}"] = float(v.mean())
                out[f"{who}_{name}_ci"] = cluster_bootstrap(v, scene).bounds()
        gain = data["safe"][pick].astype(float) - data["safe"][first].astype(float)
        out["pick_safe_gain"] = float(gain.mean())
        out["pick_safe_gain_ci"] = cluster_bootstrap(gain, scene).bounds()
        return out

    @torch.no_grad()
    def evaluate(self, model, data: dict) -> dict:
        parts, probs, rows = {}, [], []
        group, order = self._groups(data)
        for idx, b in _loss_batches(self, model, data, parts):
            rows.append(order[np.isin(group[order], idx)])
            probs.append(model.score_grasps(b["points"], b["mask"], b["point"], b["rotation"][:, None], b["group"]).reshape(-1).cpu().numpy())
        n = max(1, self.size(data))
        out = {name: sum(v) / n for name, v in parts.items()}
        prob = np.zeros(len(data["keys"]), np.float32)
        if probs:
            prob[np.concatenate(rows)] = np.concatenate(probs)
        m = classification_metrics(prob, data["safe"])
        out.update({f"safe_{k}": v for k, v in m.items() if k != "samples"}, samples=len(data["keys"]), objects=self.size(data))
        out.update(self.pick_metrics(prob, data))
        return out


class PolicyTask(_SceneTask):
    """Scene -> a value per object and discrete motion (``safepicking``): the direction scores of
    every object of a directions dataset, one sample per clutter."""

    role, kind = "policy", "directions"
    primary = ("value_l1", "min")

    def model_overrides(self, ds: Dataset) -> dict:
        return {"num_motions": int(ds.manifest["generator"]["directions"])}

    def load(self, ds: Dataset, split: str) -> dict:
        from ..datasets.loaders import load_episodes
        from ..datasets.reader import read_samples

        eps = load_episodes(ds, split)
        nmax = max((e["json"]["n"] for e in eps), default=1)
        by = {}
        for r in read_samples(ds.shards("directions", split)):
            by.setdefault(r["__key__"].split("_", 1)[0], {})[r["json"]["object"]] = r["scores.npy"]
        q = len(next(iter(next(iter(by.values())).values()))) if by else 1
        values = np.zeros((len(eps), nmax, q), np.float32)
        for k, e in enumerate(eps):
            for i, sc in by[e["__key__"]].items():
                values[k, i] = sc
        return {"keys": np.array([e["__key__"] for e in eps], dtype=object), "scene": np.arange(len(eps)),
                "scene_points": np.stack([e["points.npy"] for e in eps]).astype(np.float32),
                "scene_labels": np.stack([e["labels.npy"] for e in eps]).astype(np.int64),
                "n_objects": np.array([e["json"]["n"] for e in eps], np.int64),
                "target": np.array([e["graph"]["json"]["target"] for e in eps], np.int64), "values": values}

    def _forward(self, model, b: dict):
        n = int(b["n_objects"].max())
        feats = model.object_features(b["points"], b["labels"], n)
        valid = torch.arange(n)[None, :] < b["n_objects"][:, None]
        return model(feats, valid, b["target"]), valid, b["values"][:, :n]

    def loss(self, model, batch: dict, pos_weight=None) -> torch.Tensor:
        values, valid, target = self._forward(model, batch)
        return model.loss(values, target, valid)

    @torch.no_grad()
    def evaluate(self, model, data: dict) -> dict:
        err, ok = [], []
        for s in range(0, self.size(data), 8):
            idx = np.arange(s, min(s + 8, self.size(data)))
            b = self.batch(data, idx)
            values, valid, target = self._forward(model, b)
            v = valid.cpu().numpy()
            err.append(np.abs(values.cpu().numpy() - target.cpu().numpy())[v].mean(-1))
            t = b["target"].cpu().numpy()
            best = np.argmax(values.cpu().numpy()[np.arange(len(idx)), t], axis=1)
            tv = target.cpu().numpy()[np.arange(len(idx)), t]
            dist = -np.log(np.clip(tv, 1e-12, None))
            ok.append(dist[np.arange(len(idx)), best] <= dist.min(1) + DIRECTION_TOLERANCE)
        return {"value_l1": float(np.concatenate(err).mean()) if err else 0.0,
                "target_direction_success": float(np.concatenate(ok).mean()) if ok else 0.0, "samples": self.size(data)}


TASKS: dict[str, type[Task]] = {"dynamics": DynamicsTask, "graph": GraphTask, "direction": DirectionTask,
                                "affordance": AffordanceTask, "policy": PolicyTask}


TRAIN_OBJECTS = ("all", "leaves")


def task_for(model, train_objects: str = "all") -> Task:
    """The training task of ``model``'s role; ``train_objects`` (direction predictors only): fit on
    ``"all"`` visible objects or only the ``"leaves"`` (:class:`~clutterbench.zoo.train.TrainConfig`)."""
    from ..models.roles import role_of

    role = role_of(model)
    if role not in TASKS:
        raise ValueError(f"training for role {role!r} ({model.arch}) is not available yet; trainable roles: {', '.join(sorted(TASKS))}")
    if role == "direction":
        return TASKS[role](model.arch, train_objects)
    if train_objects != "all":
        raise ValueError(f"train-objects {train_objects!r} selects the objects a direction predictor fits; "
                         f"{model.arch} ({role}) trains on whole records")
    if role == "dynamics":
        cfg = model.config
        return TASKS[role](model.arch, getattr(cfg, "context_points", 0), getattr(cfg, "context_margin", 0.03))
    return TASKS[role](model.arch)
