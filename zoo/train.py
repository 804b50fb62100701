"""Reproducible training of any registered model from a versioned dataset into a checkpoint folder.

- Epochs over the training split minus a validation share (chosen by clutter; see
  :mod:`clutterbench.zoo.tasks`); validation metrics after every epoch; the best epoch by the task's
  primary metric becomes the checkpoint.
- Every random choice flows from ``seed``: each epoch's sample order and torch's RNG (dropout) are
  re-seeded from ``(seed, epoch)``, and the learning rate is a pure function of the step, so a run
  resumed from its last epoch ends with the same weights as one that never stopped.
- State lives next to the checkpoint in ``<out>.train/``: ``run.json`` (the resolved config),
  ``history.jsonl`` (one line per epoch), ``last/`` (weights, optimizer tensors, trainer state) and
  ``best/``. ``out`` itself appears only when the run is complete, atomically.
- Distributed data parallel: started with ``torchrun --nproc_per_node N``, each rank takes an equal
  share of every global batch (gloo on CPU); gradients are averaged, so the run matches a single
  process with the same global batch size. Rank 0 writes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from ..common.configs import check_options, fraction, nonnegative_int, optional, option, positive_int, positive_number
from ..datasets.manifest import write_json_atomic
from ..datasets.registry import Dataset, open_dataset
from ..models import create_model
from .checkpoint import CONFIG, save_checkpoint
from .tasks import TRAIN_OBJECTS, TaskLoss, calibrate_relation_threshold, classification_metrics, relation_metrics, task_for  # noqa: F401  (re-exported)

STATE_SUFFIX = ".train"
DEFAULT_LR = 1e-3


def default_lr(model) -> float:
    """The Adam learning rate an architecture trains at when none is given: its class's
    ``DEFAULT_LR`` (ldp-particle's is lower: at 3e-3 its default width collapses to the class prior;
    README.md, Training stability), else 1e-3."""
    return float(getattr(type(model), "DEFAULT_LR", DEFAULT_LR))


def _check_device(label: str, v) -> None:
    if not isinstance(v, str) or (v != "cpu" and not v.startswith("cuda")):
        raise ValueError(f"{label} must be 'cpu' or 'cuda', got {v!r}")
    if v.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {v!r}: this machine has no CUDA device (torch.cuda.is_available() is False); "
                         "train with --device cpu")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """``epochs`` passes over the training pairs in batches of ``batch_size`` (global, over all DDP
    ranks), Adam at ``lr`` cosine-annealed to 0 over the run unless ``schedule='constant'``;
    ``lr=None`` takes the architecture's ``DEFAULT_LR`` (1e-3 unless the model class says otherwise);
    ``val_fraction`` of the training clutters validate; ``max_steps`` caps the run (quick checks);
    ``train_clutters`` keeps the first N of the remaining training clutters (the validation
    clutters stay the same whatever N, so runs of a learning curve are scored alike)."""

    epochs: int = option(10, "passes over the training split", check=positive_int)
    batch_size: int = option(32, "samples per step, over all DDP ranks", check=positive_int)
    lr: float | None = option(None, "Adam learning rate", check=optional(positive_number),
                              default_text="the architecture's: 3e-4 for ldp-particle, 1e-3 for the others")
    weight_decay: float = 0.0
    seed: int = option(0, "seed for init and batches", check=nonnegative_int)
    balance: bool = True
    schedule: str = "cosine"  # or "constant"
    val_fraction: float = option(0.1, "share of training clutters held out for validation", check=fraction)
    max_steps: int | None = option(None, "stop after this many optimiser steps", check=optional(positive_int),
                                   default_text="no cap")
    train_clutters: int | None = option(None, "train on the first N training clutters only, the validation clutters "
                                        "unchanged (learning curves)", check=optional(positive_int), default_text="all")
    device: str = option("cpu", "cpu or cuda (under torchrun each rank takes cuda:LOCAL_RANK)", check=_check_device)
    train_objects: str = option("all", "direction predictors: fit and validate on all visible objects (the paper) or "
                                "only the leaves, which support nothing in the pile's support graph (the solver only "
                                "retrieves objects it believes to be leaves)", choices=TRAIN_OBJECTS)

    def __post_init__(self) -> None:
        check_options(self)
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"schedule must be 'cosine' or 'constant', got {self.schedule!r}")


def _dist(device: str = "cpu") -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return dist.get_rank(), dist.get_world_size()


def _device(name: str, world: int) -> torch.device:
    if name.startswith("cuda") and world > 1:
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device(name)


def _barrier(world: int) -> None:
    if world > 1:
        import torch.distributed as dist

        dist.barrier()


def _save_state(path: Path, model, opt, state: dict) -> None:
    """Trainer state without pickles: weights and optimizer tensors as safetensors, the rest JSON."""
    tmp = path.with_name(path.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file({k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}, str(tmp / "model.safetensors"))
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for name, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{idx}.{name}"] = v.detach().contiguous().cpu()
            else:
                scalars[f"{idx}.{name}"] = v
    save_file(tensors or {"_empty": torch.zeros(0)}, str(tmp / "optimizer.safetensors"))
    write_json_atomic(tmp / "state.json", {**state, "optimizer_groups": sd["param_groups"], "optimizer_scalars": scalars})
    # swap without a moment where neither the old nor the new state exists (a kill can land anywhere)
    old = path.with_name(path.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if path.exists():
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)


def _state_path(state_dir: Path, name: str) -> Path | None:
    for p in (state_dir / name, state_dir / f"{name}.old"):
        if (p / "state.json").is_file():
            return p
    return None


def _load_state(path: Path, model, opt) -> dict:
    model.load_state_dict(load_file(str(path / "model.safetensors")), strict=True)
    st = json.loads((path / "state.json").read_text())
    flat = load_file(str(path / "optimizer.safetensors"))
    state: dict = {}
    for k, v in flat.items():
        if k == "_empty":
            continue
        idx, name = k.split(".", 1)
        state.setdefault(int(idx), {})[name] = v
    for k, v in st.pop("optimizer_scalars").items():
        idx, name = k.split(".", 1)
        state.setdefault(int(idx), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": st.pop("optimizer_groups")})
    return st


def _lr(cfg: TrainConfig, step: int, total: int) -> float:
    if cfg.schedule == "constant":
        return cfg.lr
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))


def _budget(wall_s: float, world: int, device) -> dict:
    """What the run cost: its wall time on ``world`` processes of ``torch.get_num_threads()`` CPU
    threads each (CPU core-hours), or on ``world`` GPUs (GPU-hours)."""
    threads = torch.get_num_threads()
    out = {"wall_s": wall_s, "processes": world, "device": str(device.type), "threads": threads}
    if device.type == "cpu":
        out["cpu_core_hours"] = wall_s * world * threads / 3600
    else:
        out["gpu_hours"] = wall_s * world / 3600
    return out


def _better(a: float, b: float | None, mode: str) -> bool:
    return b is None or (a > b if mode == "max" else a < b)


def open_datasets(data, store=None) -> list[Dataset]:
    """The training data: a Dataset, a ``NAME@VERSION`` or directory, or several refs joined by commas
    (one model on their union, e.g. a cross-scenario ``.all`` model); each at most once."""
    if isinstance(data, Dataset):
        return [data]
    if isinstance(data, (list, tuple)):
        dss = [d if isinstance(d, Dataset) else open_dataset(d, store=store) for d in data]
    else:
        refs = [r.strip() for r in str(data).split(",")] if "@" in str(data) else [str(data)]
        if "" in refs:
            raise ValueError(f"data {data!r}: expected dataset refs NAME@VERSION separated by commas, with none empty")
        dss = [open_dataset(r, store=store) for r in refs]
    names = [d.ref for d in dss]
    if len(set(names)) != len(names):
        raise ValueError(f"data {data!r} names one dataset more than once ({', '.join(names)}); each may appear once")
    return dss


def _test_metrics(task, model, calibrated, data: dict, calibration: dict | None) -> dict:
    """``test`` (at the 0.5 cutoff, or the paper's rule) and, where the validation clutters fitted a
    setting, ``test_calibrated`` at it: a relation threshold, or the ``calibrated`` model's own setting."""
    rel = task.relation_probabilities(model, data)
    if rel is None:
        out = {"test": task.evaluate(model, data)}
        if calibrated is not None:
            out["test_calibrated"] = task.evaluate(calibrated, data)
        return out
    groups = task.relation_groups(data)
    out = {"test": relation_metrics(*rel, groups)}
    if calibration is not None:
        out["test_calibrated"] = relation_metrics(*rel, groups, calibration["relation_threshold"])
    return out


def train(arch: str, data: str | Path | Dataset | list, out: str | Path, cfg: TrainConfig = TrainConfig(), overrides: dict | None = None,
          progress: bool = True, store: str | Path | None = None, resume: bool = False) -> dict:
    """Train ``arch`` on ``data`` (``NAME@VERSION``, a directory or a Dataset); the best epoch is
    written to the checkpoint folder ``out``. ``resume`` continues ``<out>.train/last``."""
    out = Path(out)
    state_dir = out.with_name(out.name + STATE_SUFFIX)
    rank, world = _dist(cfg.device)
    device = _device(cfg.device, world)
    if cfg.batch_size % world:
        raise ValueError(f"batch-size {cfg.batch_size} must be divisible by the {world} DDP processes")
    dss = open_datasets(data, store)
    overrides = dict(overrides or {})
    first = create_model(arch, **overrides)  # bad names fail before any data is read
    task = task_for(first, cfg.train_objects)
    for d in dss:
        if d.kind != task.kind:
            raise ValueError(f"{arch} ({task.role}) trains on a {task.kind} dataset, got {d.ref} ({d.kind})")
    fixed = [task.model_overrides(d) for d in dss]
    if any(f != fixed[0] for f in fixed):
        raise ValueError(f"cannot train {arch} on {', '.join(d.ref for d in dss)} together: they fix different model "
                         f"settings ({'; '.join(str(f) for f in fixed)})")
    for k, v in fixed[0].items():
        overrides.setdefault(k, v)
    if cfg.lr is None:
        cfg = dataclasses.replace(cfg, lr=default_lr(first))
    torch.manual_seed(cfg.seed)
    model = create_model(arch, **overrides).to(device)
    task.device = device
    t_load = time.perf_counter()
    train_all = task.load_all(dss, "train")
    load_s = time.perf_counter() - t_load
    train_set, val_set = task.split_validation(train_all, cfg.val_fraction)
    if cfg.train_clutters is not None:
        train_set = task.first_clutters(train_set, cfg.train_clutters, ",".join(d.ref for d in dss))
    has_test = all(any(s["split"] == "test" for s in d.manifest["shards"]) for d in dss)
    n = task.size(train_set)
    batch = min(cfg.batch_size, n - n % world) if n < cfg.batch_size else cfg.batch_size
    if batch < world:
        raise ValueError(f"dataset {','.join(d.ref for d in dss)} has only {n} training samples, too few for {world} processes")
    steps_per_epoch = max(1, n // batch)
    total = steps_per_epoch * cfg.epochs if cfg.max_steps is None else min(cfg.max_steps, steps_per_epoch * cfg.epochs)
    pos_weight = task.pos_weight(train_set) if cfg.balance else None
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    run = {"arch": arch, "model": dataclasses.asdict(model.config), "config": dataclasses.asdict(cfg), "data": ",".join(d.ref for d in dss),
           "dataset": ",".join(d.name for d in dss), "manifest_sha256": ",".join(d.manifest_sha256 for d in dss), "train_samples": n,
           "val_samples": task.size(val_set) if val_set else 0, "world_size": world, "steps_per_epoch": steps_per_epoch,
           "total_steps": total, "balancing": "BCE pos_weight = negatives/positives of the training split" if pos_weight is not None else "none",
           "primary_metric": list(task.primary)}

    start_epoch, step, best, history, losses = 0, 0, None, [], []
    last = _state_path(state_dir, "last") if resume else None
    if last is not None:
        old = json.loads((state_dir / "run.json").read_text())
        now = json.loads(json.dumps(run))  # tuples -> lists, as stored
        if {k: v for k, v in old.items() if k != "world_size"} != {k: v for k, v in now.items() if k != "world_size"}:
            raise ValueError(f"cannot resume {state_dir}: it was started with a different config or dataset; "
                             "rerun without --resume (and --force) to start over")
        st = _load_state(last, model, opt)
        start_epoch, step, best, losses = st["epoch"], st["step"], st["best"], st["losses"]
        history = [json.loads(x) for x in (state_dir / "history.jsonl").read_text().splitlines() if x.strip()]
    elif rank == 0:
        shutil.rmtree(state_dir, ignore_errors=True)
        state_dir.mkdir(parents=True)
        write_json_atomic(state_dir / "run.json", run)
        (state_dir / "history.jsonl").write_text("")
    _barrier(world)

    net = TaskLoss(task, model, pos_weight)
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)
    from tqdm import tqdm

    bar = tqdm(total=total, initial=step, desc=f"train {arch}", unit="step", disable=not progress or rank != 0, file=sys.stderr)
    t0 = time.perf_counter()
    samples_seen, data_s, step_s = 0, 0.0, 0.0
    metric, mode = task.primary
    for epoch in range(start_epoch, cfg.epochs):
        if step >= total:
            break
        model.train()
        perm = np.random.default_rng([cfg.seed, epoch]).permutation(n)
        torch.manual_seed(cfg.seed * 100_003 + epoch)
        epoch_losses = []
        for s in range(steps_per_epoch):
            if step >= total:
                break
            idx = perm[s * batch:(s + 1) * batch][rank::world]
            for g in opt.param_groups:
                g["lr"] = _lr(cfg, step, total)
            t_step = time.perf_counter()
            inputs = task.batch(train_set, idx)
            data_s += time.perf_counter() - t_step
            loss = net(inputs)
            opt.zero_grad()
            loss.backward()
            opt.step()
            step_s += time.perf_counter() - t_step
            step += 1
            samples_seen += batch
            epoch_losses.append(loss.item())
            losses.append(loss.item())
            bar.update(1)
            if step % 10 == 0:
                bar.set_postfix(loss=f"{np.mean(losses[-10:]):.3f}", epoch=epoch)
        model.eval()
        if rank == 0:
            rec = {"epoch": epoch, "step": step, "train_loss": float(np.mean(epoch_losses)), "lr": _lr(cfg, step, total)}
            if val_set is not None:
                rec["val"] = task.evaluate(model, val_set)
                share = rec["val"].get("predicted_positive_rate")
                if share in (0.0, 1.0):  # one class for every validation sample: collapsed to the prior
                    rec["collapsed"] = True
                    bar.write(f"train {arch}: warning: epoch {epoch}: every validation prediction is "
                              f"{'positive' if share else 'negative'} (lr {cfg.lr:g}); if later epochs say the same, the "
                              "network has collapsed to the class prior, and a lower --lr avoids that (README.md, Training "
                              "stability)", file=sys.stderr)
            score = rec["val"][metric] if "val" in rec else -step if mode == "min" else step
            improved = _better(score, best, mode)
            if improved:
                best = score
                _save_state(state_dir / "best", model, opt, {"epoch": epoch + 1, "step": step, "best": best, "losses": losses})
            rec["best"] = improved
            history.append(rec)
            with open(state_dir / "history.jsonl", "a") as f:
                f.write(json.dumps(rec, sort_keys=True) + "\n")
            _save_state(state_dir / "last", model, opt, {"epoch": epoch + 1, "step": step, "best": best, "losses": losses})
        _barrier(world)
    bar.close()
    wall = time.perf_counter() - t0
    if rank != 0:
        _barrier(world)
        return {}

    task.device = torch.device("cpu")  # the final metrics: on the CPU, like every later use of the checkpoint
    best_model = create_model(arch, **overrides)
    best_dir = _state_path(state_dir, "best")
    best_model.load_state_dict(load_file(str(best_dir / "model.safetensors")))
    best_model.eval()
    best_epoch = json.loads((best_dir / "state.json").read_text())["epoch"] - 1
    metrics = {"best_epoch": best_epoch, "epochs_run": len(history), "steps": step,
               "train_loss_first10": float(np.mean(losses[:10])), "train_loss_last10": float(np.mean(losses[-10:])),
               "train": task.evaluate(best_model, train_set), "history": history, "loss_curve": losses,
               "samples_per_s": samples_seen / wall if wall > 0 else 0.0, "wall_s": wall, "load_s": load_s,
               "budget": _budget(wall, world, device),
               # the share of the training steps' time spent assembling batches (the rest: forward, backward, update)
               "data_wait_share": data_s / step_s if step_s > 0 else 0.0}
    fitted = None  # a decision setting fitted on the validation clutters that the checkpoint carries (Task.calibrate)
    if val_set is not None:
        rel = task.relation_probabilities(best_model, val_set)
        if rel is None:
            metrics["val"] = task.evaluate(best_model, val_set)
            fitted = task.calibrate(best_model, val_set)
            if fitted is not None:
                metrics["calibration"] = fitted
        else:  # one prediction pass: the metrics at 0.5 and the threshold that fits the validation clutters best
            metrics["val"] = relation_metrics(*rel, task.relation_groups(val_set))
            metrics["calibration"] = calibrate_relation_threshold(*rel)
    calibrated = task.calibrated(best_model, fitted) if fitted is not None else None  # the checkpoint carries it
    if has_test:
        test_set = task.load_all(dss, "test")
        metrics.update(_test_metrics(task, best_model, calibrated, test_set, metrics.get("calibration")))
        if len(dss) > 1:  # a union: each dataset's held-out split on its own too (its keys carry the dataset's ref)
            part_of = np.array([str(k).split("/", 1)[0] for k in test_set["keys"]])
            metrics["test_by_data"] = {d.ref: _test_metrics(task, best_model, calibrated, task.subset(test_set, part_of == d.ref),
                                                            metrics.get("calibration")) for d in dss}
    if calibrated is not None:
        best_model = calibrated
    training = {**{k: v for k, v in run.items() if k not in ("arch", "model")}}
    save_checkpoint(best_model, out, training, metrics)
    _barrier(world)
    return metrics


__all__ = ["TrainConfig", "train", "classification_metrics", "STATE_SUFFIX", "CONFIG"]
