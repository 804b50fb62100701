"""Two local dynamics checkpoints on the same held-out pairs, with the paired difference.

    .venv/bin/python bench/compare_dynamics.py ldp-particle.kitchen ldp-object.kitchen --data kitchen-dynamics@1.2.0 --store runs/store

A checkpoint is a zoo name or a checkpoint folder. Both are scored on the same pairs of the split
(the pairs adjacent in the observation, unless both are all-pairs models), at the 0.5 cutoff their
cards' test accuracy uses. Prints each one's accuracy and the paired difference A - B in
correctness, with 95% CIs from a bootstrap over whole clutters (a clutter's pairs share its pile),
and McNemar's exact p over the pairs on which they disagree.

`--by-movement` also splits the pairs by how far the neighbour moved against the dataset's movement
thresholds (the larger of translation / its threshold and rotation / its threshold: below 1 it did
not count as moved), with each checkpoint's accuracy per band: whether the errors sit at the
threshold, where the label is a near thing, or among clear cases.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from clutterbench.common.stats import cluster_bootstrap, mcnemar_exact
from clutterbench.datasets.manifest import DatasetError
from clutterbench.datasets.reader import read_samples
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


def pair_arguments(ap: argparse.ArgumentParser, example: str, kind: str, items: str) -> None:
    """The two checkpoints, the dataset and its split: the arguments of every paired comparison."""
    ap.add_argument("a", help=f"checkpoint A: a zoo name ({example}) or a checkpoint folder")
    ap.add_argument("b", help=f"checkpoint B, scored on the same {items}")
    ap.add_argument("--data", required=True, help=f"{kind} dataset NAME@VERSION")
    ap.add_argument("--store", default=None, help="dataset store (default: the user cache)")
    ap.add_argument("--split", default="test", help="split to score (default: test)")


def open_split(ref: str, kind: str, store: str | None, split: str):
    """The dataset ``ref``, checked to hold ``kind`` records and the ``split``; ValueError or DatasetError if not."""
    ds = open_dataset(ref, store=store)
    if ds.kind != kind:
        raise ValueError(f"{ref} holds {ds.kind} records, expected a {kind} dataset")
    if split not in ds.manifest["splits"]:
        raise ValueError(f"{ref} has no split {split!r}; its splits: {', '.join(sorted(ds.manifest['splits']))}")
    return ds


# bands of movement / threshold (1 = the threshold)
BANDS = (0.0, 0.1, 0.3, 0.5, 0.8, 1.0, 1.25, 2.0, 4.0, 10.0, float("inf"))


def movement_ratio(ds, split: str, keys: list[str]) -> np.ndarray:
    """Per pair: the larger of the neighbour's translation and rotation, each over its threshold."""
    th = ds.manifest["thresholds"]
    meta = {s["__key__"]: s["json"] for s in read_samples(ds.shards("dynamics", split), fields=["json"])}
    return np.array([max(meta[k]["translation"] / th["translation"], meta[k]["rotation"] / th["rotation"]) for k in keys])


def print_by_movement(ratio: np.ndarray, clutters: np.ndarray, named: list[tuple[str, np.ndarray]]) -> None:
    print("\n| moved / threshold | pairs | share | " + " | ".join(f"{n} accuracy [95% CI]" for n, _ in named) + " |")
    print("|---|---|---|" + "---|" * len(named))
    for lo, hi in zip(BANDS[:-1], BANDS[1:]):
        m = (ratio >= lo) & (ratio < hi)
        if not m.any():
            continue
        cells = [f"{iv.mean:.3f} {ci(iv)}" for iv in (cluster_bootstrap(c[m], clutters[m]) for _, c in named)]
        print(f"| {lo:g}–{hi:g} | {int(m.sum()):,} | {m.mean():.3f} | " + " | ".join(cells) + " |")
    near = (ratio >= 0.5) & (ratio < 2.0)
    print(f"within 0.5–2x of the threshold: {near.mean():.3f} of the pairs; accuracy on the others: "
          + ", ".join(f"{n} {c[~near].mean():.3f}" for n, c in named))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    pair_arguments(ap, "ldp-particle.kitchen", "dynamics", "pairs")
    ap.add_argument("--by-movement", action="store_true", help="also: accuracy per band of how far the neighbour moved")
    args = ap.parse_args(argv)
    try:
        ds = open_split(args.data, "dynamics", args.store, args.split)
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
    if args.by_movement:
        print_by_movement(movement_ratio(ds, args.split, keys_a), clutters, [(args.a, ca), (args.b, cb)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
