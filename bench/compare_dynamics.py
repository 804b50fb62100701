"""Two local dynamics checkpoints on the same held-out pairs, with the paired difference.

    .venv/bin/python bench/compare_dynamics.py ldp-particle.kitchen ldp-object.kitchen --data kitchen-dynamics@1.2.0 --store runs/store

A checkpoint is a zoo name or a checkpoint folder. Both are scored on the same pairs of the split
(the pairs adjacent in the observation, unless both are all-pairs models), at the 0.5 cutoff their
cards' test accuracy uses. Prints each one's accuracy and the paired difference A - B in
correctness, with 95% CIs from a bootstrap over whole clutters (a clutter's pairs share its pile),
and McNemar's exact p over the pairs on which they disagree.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from clutterbench.common.stats import cluster_bootstrap, mcnemar_exact
from clutterbench.datasets.manifest import DatasetError
from clutterbench.datasets.registry import open_dataset
from clutterbench.zoo.checkpoint import CheckpointError, load_checkpoint
from clutterbench.zoo.tasks import task_for


def correctness(ref: str, ds, split: str) -> tuple[np.ndarray, list[str], np.ndarray, str]:
    """Per-pair correctness (1/0) of one checkpoint on the split, the pair keys, each pair's clutter,
    and the checkpoint's architecture."""
    model = load_checkpoint(ref)
    task = task_for(model)
    if task.role != "dynamics":
        raise ValueError(f"{ref} is a {task.role} checkpoint ({model.arch}); expected a dynamics one (ldp-particle, ldp-object, allpairs)")
    data = task.load(ds, split)
    pred = task.predict(model, data) >= 0.5
    return (pred == (data["moved"] > 0.5)).astype(float), list(data["keys"]), task.relation_groups(data), model.arch


def ci(iv, sign: str = "") -> str:
    """`[low, high]`, or why there is none (a bootstrap over one clutter has no spread)."""
    if iv.bounds() is None:
        return f"(no CI: {iv.n} clutter{'s' if iv.n != 1 else ''})"
    return f"[{iv.low:{sign}.{4 if sign else 3}f}, {iv.high:{sign}.{4 if sign else 3}f}]"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", help="checkpoint A: a zoo name (ldp-particle.kitchen) or a checkpoint folder")
    ap.add_argument("b", help="checkpoint B, scored on the same pairs")
    ap.add_argument("--data", required=True, help="dynamics dataset NAME@VERSION")
    ap.add_argument("--store", default=None, help="dataset store (default: the user cache)")
    ap.add_argument("--split", default="test", help="split to score (default: test)")
    args = ap.parse_args(argv)
    try:
        ds = open_dataset(args.data, store=args.store)
        if ds.kind != "dynamics":
            raise ValueError(f"{args.data} holds {ds.kind} records, expected a dynamics dataset")
        if args.split not in ds.manifest["splits"]:
            raise ValueError(f"{args.data} has no split {args.split!r}; its splits: {', '.join(sorted(ds.manifest['splits']))}")
        ca, keys_a, clutters, arch_a = correctness(args.a, ds, args.split)
        cb, keys_b, _, arch_b = correctness(args.b, ds, args.split)
    except (ValueError, CheckpointError, DatasetError) as e:
        print(f"compare_dynamics.py: error: {e}", file=sys.stderr)
        return 2
    if keys_a != keys_b:
        print(f"compare_dynamics.py: error: {args.a} ({arch_a}) and {args.b} ({arch_b}) are scored on different pairs "
              f"({len(keys_a)} against {len(keys_b)}); compare two adjacent-pair models or two all-pairs models", file=sys.stderr)
        return 2
    ia, ib, d = cluster_bootstrap(ca, clutters), cluster_bootstrap(cb, clutters), cluster_bootstrap(ca - cb, clutters)
    wins, losses = int(((ca == 1) & (cb == 0)).sum()), int(((cb == 1) & (ca == 0)).sum())
    print(f"{args.data} {args.split}: {len(ca):,} pairs of {ia.n} clutters")
    print("| checkpoint | accuracy [95% CI over clutters] |\n|---|---|")
    print(f"| {args.a} | {ia.mean:.3f} {ci(ia)} |")
    print(f"| {args.b} | {ib.mean:.3f} {ci(ib)} |")
    print(f"paired A - B: {d.mean:+.4f} {ci(d, '+')}; A right where B wrong {wins:,}, the reverse {losses:,}, "
          f"McNemar p = {mcnemar_exact(wins, losses):.2g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
