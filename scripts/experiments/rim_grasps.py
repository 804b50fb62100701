"""Would a rim pinch hold bowls and plates? The leaves of one category in a ``scripts/leaf_grasps.py``
CSV are grasped from above at the highest observed points of the object, around its observed
centre, with the opening axis radial (one pad inside the rim, one outside, ``--opening`` apart), the
first candidate clear of the other objects' observed points taken, and retrieved along the leaf's
best direction in a scene rebuilt from the pile; against the CSV's first candidate, paired on the
same leaves (95% bootstrap CIs over piles, McNemar's exact p). Candidates come from the cloud alone.

    .venv/bin/python scripts/experiments/rim_grasps.py runs/leaf-grasps6/kitchen-5-6.csv --categories bowl,plate
        [--gripper 6] [--opening 0.04] [--no-widen] [--grip-force 20] [--store runs/store] [--csv out.csv]

Exploratory (README.md, "Gripper"): not a planner yet.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from _leaves import load_leaves, paired_table, write_rows


def rim_candidates(own, opening: float, bins: int = 8, band: float = 0.005, min_radius: float = 0.03):
    """(point, rotation) pairs: per angular sector around the observed centre, the outermost of the
    object's points within ``band`` m of its highest, approached from above with the opening radial."""
    import numpy as np

    from clutterbench.datagen.grasp_candidates import frame_with_opening

    own = np.asarray(own, float)
    centre = own[:, :2].mean(axis=0)
    top = own[own[:, 2] >= own[:, 2].max() - band]
    rel = top[:, :2] - centre
    r = np.linalg.norm(rel, axis=1)
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    sector = np.floor((ang + np.pi) / (2 * np.pi / bins)).astype(int) % bins
    out = []
    for s in range(bins):
        idx = np.flatnonzero((sector == s) & (r >= min_radius))
        if not len(idx):
            continue
        k = idx[np.argmax(r[idx])]
        u = np.r_[rel[k] / r[k], 0.0]
        out.append((top[k].copy(), frame_with_opening(np.array([0.0, 0.0, -1.0]), u), float(r[k])))
    out.sort(key=lambda x: -x[0][2])  # the highest rim points first
    return [(p, rot) for p, rot, _ in out]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("rows", help="a leaf_grasps.py --csv file")
    p.add_argument("--categories", default="bowl,plate", help="comma-separated categories (default bowl,plate)")
    p.add_argument("--gripper", type=int, default=6, help="the gripper whose rows and execution are used (default 6)")
    p.add_argument("--opening", type=float, default=0.04, help="m between the pads on the way down (default 0.04)")
    p.add_argument("--no-widen", action="store_true", help="no finger moved out when it lands on the object's top")
    p.add_argument("--grip-force", type=float, help="N per finger (default: the gripper's)")
    p.add_argument("--depth", type=float, help="m the pads' centre goes below the rim point (default: the gripper's)")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    p.add_argument("--csv", help="write one row per leaf here")
    a = p.parse_args(argv)

    import numpy as np

    from clutterbench.datagen.clutter import ClutterSpec
    from clutterbench.datagen.grasp_candidates import Candidate, hand_boxes, points_between_pads, points_in_hand
    from clutterbench.datagen.gripper import GRASPS, grasp_rollout

    cats = set(a.categories.split(","))
    scen, base, piles, direction = load_leaves(a.rows, a.gripper, a.store, keep=lambda r: r["category"] in cats)
    cfg = GRASPS[a.gripper]
    if a.no_widen:
        cfg = dataclasses.replace(cfg, widen_force=None)
    if a.grip_force:
        cfg = dataclasses.replace(cfg, grip_force=a.grip_force)
    if a.depth is not None:
        cfg = dataclasses.replace(cfg, depth=a.depth)
    out = []
    for n, r in enumerate(base, 1):
        c = piles[r["pile"]]
        spec = ClutterSpec.from_json(c["json"]["clutter"])
        obj = int(r["object"])
        pts, labels = c["points.npy"].astype(np.float64), c["labels.npy"]
        own, others = pts[labels == obj], pts[labels != obj]
        row = {"pile": r["pile"], "object": obj, "category": r["category"], "held": False, "safe": False,
               "reason": "no rim candidate", "base_held": r["held"] == "True", "base_safe": r["safe"] == "True"}
        for point, rot in rim_candidates(own, a.opening):
            cand = Candidate("rim", point, rot, a.opening, a.opening)
            if points_in_hand(others, hand_boxes(point, rot, a.opening, cfg), cfg.clearance_margin):
                continue
            if points_between_pads(own, cand, cfg) < 3:
                continue
            g = grasp_rollout(spec.geometries(), spec.poses, obj, point, rot, direction(r["pile"], obj), cfg=cfg, opening=a.opening)
            row.update(held=bool(g.success), safe=bool(g.success and not g.moved.any()), reason=g.reason)
            break
        out.append(row)
        print(f"[{n}/{len(base)}] {r['pile']} o{obj} {r['category']}: {row['reason']} (first candidate: {r['reason']})",
              file=sys.stderr, flush=True)
    write_rows(a.csv, out)
    print(f"{scen}: {len(out)} leaves ({', '.join(sorted(cats))}); rim pinch, {a.opening * 100:g} cm opening"
          f"{', no widening' if a.no_widen else ''}, against gripper {a.gripper}'s first candidate\n")
    paired_table([o["pile"] for o in out], [(o["base_held"], o["base_safe"]) for o in out], [(o["held"], o["safe"]) for o in out],
                 "rim pinch")
    for cat in sorted(cats):
        rs = [o for o in out if o["category"] == cat]
        if rs:
            print(f"\n{cat}: {len(rs)} leaves, rim held {sum(o['held'] for o in rs)} (first candidate {sum(o['base_held'] for o in rs)}), "
                  f"safe {sum(o['safe'] for o in rs)} ({sum(o['base_safe'] for o in rs)}); no rim candidate "
                  f"{sum(o['reason'] == 'no rim candidate' for o in rs)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
