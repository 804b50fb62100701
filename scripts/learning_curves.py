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
per N) and the held-out metric against N, with 95% Wilson intervals over the test samples.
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
        y = [r["test"] for r in runs]
        lo = [r["test"] - r["test_lo"] for r in runs]
        hi = [r["test_hi"] - r["test"] for r in runs]
        ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3)
        ax.set_xscale("log", base=2)
        ax.set_xticks(x, [str(v) for v in x])
        ax.set(xlabel="training clutters", ylabel=f"held-out {metric}", title=f"{arch}: held-out {metric} (95% Wilson CI)")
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
            test = m.get("test", {})
            t, k = float(test.get(metric, float("nan"))), int(test.get("samples", 0))
            lo, hi = wilson(t, k) if k else (float("nan"), float("nan"))
            rows.append({"arch": arch, "clutters": n, "metric": metric,
                         "val_curve": [e["val"][metric] for e in m["history"] if "val" in e],
                         "best_epoch": m["best_epoch"], "test": t, "test_lo": lo, "test_hi": hi, "test_samples": k,
                         "wall_s": m.get("wall_s")})
            print(f"{arch} n={n}: held-out {metric} {t:.3f} [{lo:.3f}, {hi:.3f}] (n={k}), best epoch {m['best_epoch'] + 1}",
                  file=sys.stderr)
    write_json_atomic(out / "curves.json", {"data": a.data, "config": cfg_kw, "overrides": overrides, "runs": rows})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["arch", "clutters", "metric", "best_epoch", "test", "test_ci_lo", "test_ci_hi", "test_samples", "val_by_epoch"])
    for r in rows:
        w.writerow([r["arch"], r["clutters"], r["metric"], r["best_epoch"], r["test"], r["test_lo"], r["test_hi"], r["test_samples"],
                    " ".join(f"{v:.4f}" for v in r["val_curve"])])
    write_text_atomic(out / "curves.csv", buf.getvalue())
    for path in plots(rows, out):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
