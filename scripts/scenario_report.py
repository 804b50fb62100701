"""Per-scenario statistics (issue 3, item 2) from directions datasets and their clutters parents:
objects per clutter, clutters offering a target with a support set of at least 2, the rule-chosen
target's support set and support-chain depth, rejection rate, and the null-rollout noise floor.

    .venv/bin/python scripts/scenario_report.py --store runs/store kitchen-directions@0.1.0 desk-directions@0.1.0 ...
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

from clutterbench.datasets.loaders import load_episodes
from clutterbench.datasets.registry import open_dataset


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("datasets", nargs="+", help="directions datasets, NAME@VERSION or directories")
    p.add_argument("--store", help="dataset store")
    a = p.parse_args()
    print("| scenario | clutters | objects mean [min, max] | offer a target with support set >= 2 | target support set, median | "
          "chain depth of target: histogram | rejected piles | null rollout max (mm / deg) |")
    print("|---|---|---|---|---|---|---|---|")
    null_t, null_r = [], []
    for ref in a.datasets:
        ds = open_dataset(ref, store=a.store)
        clutters = ds.parent("clutters", a.store)
        eps = [e for split in ("train", "test") for e in load_episodes(ds, split, store=a.store)]
        n_obj = [e["json"]["n"] for e in eps]
        null_t += [e["json"]["null_translation_max"] * 1000 for e in eps]
        null_r += [np.rad2deg(e["json"]["null_rotation_max"]) for e in eps]
        sizes = [len(e["graph"]["json"]["support_set"]) for e in eps]
        depths = collections.Counter(e["graph"]["json"]["support_depth"] for e in eps)
        offers = sum(s["offers_target_2"] for s in ds.manifest["splits"].values())
        rej = sum(len(s["rejected"]) for s in clutters.manifest["splits"].values())
        nt = max(s["null_translation_max"] for s in clutters.manifest["splits"].values()) * 1000
        nr = np.rad2deg(max(s["null_rotation_max"] for s in clutters.manifest["splits"].values()))
        h = " ".join(f"{k}:{depths[k]}" for k in sorted(depths))
        total = rej + len(eps)
        print(f"| {ds.manifest['scenario']} | {len(eps)} | {np.mean(n_obj):.1f} [{min(n_obj)}, {max(n_obj)}] | "
              f"{offers / len(eps):.0%} | {np.median(sizes):.0f} | {h} | {rej} of {total} ({rej / total:.0%}) | {nt:.2f} / {nr:.2f} |")
    t, r = np.array(null_t), np.array(null_r)
    print(f"\nnull rollouts (largest change of any object per clutter, {len(t)} clutters): translation median "
          f"{np.median(t):.2f} mm, 95th percentile {np.percentile(t, 95):.2f} mm, max {t.max():.2f} mm; rotation median "
          f"{np.median(r):.2f} deg, 95th percentile {np.percentile(r, 95):.2f} deg, max {r.max():.2f} deg "
          f"(thresholds: 10 mm / 10 deg)")


if __name__ == "__main__":
    main()


