"""How much of a grasps dataset's ranking ceiling would a perfect ranking keep? Every clear candidate
of each test object with two or more of them is rolled out again with its grasp point moved
``--shift`` along the approach (1 µm by default: the same grasp as far as any planner can tell), and
the candidate that the dataset's own labels call best (safe, then held, then the planner's order) is
scored on that second rollout, against the first clear candidate on the same rollout. The ranking
ceiling of ``grasp_report.py`` takes the best of several chaotic outcomes; this is what choosing the
labelled-best grasp again gives. 95% bootstrap CIs over piles. (The records keep the grasp in float32,
so ``--shift 0`` replays a grasp some 10 nm from the labelled one: a perturbation too.)

    .venv/bin/python scripts/experiments/ranking_chaos.py sundries-grasps@1.4.0 [--store runs/store] [--piles 80] [--workers 2]

Deterministic: the same dataset, piles and shift give the same figures. Exploratory.
"""

from __future__ import annotations

import argparse
import collections
import sys

from _leaves import open_pile_grasps


def _replay(job):
    """The replayed (held, safe) of each of one pile's candidates: job = (clutter record, candidates, shift, gripper)."""
    from clutterbench.datagen.clutter import ClutterSpec
    from clutterbench.datagen.gripper import GRASPS, grasp_rollout

    clutter, cands, shift, gripper = job
    spec = ClutterSpec.from_json(clutter["json"]["clutter"])
    geoms, out = spec.geometries(), {}
    for key, (obj, point, rot, opening) in cands.items():
        r = grasp_rollout(geoms, spec.poses, obj, point + rot[:, 2] * shift, rot, cfg=GRASPS[gripper], opening=opening)
        out[key] = (bool(r.success), bool(r.success and not r.moved.any()))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("data", help="a grasps dataset of pile candidates (gripper 2 on), NAME@VERSION")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    p.add_argument("--piles", type=int, help="the first N test piles of the dataset (default all)")
    p.add_argument("--shift", type=float, default=1e-6, help="m the grasp point moves along the approach (default 1e-6)")
    p.add_argument("--workers", type=int, default=1, help="processes (default 1; the same figures for any count)")
    a = p.parse_args(argv)
    if a.piles is not None and a.piles < 1:
        p.error(f"--piles {a.piles}: expected a positive number of piles")
    if a.workers < 1:
        p.error(f"--workers {a.workers}: expected at least 1")

    import multiprocessing

    import numpy as np

    from clutterbench.common.stats import cluster_bootstrap
    from clutterbench.datasets.reader import read_samples
    from clutterbench.datasets.registry import DatasetError

    try:
        ds, clutters, gripper = open_pile_grasps(a.data, a.store)
    except (DatasetError, ValueError, KeyError) as e:
        print(f"ranking_chaos: error: {e}", file=sys.stderr)
        return 2

    by_obj = collections.defaultdict(list)  # (pile, object) -> [(index, held, safe, record key, point, rot, opening)]
    for r in read_samples(ds.shards("grasps", "test")):
        j = r["json"]
        if j.get("cloud_hits", 0) == 0:
            by_obj[(r["__key__"].split("_", 1)[0], j["object"])].append(
                (j["index"], bool(j["success"]), bool(j["safe"]), r["__key__"], r["point.npy"].astype(float),
                 r["rotation.npy"].astype(float), float(j["opening"])))
    piles = set(sorted({pile for pile, _ in by_obj})[:a.piles])
    objs = {k: sorted(v) for k, v in sorted(by_obj.items()) if k[0] in piles and len(v) >= 2}
    of_pile = collections.defaultdict(dict)  # pile -> {record key: (object, point, rot, opening)}
    for (pile, o), v in objs.items():
        of_pile[pile].update({x[3]: (o, x[4], x[5], x[6]) for x in v})
    jobs = [(c, of_pile[c["__key__"]], a.shift, gripper)
            for c in read_samples(clutters.shards("clutters", "test")) if c["__key__"] in of_pile]
    print(f"{a.data}: replaying {sum(len(j[1]) for j in jobs)} clear candidates of {len(objs)} objects with two or more "
          f"({len(jobs)} test piles), grasp points moved {a.shift:g} m along the approach", file=sys.stderr)
    replay = {}
    with multiprocessing.get_context("spawn").Pool(a.workers) as pool:
        for n, out in enumerate(pool.imap(_replay, jobs), 1):
            replay.update(out)
            print(f"  {n}/{len(jobs)} piles", file=sys.stderr, end="\r")
    print(file=sys.stderr)

    same = [(x[1], x[2]) == replay[x[3]] for v in objs.values() for x in v]
    groups = [pile for pile, _ in objs]
    # per object, (held, safe) of: the first clear candidate's label, the best label, the first
    # replayed, the labelled-best replayed, the best replayed
    picks = {"first, labelled": [], "best, labelled": [], "first, replayed": [], "labelled best, replayed": [],
             "best, replayed": []}
    for v in objs.values():
        first, best = v[0], max(v, key=lambda x: (x[2], x[1], -x[0]))
        picks["first, labelled"].append(first[1:3])
        picks["best, labelled"].append((any(x[1] for x in v), any(x[2] for x in v)))
        picks["first, replayed"].append(replay[first[3]])
        picks["labelled best, replayed"].append(replay[best[3]])
        picks["best, replayed"].append(tuple(any(replay[x[3]][i] for x in v) for i in (0, 1)))
    print(f"{len(objs)} objects with 2+ clear candidates in {len(set(groups))} piles; the replay repeats "
          f"{sum(same)} of {len(same)} candidates' (held, safe)\n")
    print("| what | held | safe |\n|---|---|---|")

    def ci(values, fmt):
        iv = cluster_bootstrap(np.asarray(values, float), groups)
        return f"{iv.mean:{fmt}} [{iv.low:{fmt}}, {iv.high:{fmt}}]"

    for name, rs in picks.items():
        print(f"| {name} | {ci([r[0] for r in rs], '.3f')} | {ci([r[1] for r in rs], '.3f')} |")
    for i, what in enumerate(("held", "safe")):
        d = [float(b[i]) - float(f[i]) for b, f in zip(picks["labelled best, replayed"], picks["first, replayed"])]
        print(f"\nlabelled best − first, both replayed, {what}: {ci(d, '+.3f')}", end="")
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
