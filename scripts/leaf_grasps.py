"""Grippers compared on the grasps the solver needs: each support-graph leaf of a scenario's test piles
(retrieving it along its best direction moves nothing) grasped with the first of its pile candidates
(what the analytic planner takes in episodes, clear of the cloud or not) and retrieved along that best
direction, in a scene rebuilt from the pile, by every gripper named. Prints held and safe rates per
gripper with 95% CIs from a bootstrap over whole piles, and each gripper against the first, paired on
the same leaves (McNemar's exact p), as markdown; ``--csv`` writes one row per leaf and gripper.

    .venv/bin/python scripts/leaf_grasps.py sundries --grippers 3,5 [--piles 40] [--start 0] [--store runs/store]
        [--clutters sundries-clutters@1.0.0] [--directions sundries-directions@1.2.0] [--csv runs/leaf-grasps-sundries.csv]

Deterministic: the same piles and grippers give the same figures.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time


def config(text: str):
    """The GraspConfig of ``VERSION[+FIELD=VALUE...]``: a gripper version with settings replaced
    (``hand.FIELD`` and ``retrieve.FIELD`` reach into its hand and its retrieval)."""
    import ast
    import dataclasses

    from clutterbench.datagen.gripper import GRASPS

    base, *sets = text.split("+")
    if not base.strip().isdigit() or int(base) not in GRASPS:
        raise ValueError(f"no gripper version {base!r}")
    cfg = GRASPS[int(base)]
    for item in sets:
        field, _, value = item.partition("=")
        head, _, sub = field.partition(".")
        if not hasattr(cfg, head) or (sub and not hasattr(getattr(cfg, head), sub)):
            raise ValueError(f"GraspConfig has no setting {field!r}")
        try:
            v = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise ValueError(f"{value!r} for {field} is not a number, tuple or None") from None
        cfg = dataclasses.replace(cfg, **{head: dataclasses.replace(getattr(cfg, head), **{sub: v}) if sub else v})
    return cfg


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("scenario", help="scenario: the test piles of <scenario>-clutters@1.0.0 (or --clutters)")
    from clutterbench.datagen.gripper import GRASPS

    def grippers(text: str) -> list[str]:
        out = [x.strip() for x in text.split(",")]
        for x in out:
            try:
                config(x)
            except (KeyError, ValueError, TypeError, SyntaxError) as e:
                raise argparse.ArgumentTypeError(f"{x!r}: expected a gripper version out of {sorted(GRASPS)}, optionally "
                                                 f"with +FIELD=VALUE settings of its GraspConfig ({e})") from None
        return out

    def count(text: str) -> int:
        if not text.isdigit():
            raise argparse.ArgumentTypeError(f"{text!r} is not a non-negative integer")
        return int(text)

    p.add_argument("--grippers", type=grippers, default=["3", "5"],
                   help="gripper versions, the first the reference (default 3,5); a version may carry changed settings of "
                   "its GraspConfig, e.g. 6+grip_force=40+retrieve.steps=240 (exploratory variants)")
    p.add_argument("--piles", type=count, default=40, help="test piles (default 40)")
    p.add_argument("--start", type=count, default=0, help="first test pile (default 0)")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    p.add_argument("--clutters", help="the clutters dataset of the piles (default <scenario>-clutters@1.0.0)")
    p.add_argument("--directions", help="the directions dataset whose ground-truth graphs give the leaves and their "
                   "best directions (default <scenario>-directions@1.2.0)")
    p.add_argument("--csv", help="write one row per leaf and gripper here")
    a = p.parse_args(argv)

    import numpy as np

    from clutterbench.common.stats import cluster_bootstrap, mcnemar_exact
    from clutterbench.datagen.clutter import ClutterSpec
    from clutterbench.datagen.grasp_candidates import pile_grasps
    from clutterbench.datagen.gripper import grasp_rollout
    from clutterbench.datasets.reader import read_samples
    from clutterbench.datasets.registry import DatasetError, open_dataset

    ref = a.directions or f"{a.scenario}-directions@1.2.0"
    try:
        clutters = open_dataset(a.clutters or f"{a.scenario}-clutters@1.0.0", store=a.store)
        if clutters.manifest.get("kind") != "clutters":
            raise DatasetError(f"--clutters {a.clutters} is a {clutters.manifest.get('kind')} dataset; expected a clutters dataset")
        graphs = open_dataset(ref, store=a.store)
        if graphs.manifest.get("kind") != "directions":
            raise DatasetError(f"--directions {ref} is a {graphs.manifest.get('kind')} dataset; expected a directions dataset")
    except (DatasetError, ValueError, KeyError) as e:
        print(f"leaf_grasps: error: {e}", file=sys.stderr)
        return 2
    dirs = next(iter(read_samples(graphs.shards("directions", "test"))))["directions.npy"].astype(np.float64)
    leaves = {}  # clutter -> [(object, best direction)]
    for r in read_samples(graphs.shards("graphs", "test")):
        best = r["json"]["best"]
        leaves[r["__key__"]] = [(i, dirs[best[i]]) for i, row in enumerate(r["support.npy"]) if not row.any()]
    configs = {g: config(g) for g in a.grippers}
    rows, t0 = [], time.perf_counter()
    piles = [c for k, c in enumerate(read_samples(clutters.shards("clutters", "test"))) if a.start <= k < a.start + a.piles]
    for n, c in enumerate(piles, 1):
        key = c["__key__"]
        if key not in leaves:
            print(f"leaf_grasps: error: pile {key} is not in {ref}'s test split", file=sys.stderr)
            return 2
        spec = ClutterSpec.from_json(c["json"]["clutter"])
        geoms, visible = spec.geometries(), set(c["json"]["visible"])
        for obj, d in leaves[key]:
            if obj not in visible:
                continue
            for g in a.grippers:
                cfg = configs[g]
                cands = pile_grasps(c["points.npy"], c["labels.npy"], obj, 1, cfg)
                row = {"pile": key, "object": obj, "category": spec.objects[obj].category, "gripper": g,
                       "kind": "", "cloud_hits": "", "held": False, "safe": False, "reason": "no candidate"}
                if cands:
                    cand, hits = cands[0]
                    r = grasp_rollout(geoms, spec.poses, obj, cand.point, cand.rotation, d, cfg=cfg, opening=cand.opening)
                    row.update(kind=cand.kind, cloud_hits=hits, held=bool(r.success), safe=bool(r.success and not r.moved.any()),
                               reason=r.reason)
                rows.append(row)
        print(f"[{n}/{len(piles)}] {key}: {len(leaves[key])} leaves, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    if not rows:
        print("leaf_grasps: error: no visible leaves in these piles", file=sys.stderr)
        return 2
    if a.csv:
        with open(a.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)

    def of(g: int) -> list[dict]:
        return [r for r in rows if r["gripper"] == g]

    print(f"{a.scenario}: {len(of(a.grippers[0]))} leaves of {len(piles)} test piles (from pile {a.start}), "
          f"first candidate along the best direction\n")
    print("| gripper | leaves | clear of the cloud | held | safe |\n|---|---|---|---|---|")
    for g in a.grippers:
        rs, groups = of(g), [r["pile"] for r in of(g)]
        cells = []
        for field in ("held", "safe"):
            ci = cluster_bootstrap([float(r[field]) for r in rs], groups)
            cells.append(f"{ci.mean:.3f} [{ci.low:.3f}, {ci.high:.3f}]")
        clear = np.mean([r["cloud_hits"] == 0 for r in rs])
        print(f"| {g} | {len(rs)} | {clear:.3f} | {cells[0]} | {cells[1]} |")
    if len(a.grippers) > 1:
        base = of(a.grippers[0])
        print(f"\n| gripper − {a.grippers[0]} | held | McNemar p | safe | McNemar p |\n|---|---|---|---|---|")
        for g in a.grippers[1:]:
            other, cells = of(g), []
            for field in ("held", "safe"):
                d = [float(x[field]) - float(y[field]) for x, y in zip(other, base)]
                ci = cluster_bootstrap(d, [r["pile"] for r in base])
                wins, losses = sum(x > 0 for x in d), sum(x < 0 for x in d)
                cells.append(f"{ci.mean:+.3f} [{ci.low:+.3f}, {ci.high:+.3f}] | {mcnemar_exact(wins, losses):.3g}")
            print(f"| {g} | {' | '.join(cells)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
