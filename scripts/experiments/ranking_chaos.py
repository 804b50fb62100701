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
    piles = sorted({k for k, _ in by_obj})[:a.piles]
    keep = set(piles)
    objs = {k: sorted(v) for k, v in by_obj.items() if k[0] in keep and len(v) >= 2}
    jobs = []
    for c in read_samples(clutters.shards("clutters", "test")):
        cands = {x[3]: (o, x[4], x[5], x[6]) for (pile, o), v in objs.items() if pile == c["__key__"] for x in v}
        if cands:
            jobs.append((c, cands, a.shift, gripper))
    print(f"{a.data}: replaying {sum(len(j[1]) for j in jobs)} clear candidates of {len(objs)} objects with two or more "
          f"({len(jobs)} test piles), grasp points moved {a.shift:g} m along the approach", file=sys.stderr)
    replay = {}
    with multiprocessing.get_context("spawn").Pool(a.workers) as pool:
        for n, out in enumerate(pool.imap(_replay, jobs), 1):
            replay.update(out)
            print(f"  {n}/{len(jobs)} piles", file=sys.stderr, end="\r")
    print(file=sys.stderr)

    same = [(x[1], x[2]) == replay[x[3]] for v in objs.values() for x in v]
    rows = collections.defaultdict(list)
    groups = []
    for (pile, _), v in sorted(objs.items()):
        first, best = v[0], max(v, key=lambda x: (x[2], x[1], -x[0]))
        groups.append(pile)
        for what, i in (("held", 1), ("safe", 2)):
            rows[f"first, labelled {what}"].append(first[i])
            rows[f"best, labelled {what}"].append(max(x[i] for x in v))
            rows[f"first, replayed {what}"].append(replay[first[3]][i - 1])
            rows[f"labelled best, replayed {what}"].append(replay[best[3]][i - 1])
            rows[f"best, replayed {what}"].append(max(replay[x[3]][i - 1] for x in v))
    print(f"{len(objs)} objects with 2+ clear candidates in {len(set(groups))} piles; the replay repeats "
          f"{sum(same)} of {len(same)} candidates' (held, safe)\n")
    print("| what | held | safe |\n|---|---|---|")

    def cell(name):
        iv = cluster_bootstrap(np.array(rows[name], float), groups)
        return f"{iv.mean:.3f} [{iv.low:.3f}, {iv.high:.3f}]"

    for name in ("first, labelled", "best, labelled", "first, replayed", "labelled best, replayed", "best, replayed"):
        print(f"| {name} | {cell(name + ' held')} | {cell(name + ' safe')} |")
    for what in ("held", "safe"):
        d = np.array(rows[f"labelled best, replayed {what}"], float) - np.array(rows[f"first, replayed {what}"], float)
        iv = cluster_bootstrap(d, groups)
        print(f"\nlabelled best − first, both replayed, {what}: {iv.mean:+.3f} [{iv.low:+.3f}, {iv.high:+.3f}]", end="")
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
