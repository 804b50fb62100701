"""Learning curves: held-out accuracy against epochs and against the number of training clutters.

    .venv/bin/python scripts/learning_curves.py --archs ldp-particle,ldp-object --data desk-dynamics@1.0.0 \
        [--store runs/store] [--clutters 10,20,40,80] [--epochs 20] [--out runs/curves/desk] [--device cpu]

Every (architecture, N) run is an ordinary `clutterbench train` run with ``--train-clutters N`` into
``<out>/<arch>/n<N>``: a finished checkpoint is read back, an interrupted one resumes exactly from
its last epoch, so the whole sweep can be killed and restarted, across sessions too. The validation
clutters are the same for every N (a hash of the clutter key picks them), and the dataset's test
split is scored once per run at the end.

Writes ``<out>/curves.json`` (per run: the validation metric per epoch, the held-out test metrics),
``<out>/curves.csv`` and two PNGs per architecture: the validation metric against epochs (one line
per N) and the held-out metric against N, with 95% intervals (the task's over whole clutters where
it gives them, else Wilson's over the test samples). For direction predictors the second PNG also
shows the leaves, always-up on both, and both at the checkpoint's calibrated up margin.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

METRIC = {"dynamics": "accuracy", "graph": "accuracy", "direction": "direction_success", "affordance": "safe_f1",
          "policy": "target_direction_success"}


def run_one(arch: str, data: str, store: str | None, n: int, out: Path, cfg_kw: dict, overrides: dict, progress: bool) -> dict:
    """Train (or resume, or read back) one point of the curve; returns its metrics."""
    from clutterbench.zoo.train import STATE_SUFFIX, TrainConfig, train

    ck = out / arch / f"n{n:03d}"
    if (ck / "metrics.json").is_file():
        return json.loads((ck / "metrics.json").read_text())
    state = ck.with_name(ck.name + STATE_SUFFIX)
    resume = (state / "last").is_dir() or (state / "last.old").is_dir()
    ck.parent.mkdir(parents=True, exist_ok=True)
    return train(arch, data, ck, TrainConfig(train_clutters=n, **cfg_kw), overrides, progress=progress, store=store, resume=resume)


# direction predictors: (column prefix, metrics split, metric) beside the primary held-out metric
DIRECTION_EXTRA = [("test_up", "test", "up_direction_success"), ("test_leaf", "test", "leaf_direction_success"),
                   ("test_leaf_up", "test", "leaf_up_direction_success"),
                   ("calibrated", "test_calibrated", "direction_success"), ("calibrated_leaf", "test_calibrated", "leaf_direction_success")]
SERIES = {"test": "held-out", "test_up": "always up", "test_leaf": "held-out leaves", "test_leaf_up": "always up, leaves",
          "calibrated": "held-out, up margin", "calibrated_leaf": "held-out leaves, up margin"}


def held_out(name: str, split: dict, key: str, wilson) -> dict:
    """``{name, name_lo, name_hi, name_samples}``: the metric and its 95% interval, the task's own
    (over clutters) where it gives one, else Wilson's over samples."""
    t = float(split.get(key, float("nan")))
    k = int(split.get("leaf_samples" if key.startswith("leaf_") else "samples", 0))
    ci = split.get(key + "_ci")
    lo, hi = ci if isinstance(ci, list) and len(ci) == 2 else (wilson(t, k) if k else (float("nan"), float("nan")))
    return {name: t, f"{name}_lo": float(lo), f"{name}_hi": float(hi), f"{name}_samples": k}


def plots(rows: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from clutterbench.eval.report import save_png

    paths = []
    for arch in sorted({r["arch"] for r in rows}):
        runs = sorted((r for r in rows if r["arch"] == arch), key=lambda r: r["clutters"])
        metric = runs[0]["metric"]
        fig, ax = plt.subplots(figsize=(6, 4))
        for r in runs:
            ax.plot([e + 1 for e in range(len(r["val_curve"]))], r["val_curve"], marker="o", ms=3, label=f"{r['clutters']} clutters")
        ax.set(xlabel="epoch", ylabel=f"validation {metric}", title=f"{arch}: validation {metric} per epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        paths.append(save_png(fig, out / f"{arch}-epochs.png", dpi=120))
        fig, ax = plt.subplots(figsize=(6, 4))
        x = [r["clutters"] for r in runs]
        series = [k for k in SERIES if k in runs[0]]
        for j, name in enumerate(series):
            y = [r[name] for r in runs]
            err = [[r[name] - r[f"{name}_lo"] for r in runs], [r[f"{name}_hi"] - r[name] for r in runs]]
            up = "up" in name.split("_")
            ax.errorbar([v * (1 + 0.03 * (j - len(series) / 2)) for v in x], y, yerr=err, marker="o", capsize=3,
                        ls="--" if up else "-", label=SERIES[name])
        ax.set_xscale("log", base=2)
        ax.set_xticks(x, [str(v) for v in x])
        ax.set(xlabel="training clutters", ylabel=f"held-out {metric}", title=f"{arch}: held-out {metric} (95% CI)")
        if len(series) > 1:
            ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        paths.append(save_png(fig, out / f"{arch}-clutters.png", dpi=120))
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--archs", required=True, help="comma-separated architectures, e.g. ldp-particle,ldp-object")
    p.add_argument("--data", required=True, help="the training dataset NAME@VERSION (or a directory)")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    p.add_argument("--clutters", default="10,20,40,80", help="training-clutter counts (default: 10,20,40,80)")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (default: each architecture's own)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--val-fraction", type=float, default=0.1, help="share of the training clutters that validate (default: 0.1)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="model config override, as in `clutterbench train`")
    p.add_argument("--out", required=True, help="sweep folder")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    from clutterbench.cli import _parse_overrides
    from clutterbench.datasets.manifest import write_json_atomic, write_text_atomic
    from clutterbench.common.stats import wilson
    from clutterbench.models import create_model
    from clutterbench.models.roles import role_of

    try:
        sizes = sorted({int(x) for x in a.clutters.split(",") if x.strip()})
        if not sizes or sizes[0] < 1:
            raise ValueError
    except ValueError:
        p.error(f"--clutters {a.clutters!r} must be comma-separated positive integers, like 10,20,40,80")
    archs = [x.strip() for x in a.archs.split(",") if x.strip()]
    overrides = _parse_overrides(a.set)
    roles = {arch: role_of(create_model(arch, **overrides)) for arch in archs}  # bad names fail before training
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_kw = dict(epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, seed=a.seed, val_fraction=a.val_fraction, device=a.device)
    rows = []
    for arch in archs:
        metric = METRIC[roles[arch]]
        for n in sizes:
            m = run_one(arch, a.data, a.store, n, out, cfg_kw, overrides, not a.quiet)
            row = {"arch": arch, "clutters": n, "metric": metric,
                   "val_curve": [e["val"][metric] for e in m["history"] if "val" in e],
                   "best_epoch": m["best_epoch"], "wall_s": m.get("wall_s")}
            # the held-out metric, and for direction predictors also on leaves, each beside always-up, and at
            # the checkpoint's calibrated up margin
            for name, split, key in [("test", "test", metric)] + (DIRECTION_EXTRA if metric == "direction_success" else []):
                row.update(held_out(name, m.get(split, {}), key, wilson))
            rows.append(row)
            print(f"{arch} n={n}: held-out {metric} {row['test']:.3f} [{row['test_lo']:.3f}, {row['test_hi']:.3f}] "
                  f"(n={row['test_samples']}), best epoch {m['best_epoch'] + 1}", file=sys.stderr)
    write_json_atomic(out / "curves.json", {"data": a.data, "config": cfg_kw, "overrides": overrides, "runs": rows})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    extra = [k for k in SERIES if k != "test" and any(k in r for r in rows)]
    w.writerow(["arch", "clutters", "metric", "best_epoch", "test", "test_ci_lo", "test_ci_hi", "test_samples", "val_by_epoch"]
               + [c for k in extra for c in (k, f"{k}_ci_lo", f"{k}_ci_hi", f"{k}_samples")])
    for r in rows:
        w.writerow([r["arch"], r["clutters"], r["metric"], r["best_epoch"], r["test"], r["test_lo"], r["test_hi"], r["test_samples"],
                    " ".join(f"{v:.4f}" for v in r["val_curve"])]
                   + [r.get(c, "") for k in extra for c in (k, f"{k}_lo", f"{k}_hi", f"{k}_samples")])
    write_text_atomic(out / "curves.csv", buf.getvalue())
    for path in plots(rows, out):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
