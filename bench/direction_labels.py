"""One direction checkpoint scored on the labels of several directions datasets of the same clutters.

    .venv/bin/python bench/direction_labels.py direction-corridor.kitchen kitchen-directions@1.2.0 kitchen-directions@1.0.0 --store runs/store --first 80

Whether a predictor's gain over always-up depends on the retrieval step its labels were made with:
the same checkpoint, at its own up margin, on each dataset's split (its first N clutters, so that
releases of different sizes cover the same piles). Prints direction success on the leaves (what
the solver retrieves) and on all objects, beside always-up, with the paired gain; 95% CIs from a
bootstrap over whole clutters, as in the checkpoint's card.
"""

from __future__ import annotations

import argparse
import sys

from compare_dynamics import open_split  # bench/ is the script's own folder

from clutterbench.datasets.manifest import DatasetError
from clutterbench.zoo.checkpoint import CheckpointError, load_checkpoint
from clutterbench.zoo.tasks import task_for


def cell(r: dict, name: str, sign: str = "") -> str:
    """A metric of :meth:`DirectionTask.evaluate` with its interval (``<name>_ci``, None where there is none)."""
    lo_hi = r.get(name + "_ci")
    mean = f"{r[name]:{sign}.3f}"
    return f"{mean} [{lo_hi[0]:{sign}.3f}, {lo_hi[1]:{sign}.3f}]" if lo_hi else mean


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="a direction checkpoint: a zoo name (direction-corridor.kitchen) or a folder")
    ap.add_argument("data", nargs="+", help="directions datasets NAME@VERSION to score it on")
    ap.add_argument("--store", default=None, help="dataset store (default: the user cache)")
    ap.add_argument("--split", default="test", help="split to score (default: test)")
    ap.add_argument("--first", type=int, default=None, help="score only the split's first N clutters")
    args = ap.parse_args(argv)
    if args.first is not None and args.first < 1:
        print(f"direction_labels.py: error: --first {args.first}: expected a positive number of clutters", file=sys.stderr)
        return 2
    rows = []
    try:
        model = load_checkpoint(args.checkpoint)
        task = task_for(model)
        if task.role != "direction":
            raise ValueError(f"{args.checkpoint} is a {task.role} checkpoint ({model.arch}); expected a direction one")
        for ref in args.data:
            ds = open_split(ref, "directions", args.store, args.split)
            data = task.load(ds, args.split)
            if args.first is not None:
                have = len(set(task.relation_groups(data)))
                if args.first > have:
                    raise ValueError(f"--first {args.first} is more than the {have} clutters of {ref}'s {args.split} split")
                data = task.first_clutters(data, args.first, ref)
            rows.append((ref, task.evaluate(model, data)))
    except (ValueError, CheckpointError, DatasetError) as e:
        print(f"direction_labels.py: error: {e}", file=sys.stderr)
        return 2
    print(f"{args.checkpoint} (up margin {model.config.up_margin}) on the {args.split} split"
          + (f"'s first {args.first} clutters" if args.first else ""))
    print("| dataset | leaves | leaf success | always-up | gain over up | all objects | always-up |\n|---|---|---|---|---|---|---|")
    for ref, r in rows:
        print(f"| {ref} | {r['leaf_samples']} of {r.get('leaf_clutters', 0)} clutters | {cell(r, 'leaf_direction_success')} | "
              f"{cell(r, 'leaf_up_direction_success')} | {cell(r, 'leaf_gain_over_up', '+')} | "
              f"{r['direction_success']:.3f} | {r['up_direction_success']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
