"""Two direction checkpoints on the same held-out objects, with the paired difference.

    .venv/bin/python bench/compare_directions.py direction-corridor.all direction-corridor.kitchen --data kitchen-directions@1.2.0 --store runs/store

A checkpoint is a zoo name or a checkpoint folder; each chooses by its own rule (its calibrated up
margin, as the evaluator uses it). Both are scored on the same objects of the split: the leaves of
the ground-truth graph (what the solver retrieves) and all visible objects. Prints each one's
direction success, always-up's, and the paired difference A - B, with 95% CIs from a bootstrap over
whole clutters (an object's directions share its pile), and McNemar's exact p over the objects on
which they disagree.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from compare_dynamics import ci, open_split, pair_arguments  # bench/ is the script's own folder

from clutterbench.common.stats import cluster_bootstrap, mcnemar_exact
from clutterbench.datasets.manifest import DatasetError
from clutterbench.zoo.checkpoint import CheckpointError, load_checkpoint
from clutterbench.zoo.tasks import task_for


def successes(ref: str, ds, split: str) -> tuple[np.ndarray, np.ndarray, dict]:
    """Per object: the checkpoint's direction success and always-up's, and the split as it read it."""
    model = load_checkpoint(ref)
    task = task_for(model)
    if task.role != "direction":
        raise ValueError(f"{ref} is a {task.role} checkpoint ({model.arch}); expected a direction one "
                         "(direction-cvae, direction-corridor)")
    data = task.load(ds, split)
    chosen, up = task.successes(model, data)
    return chosen, up, data


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    pair_arguments(ap, "direction-corridor.all", "directions", "objects")
    args = ap.parse_args(argv)
    try:
        ds = open_split(args.data, "directions", args.store, args.split)
        ca, up, data = successes(args.a, ds, args.split)
        cb, _, data_b = successes(args.b, ds, args.split)
        if list(data["keys"]) != list(data_b["keys"]):
            raise ValueError(f"{args.a} and {args.b} read different objects of {args.data} ({len(ca)} against {len(cb)})")
    except (ValueError, CheckpointError, DatasetError) as e:
        print(f"compare_directions.py: error: {e}", file=sys.stderr)
        return 2
    print(f"{args.data} {args.split}: {len(ca):,} visible objects of {len(np.unique(data['scene']))} clutters, "
          f"{int(data['leaf'].sum()):,} of them leaves")
    print(f"| objects | n | {args.a} | {args.b} | always up | A - B, paired | A right where B wrong / the reverse | McNemar p |")
    print("|---|---|---|---|---|---|---|---|")
    for name, sel in (("leaves", data["leaf"]), ("all visible", np.ones(len(ca), bool))):
        if not sel.any():
            continue
        g = data["scene"][sel]
        ia, ib, iu = (cluster_bootstrap(v[sel], g) for v in (ca, cb, up))
        d = cluster_bootstrap(ca[sel] - cb[sel], g)
        wins, losses = int(((ca == 1) & (cb == 0) & sel).sum()), int(((cb == 1) & (ca == 0) & sel).sum())
        print(f"| {name} | {int(sel.sum()):,} | {ia.mean:.3f} {ci(ia)} | {ib.mean:.3f} {ci(ib)} | {iu.mean:.3f} {ci(iu)} | "
              f"{d.mean:+.4f} {ci(d, '+')} | {wins:,} / {losses:,} | {mcnemar_exact(wins, losses):.2g} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
