"""What the leaf-replay and grasps experiments share: the leaves of a ``scripts/leaf_grasps.py`` CSV
with their piles and best directions, a CSV writer, the paired held/safe table against the CSV's
rows, and a grasps dataset of pile candidates opened with its clutters."""

from __future__ import annotations

import csv
import os
import sys


def open_pile_grasps(ref: str, store: str | None):
    """(grasps dataset, its clutters dataset, gripper) of ``ref``; a DatasetError unless it is a grasps
    dataset of pile candidates (gripper 2 on)."""
    from clutterbench.datasets.registry import DatasetError, open_dataset

    ds = open_dataset(ref, store=store)
    gripper = int(ds.manifest.get("generator", {}).get("gripper", 1))
    if ds.manifest.get("kind") != "grasps" or gripper < 2:
        raise DatasetError(f"{ref} is not a grasps dataset of pile candidates (kind {ds.manifest.get('kind')}, "
                           f"gripper {gripper}); expected gripper 2 or later")
    return ds, ds.parent("clutters", store), gripper


def load_leaves(rows_path: str, gripper: int, store: str | None, keep=lambda row: True, scenario: str | None = None):
    """(scenario, rows, piles, best direction of (pile, object)) for the CSV's rows of ``gripper``
    that ``keep`` keeps; the scenario is read from the file name (``sundries-5-6.csv``) unless given.
    Exits 2 with one sentence when no row is kept."""
    import numpy as np

    from clutterbench.datasets.reader import read_samples
    from clutterbench.datasets.registry import DatasetError, open_dataset

    scen = scenario or os.path.basename(rows_path).split("-")[0]
    with open(rows_path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["gripper"] == str(gripper) and keep(r)]
    if not rows:
        sys.exit(f"{os.path.basename(sys.argv[0])}: error: no gripper-{gripper} rows to replay in {rows_path}")
    try:
        clutters = open_dataset(f"{scen}-clutters@1.0.0", store=store)
        graphs = open_dataset(f"{scen}-directions@1.2.0", store=store)
    except (DatasetError, ValueError, KeyError) as e:
        sys.exit(f"{os.path.basename(sys.argv[0])}: error: {e}")
    dirs = next(iter(read_samples(graphs.shards("directions", "test"))))["directions.npy"].astype(np.float64)
    best = {r["__key__"]: r["json"]["best"] for r in read_samples(graphs.shards("graphs", "test"))}
    want = {r["pile"] for r in rows}
    piles = {c["__key__"]: c for c in read_samples(clutters.shards("clutters", "test")) if c["__key__"] in want}

    def direction(pile: str, obj: int):
        return dirs[best[pile][obj]]

    return scen, rows, piles, direction


def first_candidate_scene(pile: dict, obj: int, cfg):
    """The leaf's first pile candidate and a scene rebuilt from its pile: (spec, candidate, sim,
    poses before anything moved)."""
    from clutterbench.datagen.clutter import ClutterSpec
    from clutterbench.datagen.grasp_candidates import pile_grasps
    from clutterbench.datagen.sim import Sim

    spec = ClutterSpec.from_json(pile["json"]["clutter"])
    cand, _ = pile_grasps(pile["points.npy"], pile["labels.npy"], obj, 1, cfg)[0]
    sim = Sim.from_poses(spec.geometries(), spec.poses, physics=cfg.retrieve.physics)
    return spec, cand, sim, sim.poses()


def write_rows(path: str | None, rows: list[dict]) -> None:
    if path and rows:
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


def paired_table(groups: list[str], first: list[tuple[bool, bool]], other: list[tuple[bool, bool]], name: str) -> None:
    """Held and safe of the first candidate and of ``name`` on the same leaves (95% bootstrap CIs
    over the piles in ``groups``), and their difference with McNemar's exact p, as markdown."""
    from clutterbench.common.stats import cluster_bootstrap, mcnemar_exact

    print("| | held | safe |\n|---|---|---|")
    for label, rs in (("first candidate", first), (name, other)):
        cells = []
        for k in (0, 1):
            ci = cluster_bootstrap([float(x[k]) for x in rs], groups)
            cells.append(f"{ci.mean:.3f} [{ci.low:.3f}, {ci.high:.3f}]")
        print(f"| {label} | {' | '.join(cells)} |")
    cells = []
    for k in (0, 1):
        d = [float(o[k]) - float(b[k]) for o, b in zip(other, first)]
        ci = cluster_bootstrap(d, groups)
        cells.append(f"{ci.mean:+.3f} [{ci.low:+.3f}, {ci.high:+.3f}] (p {mcnemar_exact(sum(x > 0 for x in d), sum(x < 0 for x in d)):.3g})")
    print(f"| difference | {' | '.join(cells)} |")
