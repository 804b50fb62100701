"""Per-scenario statistics of generated datasets (issue 3, item 2): objects per clutter, targets with
a support set of at least 2, support-chain depth of the rule-chosen target, rejection rate, noise.

    .venv/bin/python scripts/scenario_report.py runs/data/kitchen runs/data/desk ...
"""

from __future__ import annotations

import collections
import sys

import numpy as np

from clutterbench.datagen.probe import choose_target, longest_chain, transitive_closure
from clutterbench.datasets.loaders import load_clutters
from clutterbench.datasets.manifest import load_manifest


def main(dirs: list[str]) -> None:
    print("| scenario | clutters | objects mean [min, max] | offer a target with support set >= 2 | target support set, median | "
          "chain depth of target: histogram | rejected piles | null rollout max (mm / deg) |")
    print("|---|---|---|---|---|---|---|---|")
    for d in dirs:
        m = load_manifest(d)
        recs = load_clutters(d, "train") + load_clutters(d, "test")
        n_obj, offers, sizes, depths, nt, nr = [], [], [], [], [], []
        for c in recs:
            meta = c["json"]
            sup = c["support.npy"].astype(bool)
            vis = np.zeros(meta["n"], bool)
            vis[meta["visible"]] = True
            size = np.where(vis, transitive_closure(sup).sum(1), -1)
            t = choose_target(sup, vis, meta["clutter"]["seed"])
            n_obj.append(meta["n"])
            offers.append(bool((size >= 2).any()))
            sizes.append(int(size[t]))
            depths.append(longest_chain(sup, t))
            nt.append(meta.get("null_translation_max", np.nan) * 1000)
            nr.append(np.rad2deg(meta.get("null_rotation_max", np.nan)))
        rej = len(m["summary"]["rejected"])
        hist = collections.Counter(depths)
        h = " ".join(f"{k}:{hist[k]}" for k in sorted(hist))
        print(f"| {m['name']} | {len(recs)} | {np.mean(n_obj):.1f} [{min(n_obj)}, {max(n_obj)}] | {np.mean(offers):.0%} | "
              f"{np.median(sizes):.0f} | {h} | {rej} of {rej + len(recs)} ({rej / (rej + len(recs)):.0%}) | "
              f"{np.nanmax(nt):.2f} / {np.nanmax(nr):.2f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
