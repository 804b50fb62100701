"""Would off-centre grasps give the leaves without a clear candidate one? For each support-graph leaf
of a grasps dataset's test piles whose pile candidates all hit the observed cloud, the same
candidates (datagen/grasp_candidates.py ``_variants``, with its gripper's fit_depth and the
between-the-pads check) are moved along the object's major axis by ``--shifts`` of its observed
length and checked again against the cloud, as ``pile_grasps`` checks them. From the cloud alone:
no physics, so it counts candidates, not held grasps. (README.md, "Gripper".)

    .venv/bin/python scripts/experiments/offcentre_leaves.py sundries-grasps@1.3.0 --graphs sundries-directions@1.2.0 [--store runs/store]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import sys


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("data", help="a grasps dataset of pile candidates (gripper 2 on), NAME@VERSION")
    p.add_argument("--graphs", required=True, help="a directions dataset of the same piles, whose ground-truth graphs give the leaves")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    p.add_argument("--shifts", default="0.2,-0.2,0.35,-0.35", help="offsets along the major axis, as shares of the "
                   "object's observed length (default 0.2,-0.2,0.35,-0.35)")
    a = p.parse_args(argv)
    try:
        shifts = [float(x) for x in a.shifts.split(",")]
    except ValueError:
        print(f"offcentre_leaves: error: --shifts {a.shifts!r}: expected comma-separated numbers", file=sys.stderr)
        return 2

    import numpy as np

    from clutterbench.datagen.grasp_candidates import MIN_BETWEEN, _variants, fit_depth, hand_boxes, points_between_pads, points_in_hand, principal_axes
    from clutterbench.datagen.gripper import GRASPS
    from clutterbench.datasets.reader import read_samples
    from clutterbench.datasets.registry import DatasetError, open_dataset

    try:
        ds = open_dataset(a.data, store=a.store)
        gripper = int(ds.manifest.get("generator", {}).get("gripper", 1))
        if ds.manifest.get("kind") != "grasps" or gripper < 2:
            raise DatasetError(f"{a.data} is not a grasps dataset of pile candidates (kind {ds.manifest.get('kind')}, gripper {gripper})")
        graphs = open_dataset(a.graphs, store=a.store)
        if graphs.manifest.get("kind") != "directions":
            raise DatasetError(f"--graphs {a.graphs} is a {graphs.manifest.get('kind')} dataset; expected a directions dataset")
        clutters = ds.parent("clutters", a.store)
    except (DatasetError, ValueError, KeyError) as e:
        print(f"offcentre_leaves: error: {e}", file=sys.stderr)
        return 2
    cfg = GRASPS[gripper]
    leaf = {}
    for r in read_samples(graphs.shards("graphs", "test")):
        leaf.update({(r["__key__"], i): not row.any() for i, row in enumerate(r["support.npy"])})
    clear = collections.defaultdict(bool)
    for r in read_samples(ds.shards("grasps", "test")):
        clear[(r["__key__"].split("_", 1)[0], r["json"]["object"])] |= r["json"].get("cloud_hits", 0) == 0
    count, held = collections.Counter(), {k for k, _ in clear}
    for c in read_samples(clutters.shards("clutters", "test")):
        key = c["__key__"]
        if key not in held:
            continue  # a test pile the grasps dataset does not hold (--first)
        pts, lab = c["points.npy"].astype(float), c["labels.npy"]
        for i in c["json"]["visible"]:
            if not leaf.get((key, i)):
                continue
            count["leaves"] += 1
            if clear[(key, i)]:
                count["with a clear candidate"] += 1
                continue
            own, others = pts[lab == i], pts[lab != i]
            _, _, major, _ = principal_axes(own)
            length = float(np.ptp(own @ major))
            variants = _variants(own, cfg.hand, 0.03, cfg.normal_first, cfg.yaws)
            found = False
            for share in shifts:
                for v in variants:
                    s = dataclasses.replace(v, point=v.point + major * share * length)
                    s = fit_depth(s, others, cfg, own) if cfg.fit_depth else s
                    if s is not None and points_between_pads(own, s, cfg) >= MIN_BETWEEN and \
                            points_in_hand(others, hand_boxes(s.point, s.rotation, s.opening, cfg), cfg.clearance_margin) == 0:
                        found = True
                        break
                if found:
                    break
            count["none; a clear one off centre" if found else "none, off centre neither"] += 1
    print(f"{a.data} (gripper {gripper}), test leaves of {a.graphs}:")
    for k in ("leaves", "with a clear candidate", "none; a clear one off centre", "none, off centre neither"):
        print(f"  {k}: {count[k]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
