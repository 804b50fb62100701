"""How much can ranking a grasps dataset's pile candidates gain? A 64-unit MLP over hand-crafted
features of each candidate (the clearance of each finger's and the palm's swept box from the other
objects' observed points, how many points lie within 1, 2 and 5 cm of each, the candidate's kind,
its place in the planner's order, tilt, opening against the object's width across the pads, grip
depth and the object's extent), trained pointwise (BCE on ``safe``, or ``held``) on the training
split, picks the best-scored clear candidate of each test object; printed against the first clear
candidate (what the analytic planner takes) with a 95% bootstrap CI over clutters.
(README.md, "Gripper": the affordance planner with gripper 5.)

    .venv/bin/python scripts/experiments/grasp_ranking.py sundries-grasps@1.3.0 [--store runs/store] [--target safe]

``--train-piles N`` trains on the first N training clutters only, and ``--also DATA`` adds another
grasps dataset's training split (of any scenario) to the training candidates: how the gain grows
with the training data.

Deterministic (torch seed 0, one thread). Exploratory: not a zoo model.
"""

from __future__ import annotations

import argparse
import collections
import sys

from _leaves import open_pile_grasps

KINDS = ["top", "top-across", "top-yaw", "top-tilt", "normal", "normal-level", "side"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("data", help="a grasps dataset of pile candidates (gripper 2 on), NAME@VERSION")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    p.add_argument("--target", choices=("safe", "held"), default="safe", help="the label the scorer learns (default safe)")
    p.add_argument("--epochs", type=int, default=300, help="training epochs over the candidates (default 300)")
    p.add_argument("--train-piles", type=int, help="train on the first N training clutters of DATA only (default all)")
    p.add_argument("--also", action="append", default=[], metavar="DATA",
                   help="another grasps dataset whose training split joins the training candidates (repeatable)")
    a = p.parse_args(argv)
    if a.train_piles is not None and a.train_piles < 1:
        p.error(f"--train-piles {a.train_piles}: expected a positive number of clutters")

    import numpy as np
    import torch

    from clutterbench.common.stats import cluster_bootstrap
    from clutterbench.datagen.grasp_candidates import grasp_pads, hand_boxes
    from clutterbench.datagen.gripper import FINGER_HALF, GRASPS
    from clutterbench.datasets.reader import read_samples
    from clutterbench.datasets.registry import DatasetError

    try:
        ds, clutters, gripper = open_pile_grasps(a.data, a.store)
        extra = [open_pile_grasps(ref, a.store) for ref in a.also]
        grippers = {gripper, *(g for _, _, g in extra)}
        if len(grippers) > 1:
            raise DatasetError(f"{a.data} and --also {','.join(a.also)} are grasps of grippers {sorted(grippers)}; expected one gripper")
    except (DatasetError, ValueError, KeyError) as e:
        print(f"grasp_ranking: error: {e}", file=sys.stderr)
        return 2
    cfg = GRASPS[gripper]
    torch.set_num_threads(1)

    def features(pts, lab, j, point, rot) -> list[float]:
        own, others = pts[lab == j["object"]].astype(float), pts[lab != j["object"]].astype(float)
        f = []
        for c, r, half in hand_boxes(point, rot, j["opening"], cfg):
            d = np.linalg.norm(np.clip(np.abs((others - c) @ r) - half, 0, None), axis=1) if len(others) else np.ones(1)
            f += [min(d.min(), 0.05) / 0.05, (d < 0.01).mean() * 100, (d < 0.02).sum() / 100, (d < 0.05).sum() / 100]
        kind = [0.0] * len(KINDS)
        kind[KINDS.index(j.get("kind", "top"))] = 1.0
        pads, _ = grasp_pads(point, rot, j["opening"], cfg)
        local = (own - pads) @ rot
        gap = (np.abs(local[:, 0]) <= FINGER_HALF[0]) & (np.abs(local[:, 1]) <= j["opening"] / 2)
        grip = FINGER_HALF[2] - local[gap, 2].min() if gap.any() else 0.0
        ext = np.ptp(own, axis=0)
        return f + kind + [j["index"] / 8, -rot[2, 2], j["opening"] * 10, (j["opening"] - np.ptp(own @ rot[:, 1])) * 10,
                           grip * 20, gap.mean(), *(ext * 10), own[:, 2].max() * 10, len(own) / 1000]

    def load(ds, clutters, split: str, piles: int | None = None):
        obs = {c["__key__"]: (c["points.npy"], c["labels.npy"]) for c in read_samples(clutters.shards("clutters", split))}
        keep = set(sorted(obs)[:piles]) if piles is not None else set(obs)
        x, y, rows = [], [], []
        for r in read_samples(ds.shards("grasps", split)):
            key, j = r["__key__"].split("_", 1)[0], r["json"]
            if key not in keep:
                continue
            x.append(features(*obs[key], j, r["point.npy"].astype(float), r["rotation.npy"].astype(float)))
            y.append(float(j["safe"] if a.target == "safe" else j["success"]))
            rows.append((key, j["object"], j["index"], j.get("cloud_hits", 0) == 0, j["success"], j["safe"]))
        return np.array(x, np.float32), np.array(y, np.float32), rows

    parts = [load(ds, clutters, "train", a.train_piles)] + [load(d, c, "train") for d, c, _ in extra]
    xtr, ytr = np.concatenate([q[0] for q in parts]), np.concatenate([q[1] for q in parts])
    xte, _, rows = load(ds, clutters, "test")
    mu, sd = xtr.mean(0), xtr.std(0) + 1e-6
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(xtr.shape[1], 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(),
                              torch.nn.Linear(64, 1))
    opt = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=1e-4)
    xt, yt = torch.tensor((xtr - mu) / sd), torch.tensor(ytr)
    gen = torch.Generator().manual_seed(0)
    for _ in range(a.epochs):
        perm = torch.randperm(len(xt), generator=gen)
        for b in range(0, len(xt), 256):
            i = perm[b:b + 256]
            loss = torch.nn.functional.binary_cross_entropy_with_logits(net(xt[i]).squeeze(1), yt[i])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        score = net(torch.tensor((xte - mu) / sd)).squeeze(1).numpy()
    by = collections.defaultdict(list)
    for s, row in zip(score, rows):
        by[row[:2]].append((float(s), row))
    first, pick, groups = [], [], []
    for (key, _), cands in by.items():
        clear = [c for c in cands if c[1][3]] or cands
        first.append(min(clear, key=lambda c: c[1][2])[1])
        pick.append(max(clear, key=lambda c: (c[0], -c[1][2]))[1])
        groups.append(key)
    piles = "all" if a.train_piles is None else f"the first {a.train_piles}"
    also = f" and {', '.join(a.also)}'s {sum(len(q[1]) for q in parts[1:])}" if a.also else ""
    print(f"{a.data}: scorer trained on {len(parts[0][1])} training candidates of {piles} training clutters{also} ({a.target}); "
          f"{len(first)} held-out objects")
    for i, what in ((4, "held"), (5, "safe")):
        f, b = np.array([r[i] for r in first], float), np.array([r[i] for r in pick], float)
        iv = cluster_bootstrap(b - f, groups)
        print(f"  {what}: first clear {f.mean():.3f}, best-scored {b.mean():.3f}, gain {iv.mean:+.3f} [{iv.low:+.3f}, {iv.high:+.3f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
