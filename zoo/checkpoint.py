"""Checkpoints: a folder with ``config.json`` (architecture + its config + how it was trained),
``model.safetensors`` (weights), ``metrics.json`` and a generated ``card.md``. Never a pickle.

The folder is written under a temporary name and renamed into place, so a checkpoint folder that
exists is complete.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from ..models import create_model

CONFIG, WEIGHTS, METRICS, CARD = "config.json", "model.safetensors", "metrics.json", "card.md"
CHECKPOINT_FORMAT = "0.1.0"
# Model-config fields added after checkpoints were released, with the value that rebuilds those
# checkpoints as they were trained (a field's default is what new models get).
LEGACY_FIELDS = {"grouping": "index"}
# Model-config fields renamed since checkpoints were released: old name -> new name (the value is kept).
RENAMED_FIELDS = {"good_threshold": "min_good_score", "retrieve_threshold": "min_retrieve_value"}
# Model-config fields that moved to the training config (they chose the data, not the network).
MOVED_FIELDS = {"train_objects": "TrainConfig.train_objects"}


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt or incompatible; the message names the fix."""


def save_checkpoint(model: torch.nn.Module, directory: str | os.PathLike, training: dict, metrics: dict) -> Path:
    directory = Path(directory)
    tmp = directory.with_name(directory.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    config = {"format_version": CHECKPOINT_FORMAT, "arch": model.arch, "model": asdict(model.config), "training": training}
    with open(tmp / CONFIG, "w") as f:
        json.dump(config, f, indent=2, sort_keys=True)
    with open(tmp / METRICS, "w") as f:
        json.dump(metrics, f, indent=2, sort_keys=True)
    save_file({k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}, str(tmp / WEIGHTS))
    from .card import model_card

    (tmp / CARD).write_text(model_card(model, config, metrics))
    if directory.exists():
        shutil.rmtree(directory)
    os.replace(tmp, directory)
    return directory


def legacy_fields(arch: str, model_config: dict) -> dict:
    """``model_config`` under today's field names (:data:`RENAMED_FIELDS`, without :data:`MOVED_FIELDS`),
    with each :data:`LEGACY_FIELDS` entry the architecture has but the config lacks."""
    import dataclasses

    from ..models.registry import get_config_class

    cls = get_config_class(arch)
    known = {f.name for f in dataclasses.fields(cls)} if cls is not None and dataclasses.is_dataclass(cls) else set()
    model_config = {(RENAMED_FIELDS[k] if k in RENAMED_FIELDS and RENAMED_FIELDS[k] in known else k): v
                    for k, v in model_config.items() if not (k in MOVED_FIELDS and k not in known)}
    return {**{k: v for k, v in LEGACY_FIELDS.items() if k in known and k not in model_config}, **model_config}


def load_checkpoint(directory: str | os.PathLike) -> torch.nn.Module:
    """Rebuild the model from ``config.json`` and load its weights (strict); eval mode.

    ``directory`` is a checkpoint folder or a zoo name (``ARCH.TAG`` from ``zoo/index.json``), whose
    files are verified against the index first."""
    directory = Path(directory)
    if not directory.exists() and "/" not in str(directory) and str(directory).count(".") == 1:
        from .hub import load_index, resolve

        if str(directory) in load_index()["models"]:
            directory = resolve(str(directory))
    for name in (CONFIG, WEIGHTS):
        if not (directory / name).is_file():
            raise CheckpointError(f"{directory} is not a checkpoint: {name} is missing (train one with `clutterbench train`)")
    with open(directory / CONFIG) as f:
        config = json.load(f)
    if str(config.get("format_version", "")).split(".")[0] != CHECKPOINT_FORMAT.split(".")[0]:
        raise CheckpointError(f"{directory} has checkpoint format {config.get('format_version')!r}; this clutterbench reads {CHECKPOINT_FORMAT}")
    from ..models import UnknownModelError

    try:
        model = create_model(config["arch"], **legacy_fields(config["arch"], config["model"]))
    except UnknownModelError as e:
        raise CheckpointError(f"{directory} holds architecture {config['arch']!r}, which this clutterbench does not have ({e})") from None
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"the config in {directory} does not fit architecture {config['arch']!r} of this clutterbench: {e}") from None
    state = load_file(str(directory / WEIGHTS))
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"weights in {directory} do not fit architecture {config['arch']!r}: {e}") from None
    model.eval()
    model.checkpoint_config = config
    metrics = directory / "metrics.json"  # what training measured, calibrations included (the evaluator reads those)
    model.checkpoint_metrics = json.loads(metrics.read_text()) if metrics.is_file() else {}
    return model


def checkpoint_identity(ref: str | os.PathLike) -> dict:
    """How a run names a checkpoint, independent of where the command ran: the zoo name as given, or
    the folder's absolute path, with the sha256 of its weights (what decides its predictions)."""
    import hashlib

    ref = str(ref)
    directory = Path(ref)
    name = ref
    if not directory.exists() and "/" not in ref and ref.count(".") == 1:
        from .hub import resolve

        directory = resolve(ref)
    else:
        name = str(directory.resolve())
    digest = hashlib.sha256((directory / WEIGHTS).read_bytes()).hexdigest()
    return {"name": name, "weights_sha256": digest}
