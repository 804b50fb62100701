"""Does a grasps record's ``safe`` mean what an episode's step does? A grasps record measures the
pile when the hand has held the object at the end of its motion (:func:`clutterbench.datagen.gripper.grasp_rollout`);
an episode's gripper step then takes the hand and the object away, lets the scene settle and counts
both segments (``RetrievalEnv.step``: :func:`clutterbench.datagen.step.settle_after`). Replays the
leaves of a ``scripts/leaf_grasps.py`` CSV (the first pile candidate, along the leaf's best
direction, in a scene rebuilt from the pile) and prints both measures and how often they differ.

    .venv/bin/python scripts/experiments/label_vs_step.py runs/leaf-grasps6/sundries-5-6.csv [--gripper 6] [--store runs/store]

Exploratory (README.md, "Gripper").
"""

from __future__ import annotations

import argparse
import sys

from _leaves import first_candidate_scene, load_leaves


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("rows", help="a leaf_grasps.py --csv file")
    p.add_argument("--gripper", type=int, default=6, help="the gripper whose rows are replayed (default 6)")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    a = p.parse_args(argv)

    import numpy as np

    from clutterbench.datagen.gripper import GRASPS, execute_grasp
    from clutterbench.datagen.sim import MovementThresholds, pose_change
    from clutterbench.datagen.step import settle_after

    scen, rows, piles, direction = load_leaves(a.rows, a.gripper, a.store, keep=lambda r: r["reason"] != "no candidate")
    cfg, th = GRASPS[a.gripper], MovementThresholds()
    out = []
    for n, r in enumerate(rows, 1):
        obj = int(r["object"])
        spec, cand, sim, before = first_candidate_scene(piles[r["pile"]], obj, cfg)
        o = execute_grasp(sim, obj, cand.point, cand.rotation, direction(r["pile"], obj), cfg, cand.opening)
        others = np.ones(len(spec.objects), bool)
        others[obj] = False
        label = step = False
        if o.reason != "pre-grasp pose in collision":
            dt, dr = pose_change(before, sim.poses())
            label = bool(o.success and not (others & th.moved(np.nan_to_num(dt), np.nan_to_num(dr))).any())
            o.gripper.remove()
            dt, dr = settle_after(sim, before, obj, o.success, cfg.retrieve).change(cfg.retrieve.measured_held)
            step = bool(o.success and not (others & th.moved(np.nan_to_num(dt), np.nan_to_num(dr))).any())
        out.append((label, step))
        print(f"[{n}/{len(rows)}] {r['pile']} o{obj} {r['category']}: label safe {label}, step safe {step}", file=sys.stderr, flush=True)
    k = len(out)
    print(f"{scen}: {k} leaves with a candidate, gripper {a.gripper}: safe by the grasps label {sum(x for x, _ in out) / k:.3f}, "
          f"by the episode's step {sum(y for _, y in out) / k:.3f}; the two agree on {sum(x == y for x, y in out)} of {k} "
          f"(label safe, step not: {sum(x and not y for x, y in out)}; step safe, label not: {sum(y and not x for x, y in out)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
