"""Training stability: does an architecture leave the class prior, per learning rate and seed?

    .venv/bin/python scripts/stability_sweep.py --arch ldp-particle --data desk-dynamics@0.0.1 --store /tmp/benchstore \
        [--lrs 3e-3,1e-3,3e-4] [--seeds 0,1,2] [--epochs 2] [--val-fraction 0.3] [--set KEY=VALUE ...] [--out runs/stability]

Every (lr, seed) point is an ordinary training run (``clutterbench.zoo.train.train``) into
``<out>/<arch>/lr<lr>-s<seed>``; a finished one is read back, an interrupted one resumes from its
last epoch. A run has *collapsed* in an epoch when every validation prediction falls in one class
(the trainer flags the epoch and warns). Writes ``<out>/<arch>/sweep.csv`` and ``sweep.md``: per
run, the epochs that collapsed, the last epoch's validation accuracy and predicted-positive share,
the held-out test accuracy (best epoch) with its 95% Wilson interval over pairs, and, for PointNet++
models, the share of dead channels per level of the last weights (a channel <= 0 at every point of 64
test pairs): where a collapse starts.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def run_point(arch: str, data: str, store: str | None, out: Path, lr: float, seed: int, epochs: int, val_fraction: float,
              overrides: dict, progress: bool) -> dict:
    from clutterbench.zoo.train import STATE_SUFFIX, TrainConfig, train

    ck = out / f"lr{lr:g}-s{seed}"
    if (ck / "metrics.json").is_file():
        return json.loads((ck / "metrics.json").read_text())
    state = ck.with_name(ck.name + STATE_SUFFIX)
    resume = (state / "last").is_dir() or (state / "last.old").is_dir()
    ck.parent.mkdir(parents=True, exist_ok=True)
    cfg = TrainConfig(epochs=epochs, lr=lr, seed=seed, val_fraction=val_fraction)
    return train(arch, data, ck, cfg, overrides, progress=progress, store=store, resume=resume)


def probe_batch(arch: str, data: str, store: str | None, overrides: dict, samples: int = 64) -> dict:
    """The first ``samples`` test pairs of ``data`` as one batch, for :func:`level_stats` (read once per sweep)."""
    import numpy as np

    from clutterbench.datasets.registry import open_dataset
    from clutterbench.models import create_model
    from clutterbench.zoo.tasks import task_for

    task = task_for(create_model(arch, **overrides))
    test = task.load(open_dataset(data, store=store), "test")
    return task.batch(test, np.arange(min(samples, task.size(test))))


def level_stats(arch: str, run: Path, batch: dict) -> str:
    """Where a PointNet++ model's features died: per level of the run's *last* weights (not the
    best epoch's), the share of channels that are <= 0 at every point of ``batch``.
    Empty for models without a PointNet++ segmentation backbone."""
    import torch
    from safetensors.torch import load_file

    from clutterbench.models import create_model
    from clutterbench.zoo.tasks import task_for
    from clutterbench.zoo.train import STATE_SUFFIX

    cfg = json.loads((run / "config.json").read_text())
    model = create_model(arch, **cfg["model"])
    backbone = getattr(model, "backbone", None)
    if backbone is None or not hasattr(backbone, "fp"):
        return ""
    state = run.with_name(run.name + STATE_SUFFIX)
    last = state / "last" if (state / "last").is_dir() else state / "last.old"
    model.load_state_dict(load_file(str(last / "model.safetensors")))
    levels = [(f"sa{i}", m) for i, m in enumerate(backbone.encoder.sa)] + [("global", backbone.encoder.global_sa)]
    levels += [(f"fp{i}", m) for i, m in enumerate(backbone.fp)]
    outs, hooks = {}, []
    for name, mod in levels:
        hooks.append(mod.register_forward_hook(lambda _m, _i, o, name=name: outs.__setitem__(name, o[1] if isinstance(o, tuple) else o)))
    with torch.no_grad():
        model.eval()
        task_for(model).loss(model, batch)
    for h in hooks:
        h.remove()
    return " ".join(f"{name} {float((outs[name].amax(dim=(0, 1)) <= 0).float().mean()):.2f}" for name, _ in levels)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--arch", default="ldp-particle")
    p.add_argument("--data", required=True, help="a dynamics or graph dataset NAME@VERSION")
    p.add_argument("--store")
    p.add_argument("--lrs", type=_floats, default=[3e-3, 1e-3, 3e-4])
    p.add_argument("--seeds", type=_ints, default=[0, 1, 2])
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--val-fraction", type=float, default=0.3)
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="model config override, as in `clutterbench train`")
    p.add_argument("--out", default="runs/stability")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    from clutterbench.cli import _parse_overrides
    from clutterbench.datasets.manifest import write_text_atomic
    from clutterbench.common.stats import wilson

    overrides = _parse_overrides(a.set)
    out = Path(a.out) / a.arch
    batch = probe_batch(a.arch, a.data, a.store, overrides)
    rows = []
    for lr in a.lrs:
        for seed in a.seeds:
            m = run_point(a.arch, a.data, a.store, out, lr, seed, a.epochs, a.val_fraction, overrides, not a.quiet)
            last = m["history"][-1]["val"] if m["history"] and "val" in m["history"][-1] else {}
            test = m.get("test", {})
            lo, hi = wilson(test.get("accuracy", 0.0), test.get("samples", 0))
            rows.append({"lr": lr, "seed": seed, "epochs": len(m["history"]),
                         "collapsed_epochs": " ".join(str(h["epoch"]) for h in m["history"] if h.get("collapsed")) or "-",
                         "val_accuracy": round(last.get("accuracy", float("nan")), 3),
                         "val_predicted_positive": round(last.get("predicted_positive_rate", float("nan")), 3),
                         "test_accuracy": round(test.get("accuracy", float("nan")), 3), "test_lo": round(lo, 3), "test_hi": round(hi, 3),
                         "test_samples": test.get("samples", 0),
                         "dead_channels": level_stats(a.arch, out / f"lr{lr:g}-s{seed}", batch)})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_text_atomic(out / "sweep.csv", buf.getvalue())
    md = ["| lr | seed | collapsed epochs | val accuracy | val predicted positive | test accuracy [95% CI] (n) | dead channels, last weights |",
          "|---|---|---|---|---|---|---|"]
    md += [f"| {r['lr']:g} | {r['seed']} | {r['collapsed_epochs']} | {r['val_accuracy']:.3f} | {r['val_predicted_positive']:.3f} | "
           f"{r['test_accuracy']:.3f} [{r['test_lo']:.3f}, {r['test_hi']:.3f}] ({r['test_samples']}) | {r['dead_channels']} |" for r in rows]
    write_text_atomic(out / "sweep.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
