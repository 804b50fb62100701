"""When, in a grasp, does a neighbour move, and what pushes it? Replays the leaves of a
``scripts/leaf_grasps.py`` CSV (the first pile candidate, retrieved along the leaf's best direction,
in a scene rebuilt from the pile) with one gripper, and for every leaf whose grasp moved another
object finds the first physics step at which one crossed the movement threshold, the phase that step
lies in (approach, close, lift, retrieve, hold) and what touched that neighbour then (a finger, the
palm, the grasped object, another object). Prints a count per phase and toucher as markdown;
``--csv`` writes one row per moved neighbour.

    .venv/bin/python scripts/experiments/grasp_phases.py runs/leaf-grasps6/sundries-5-6.csv --gripper 6
        [--store runs/store] [--scenario sundries]
        [--only unsafe] [--limit 60] [--csv out.csv]

Exploratory (README.md, "Gripper"). It follows :func:`clutterbench.datagen.gripper.execute_grasp`
step by step by wrapping the scene's step and the gripper's close and move calls, so its outcomes are
the grasps stage's own (checked: each replay's held/safe must match the CSV's row).
"""

from __future__ import annotations

import argparse
import collections
import sys

from _leaves import first_candidate_scene, load_leaves, write_rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("rows", help="a leaf_grasps.py --csv file")
    p.add_argument("--gripper", type=int, default=6, help="the gripper whose rows are replayed (default 6)")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    p.add_argument("--scenario", help="the piles' scenario (default: from the CSV's file name, e.g. sundries-5-6.csv)")
    p.add_argument("--only", choices=("unsafe", "held-unsafe", "all"), default="held-unsafe",
                   help="which rows to replay (default held-unsafe: held, but something else moved)")
    p.add_argument("--limit", type=int, default=0, help="at most this many rows (default: all)")
    p.add_argument("--csv", help="write one row per moved neighbour here")
    a = p.parse_args(argv)

    import numpy as np

    from clutterbench.datagen import gripper as gmod
    from clutterbench.datagen.sim import MovementThresholds, pose_change

    keep = {"held-unsafe": lambda r: r["held"] == "True" and r["safe"] == "False",
            "unsafe": lambda r: r["safe"] == "False", "all": lambda r: True}[a.only]
    scen, rows, piles, direction = load_leaves(a.rows, a.gripper, a.store, keep=lambda r: r["reason"] != "no candidate" and keep(r),
                                               scenario=a.scenario)
    if a.limit:
        rows = rows[:a.limit]
    cfg, th = gmod.GRASPS[a.gripper], MovementThresholds()

    phase = ["approach"]
    real_close, real_move = gmod.Gripper.close, gmod._move

    def close(self, force):
        phase[0] = "close"
        return real_close(self, force)

    def move(step, g, q, offset, steps):
        phase[0] = "lift" if phase[0] == "close" and cfg.lift > 0 else "retrieve"
        out = real_move(step, g, q, offset, steps)
        if phase[0] == "retrieve":
            phase[0] = "hold"
        return out

    gmod.Gripper.close, gmod._move = close, move
    out, mismatched = [], 0
    for n, r in enumerate(rows, 1):
        obj = int(r["object"])
        spec, cand, sim, before = first_candidate_scene(piles[r["pile"]], obj, cfg)
        names = [e.name for e in sim.entities]
        first: dict[int, tuple] = {}  # neighbour -> (phase, step, touchers)
        handled: set[int] = set()  # objects the hand has touched so far
        real_step, count = sim.step_awake, [0]
        phase[0] = "approach"

        def step_awake(k: int = 1, sim=sim, real_step=real_step, first=first, before=before, names=names, obj=obj,
                       handled=handled):
            real_step(k)
            count[0] += k
            for ct in sim.scene.get_contacts():
                ns = [x.entity.name for x in ct.bodies]
                if ct.points and min(q.separation for q in ct.points) < 1e-3 and any(x in gmod.Gripper.LINK_NAMES for x in ns):
                    handled.update(names.index(x) for x in ns if x in names)
            dt, dr = pose_change(before, sim.poses())
            for j in np.flatnonzero(th.moved(np.nan_to_num(dt), np.nan_to_num(dr))):
                if j == obj or j in first:
                    continue
                touch = set()
                for ct in sim.scene.get_contacts():
                    ns = [x.entity.name for x in ct.bodies]
                    if names[j] in ns and ct.points and min(q.separation for q in ct.points) < 1e-3:
                        o = ns[1] if ns[0] == names[j] else ns[0]
                        touch.add("finger" if o in gmod.Gripper.FINGER_LINKS else "palm" if o in gmod.Gripper.LINK_NAMES
                                  else "grasped object" if o == names[obj] else "table" if o not in names else "other object")
                first[int(j)] = (phase[0], count[0], "+".join(sorted(touch - {"table"})) or "nothing", j in handled)

        sim.step_awake = step_awake
        res = gmod.execute_grasp(sim, obj, cand.point, cand.rotation, direction(r["pile"], obj), cfg, cand.opening)
        dt, dr = pose_change(before, sim.poses())
        moved = [j for j in np.flatnonzero(th.moved(np.nan_to_num(dt), np.nan_to_num(dr))) if j != obj]
        held, safe = res.success, res.success and not moved
        if (str(held), str(bool(safe))) != (r["held"], r["safe"]):
            mismatched += 1
        for j in moved:
            ph, s, who, hand = first.get(int(j), ("after", -1, "?", False))
            out.append({"pile": r["pile"], "object": obj, "category": r["category"], "kind": r["kind"], "held": held,
                        "neighbour": int(j), "neighbour_category": spec.objects[j].category, "phase": ph, "step": s,
                        "touched_by": who, "hand_touched_before": hand, "first_in_grasp": s == min(first[int(k)][1] for k in moved), "translation_cm": round(float(dt[j]) * 100, 2),
                        "rotation_deg": round(float(np.rad2deg(dr[j])), 1)})
        print(f"[{n}/{len(rows)}] {r['pile']} o{obj} {r['category']}: {len(moved)} moved", file=sys.stderr, flush=True)
    gmod.Gripper.close, gmod._move = real_close, real_move
    write_rows(a.csv, out)
    print(f"{len(rows)} gripper-{a.gripper} grasps replayed ({a.only}); {mismatched} differ from the CSV's held/safe; "
          f"{len(out)} neighbours moved\n")
    print("The first neighbour to move in each grasp (the hand touched: that neighbour, at any step before it moved):\n")
    print("| phase | touched by then | the hand touched it | grasps | median translation (cm) |\n|---|---|---|---|---|")
    groups = collections.defaultdict(list)
    for o in out:
        if o["first_in_grasp"]:
            groups[(o["phase"], o["touched_by"], o["hand_touched_before"])].append(o["translation_cm"])
    for (ph, who, hand), v in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        print(f"| {ph} | {who} | {'yes' if hand else 'no'} | {len(v)} | {np.median(v):.1f} |")
    print("\n| phase | grasps whose first moved neighbour moved then |\n|---|---|")
    for ph, k in collections.Counter(o["phase"] for o in out if o["first_in_grasp"]).most_common():
        print(f"| {ph} | {k} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
