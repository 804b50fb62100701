"""Generator throughput per stage: clutters/min, rollouts/s, share of wall time inside PhysX, the
paper-scale cost in core-hours, the certification cost per clutter (against the directions sweep it
follows), and the parallel efficiency of 2 workers.

    .venv/bin/python bench/datagen.py [--scenarios kitchen,desk,food,sundries] [--clutters 2] [--directions 17] [--grasps 4]
    .venv/bin/python bench/datagen.py --scenarios kitchen --clutters 4 --parallel 2   # needs 2 idle cores

Every figure comes from the same run. The serial pass runs in this process (one core), so the PhysX
timer sees every step; the parallel pass repeats the same work with a process pool in a fresh store
(same bytes, checked) and reports efficiency = serial wall / (workers x parallel wall).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from clutterbench.datagen import sim
from clutterbench.datagen.pipeline import PARENTS, STAGES, GenConfig, generate_stage


def run_stages(cfg: GenConfig, store: Path, workers: int, stages) -> list[tuple[str, float, float, dict]]:
    out, rows = {}, []
    for stage in stages:
        sim.PHYSX_SECONDS[0] = 0.0
        t0 = time.perf_counter()
        out[stage] = generate_stage(stage, cfg, "0.1.0", store, {k: out[k] for k in PARENTS[stage]}, workers=workers, progress=False)
        rows.append((stage, time.perf_counter() - t0, sim.PHYSX_SECONDS[0], out[stage].manifest["splits"]["train"]))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", default="kitchen,desk,food,sundries")
    p.add_argument("--clutters", type=int, default=2, help="training clutters per scenario")
    p.add_argument("--directions", type=int, default=17)
    p.add_argument("--grasps", type=int, default=4, help="candidate grasps per visible object")
    p.add_argument("--parallel", type=int, default=0, help="also time this many workers on the same work (0: skip)")
    p.add_argument("--stages", default=",".join(STAGES))
    a = p.parse_args()
    stages = [s for s in STAGES if s in a.stages.split(",")]
    print("| scenario | stage | clutters | wall (s) | s/clutter | rollouts/clutter | rollouts/s | PhysX share of wall |")
    print("|---|---|---|---|---|---|---|---|")
    per_clutter: dict[str, list[float]] = {s: [] for s in stages}
    eff, certs = [], []
    for sc in a.scenarios.split(","):
        cfg = GenConfig(scenario=sc, train_clutters=a.clutters, test_clutters=0, directions=a.directions, grasps=a.grasps)
        with tempfile.TemporaryDirectory() as tmp:
            serial = run_stages(cfg, Path(tmp) / "serial", 1, stages)
            for stage, wall, physx, info in serial:
                n = info["clutters"]
                ro = info.get("rollouts", info.get("grasps", 0))  # a grasp is one gripper rollout
                per_clutter[stage].append(wall / n)
                print(f"| {sc} | {stage} | {n} | {wall:.1f} | {wall / n:.2f} | {ro / n:.1f} | {ro / wall:.1f} | {physx / wall:.0%} |")
                if stage == "certificates":
                    sweep = next(r for r in serial if r[0] == "directions")
                    certs.append((sc, wall / n, ro / n, sweep[1] / sweep[3]["clutters"], sweep[3]["rollouts"] / sweep[3]["clutters"]))
            if a.parallel > 1:
                t0 = time.perf_counter()
                par = run_stages(cfg, Path(tmp) / "parallel", a.parallel, stages)
                wall_p = time.perf_counter() - t0
                wall_s = sum(r[1] for r in serial)
                same = all((Path(tmp) / "serial" / f"{sc}-{st}" / "0.1.0" / "manifest.json").read_bytes()
                           == (Path(tmp) / "parallel" / f"{sc}-{st}" / "0.1.0" / "manifest.json").read_bytes() for st, *_ in par)
                eff.append((sc, wall_s, wall_p, same))
    for sc, cs, cr, ds, dr in certs:
        print(f"certification ({sc}): {cs:.1f} s and {cr:.0f} probe rollouts per clutter, {cs / ds:.2f}x the seconds and "
              f"{cr / dr:.2f}x the rollouts of its directions sweep ({ds:.1f} s, {dr:.0f} rollouts)")
    # training data: certificates are made for evaluation releases only
    total = sum(sum(v) / len(v) for s, v in per_clutter.items() if v and s != "certificates")
    print(f"\npaper scale (5,000 training clutters x 4 scenarios, {a.directions} directions, {a.grasps} grasps/object): "
          f"{20000 * total / 3600:.0f} core-hours at the measured {total:.1f} s/clutter over the stages "
          + ", ".join(f"{s} {sum(v) / len(v):.1f}" for s, v in per_clutter.items() if v and s != "certificates"))
    for sc, ws, wp, same in eff:
        print(f"parallel efficiency on {a.parallel} workers ({sc}): serial {ws:.1f} s, parallel {wp:.1f} s, "
              f"efficiency {ws / (a.parallel * wp):.0%}; bytes identical: {same}")


if __name__ == "__main__":
    main()
