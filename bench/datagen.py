"""Generator throughput: clutters/min, rollouts/s, share of wall time inside PhysX, paper-scale cost.

    .venv/bin/python bench/datagen.py [--scenarios kitchen,desk,food,sundries] [--clutters 2] [--directions 17] [--grasps 4]

One process, one core; every figure comes from the same run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from clutterbench.datagen import sim
from clutterbench.datagen.pipeline import GenConfig, clutter_seed, label_clutter


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", default="kitchen,desk,food,sundries")
    p.add_argument("--clutters", type=int, default=2, help="clutters per scenario")
    p.add_argument("--directions", type=int, default=17)
    p.add_argument("--grasps", type=int, default=4, help="candidate grasps per visible object")
    a = p.parse_args()
    rows = []
    for sc in a.scenarios.split(","):
        cfg = GenConfig(scenario=sc, directions=a.directions, grasps=a.grasps)
        sim.PHYSX_SECONDS[0] = 0.0
        t0 = time.perf_counter()
        n_ok = rollouts = objects = 0
        for k in range(a.clutters * 4):
            if n_ok == a.clutters:
                break
            rec = label_clutter(cfg, clutter_seed(cfg.seed, "train", k))
            if "rejected" in rec:
                continue
            n_ok += 1
            rollouts += rec["stats"]["rollouts"]
            objects += rec["stats"]["n"]
        wall = time.perf_counter() - t0
        rows.append((sc, n_ok, objects / max(n_ok, 1), wall, rollouts, sim.PHYSX_SECONDS[0]))
    print("| scenario | clutters | objects/clutter | clutters/min | rollouts/s | PhysX share of wall | s/clutter |")
    print("|---|---|---|---|---|---|---|")
    for sc, n, obj, wall, ro, px in rows:
        print(f"| {sc} | {n} | {obj:.1f} | {60 * n / wall:.2f} | {ro / wall:.1f} | {px / wall:.0%} | {wall / n:.1f} |")
    per_clutter = np.mean([w / n for _, n, _, w, _, _ in rows])
    print(f"\npaper scale (5,000 training clutters x 4 scenarios, {a.directions} directions, {a.grasps} grasps/object): "
          f"{20000 * per_clutter / 3600:.0f} core-hours at the measured {per_clutter:.1f} s/clutter")


if __name__ == "__main__":
    main()
