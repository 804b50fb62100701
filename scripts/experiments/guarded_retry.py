"""Would a hand that gives up an approach when it meets a neighbour, and takes the next candidate,
hold and spare the pile more often? Replays the leaves of a ``scripts/leaf_grasps.py`` CSV (one
gripper's rows: the first pile candidate retrieved along the leaf's best direction) in a scene
rebuilt from the pile; through the approach and the dwell, when the hand's contacts with any object
but the grasped one push with more than ``--force`` N, the approach is abandoned (the hand taken out
of the scene) and the next of the object's pile candidates is tried in the same scene, up to
``--tries``; a candidate whose pre-grasp pose is in collision (checked in a rebuilt scene, as
episodes do) is passed over without touching anything. Held and safe are measured against the pile
as it was before the first try, and compared with the CSV's rows paired on the same leaves (95%
bootstrap CIs over piles, McNemar's exact p).

    .venv/bin/python scripts/experiments/guarded_retry.py runs/leaf-grasps6/sundries-5-6.csv --gripper 6 --force 5
        [--tries 4] [--store runs/store] [--csv out.csv]

Exploratory (README.md, "Gripper"): the abandonment is measured by wrapping the scene's step inside
:func:`clutterbench.datagen.gripper.execute_grasp`; a hand that retreats would be the built version.
"""

from __future__ import annotations

import argparse
import sys

from _leaves import load_leaves, paired_table, write_rows


class Abandoned(Exception):
    """Raised inside the scene's step when the hand meets a neighbour during the approach."""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("rows", help="a leaf_grasps.py --csv file")
    p.add_argument("--gripper", type=int, default=6, help="the gripper whose rows are replayed (default 6)")
    p.add_argument("--force", type=float, default=5.0, help="N of contact with a neighbour that abandons an approach (default 5)")
    p.add_argument("--tries", type=int, default=4, help="pile candidates tried per leaf at most (default 4)")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    p.add_argument("--scenario", help="the piles' scenario (default: from the CSV's file name)")
    p.add_argument("--csv", help="write one row per leaf here")
    a = p.parse_args(argv)

    import numpy as np

    from clutterbench.datagen import gripper as gmod
    from clutterbench.datagen.clutter import ClutterSpec
    from clutterbench.datagen.grasp_candidates import pile_grasps
    from clutterbench.datagen.sim import MovementThresholds, Sim, pose_change

    scen, base, piles, direction = load_leaves(a.rows, a.gripper, a.store, scenario=a.scenario)
    cfg, th = gmod.GRASPS[a.gripper], MovementThresholds()

    state = {"closing": False, "gripper": None}
    real_close, real_init = gmod.Gripper.close, gmod.Gripper.__init__

    def init(self, sim, hand=gmod.HAND):
        real_init(self, sim, hand)
        state["gripper"] = self

    def close(self, force):
        state["closing"] = True
        return real_close(self, force)

    gmod.Gripper.__init__, gmod.Gripper.close = init, close
    out = []
    for n, r in enumerate(base, 1):
        c = piles[r["pile"]]
        spec = ClutterSpec.from_json(c["json"]["clutter"])
        obj = int(r["object"])
        geoms = spec.geometries()
        row = {"pile": r["pile"], "object": obj, "category": r["category"], "held": False, "safe": False, "tries": 0,
               "abandoned": 0, "reason": "no candidate"}
        cands = pile_grasps(c["points.npy"], c["labels.npy"], obj, a.tries, cfg)
        if cands:
            sim = Sim.from_poses(geoms, spec.poses, physics=cfg.retrieve.physics)
            before = sim.poses()
            names = [e.name for e in sim.entities]
            target = names[obj]
            real_step = sim.step_awake

            def step_awake(k: int = 1, sim=sim, real_step=real_step, names=names, target=target):
                real_step(k)
                if state["closing"]:
                    return
                push = np.zeros(3)
                for ct in sim.scene.get_contacts():
                    ns = [x.entity.name for x in ct.bodies]
                    ours = [x in gmod.Gripper.LINK_NAMES for x in ns]
                    if ours[0] == ours[1] or not ct.points or target in ns or not any(x in names for x in ns):
                        continue
                    push += (1.0 if ours[0] else -1.0) * sum(np.asarray(q.impulse, float) for q in ct.points)
                if np.linalg.norm(push) / sim.scene.timestep > a.force:
                    raise Abandoned

            sim.step_awake = step_awake
            d = direction(r["pile"], obj)
            for cand, _ in cands:
                row["tries"] += 1
                if gmod.pregrasp_in_collision(geoms, sim.poses(), None, cand.point, cand.rotation, cfg, cand.opening):
                    row["reason"] = "pre-grasp pose in collision"
                    continue
                state["closing"] = False
                try:
                    res = gmod.execute_grasp(sim, obj, cand.point, cand.rotation, d, cfg, cand.opening)
                except Abandoned:
                    state["gripper"].remove()
                    real_step(30)
                    row["abandoned"] += 1
                    row["reason"] = "abandoned"
                    continue
                dt, dr = pose_change(before, sim.poses())
                others = np.ones(len(geoms), bool)
                others[obj] = False
                moved = others & th.moved(np.nan_to_num(dt), np.nan_to_num(dr))
                row.update(held=bool(res.success), safe=bool(res.success and not moved.any()), reason=res.reason)
                break
        out.append(row)
        print(f"[{n}/{len(base)}] {r['pile']} o{obj} {r['category']}: {row['reason']} after {row['tries']} "
              f"({row['abandoned']} abandoned)", file=sys.stderr, flush=True)
    gmod.Gripper.__init__, gmod.Gripper.close = real_init, real_close
    write_rows(a.csv, out)
    print(f"{scen}: {len(base)} leaves; gripper {a.gripper} with approaches abandoned at {a.force:g} N and up to {a.tries} "
          f"candidates, against its first candidate ({a.rows})\n")
    paired_table([r["pile"] for r in base], [(x["held"] == "True", x["safe"] == "True") for x in base],
                 [(x["held"], x["safe"]) for x in out], "abandon and retry")
    print(f"\nabandoned approaches: {sum(o['abandoned'] for o in out)}; leaves with at least one: "
          f"{sum(o['abandoned'] > 0 for o in out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
