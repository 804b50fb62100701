"""Re-fit a trained relation checkpoint's threshold calibration on its own validation clutters.

A checkpoint trained before the trainer recorded thresholds per miss cost (``calibration``
``by_miss_cost``, :func:`~clutterbench.zoo.tasks.calibrate_relation_threshold`) gets them without
retraining: the same dataset (checked by its manifest's sha256), the same validation clutters (the
trainer's hash split at the checkpoint's ``val_fraction``), the same predictions. Weights and config
are copied unchanged; ``metrics.json`` and ``card.md`` are rewritten.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from .checkpoint import CONFIG, METRICS, WEIGHTS, load_checkpoint
from .tasks import Task, calibrate_relation_threshold, relation_metrics, task_for


def recalibrate(checkpoint: str | os.PathLike, out: str | os.PathLike, store: str | os.PathLike | None = None) -> dict:
    """Write ``checkpoint`` (a folder or a zoo name) to ``out`` with its relation threshold calibrated
    again on its training data's validation clutters; returns the new ``calibration``.

    Where the most accurate threshold comes out other than the recorded one (float sums differ between
    CPUs), ``test_calibrated`` is scored again at the new one, so the checkpoint never carries a
    threshold and a held-out score of another."""
    from ..datasets.registry import open_dataset

    model = load_checkpoint(checkpoint)
    cfg = model.checkpoint_config
    training = cfg.get("training", {})
    task = task_for(model, training.get("config", {}).get("train_objects", "all"))
    if type(task).relation_probabilities is Task.relation_probabilities:  # the roles without a threshold
        raise ValueError(f"{checkpoint} is a {model.arch} checkpoint ({task.role}); only relation models "
                         "(dynamics, graph) have a relation threshold to calibrate")
    ds = open_dataset(training["data"], store=store)
    if ds.manifest_sha256 != training.get("manifest_sha256"):
        raise ValueError(f"{ds.ref} in the store has manifest sha256 {ds.manifest_sha256[:12]}, but {checkpoint} was trained "
                         f"on {str(training.get('manifest_sha256'))[:12]}; calibrate it on the data it was trained on")
    _, val = task.split_validation(task.load(ds, "train"), training.get("config", {}).get("val_fraction", 0.1))
    if val is None:
        raise ValueError(f"{checkpoint} was trained without validation clutters (val_fraction 0): nothing to calibrate on")
    cal = calibrate_relation_threshold(*task.relation_probabilities(model, val))
    metrics = json.loads(json.dumps(model.checkpoint_metrics))
    old = (metrics.get("calibration") or {}).get("relation_threshold")
    metrics["calibration"] = cal
    if old != cal["relation_threshold"] and any(s["split"] == "test" for s in ds.manifest["shards"]):
        test = task.load(ds, "test")
        metrics["test_calibrated"] = relation_metrics(*task.relation_probabilities(model, test), task.relation_groups(test),
                                                      cal["relation_threshold"])
    src, out = _folder(checkpoint), Path(out)
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for f in (CONFIG, WEIGHTS):
        shutil.copyfile(src / f, tmp / f)
    (tmp / METRICS).write_text(json.dumps(metrics, indent=2, sort_keys=True))
    from .card import model_card

    (tmp / "card.md").write_text(model_card(model, cfg, metrics))
    shutil.rmtree(out, ignore_errors=True)
    os.replace(tmp, out)
    return cal


def _folder(ref: str | os.PathLike) -> Path:
    d = Path(ref)
    if d.is_dir():
        return d
    from .hub import resolve

    return resolve(str(ref))
