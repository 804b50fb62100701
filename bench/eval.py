"""Evaluator performance on this CPU, all figures from one run:

- predictor queries of recursive broadcasting (``ours``, ``wo-dp``) against all-pairs prediction
  (``wo-rb``) on the same clutters, and against m(m-1) for the m objects present at each step;
- episode wall time split into observe, plan and act (measurement probes are off).

    .venv/bin/python bench/eval.py --data desk-directions@0.1.0 --store runs/store --episodes 10

Checkpoints: ``ARCH.<scenario>`` from the zoo when it has one, else ``ARCH.demo`` (or --zoo-tag).
"""

from __future__ import annotations

import argparse
import sys
import tempfile

import numpy as np

from clutterbench.datagen.episode import EpisodeConfig
from clutterbench.eval.methods import method_needs
from clutterbench.eval.runner import ChecksConfig, EvalConfig, evaluate, pairs_possible, resolve_checkpoints


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="demo-directions@0.1.0", help="directions dataset (default: demo-directions@0.1.0)")
    p.add_argument("--store", help="dataset store")
    p.add_argument("--episodes", type=int, default=5, help="test clutters (default: 5)")
    p.add_argument("--methods", default="ours,wo-dp,wo-rb", help="methods (default: ours,wo-dp,wo-rb)")
    p.add_argument("--zoo-tag", help="use ARCH.TAG for every architecture")
    p.add_argument("--max-steps", type=int, default=12)
    a = p.parse_args(argv)
    methods = a.methods.split(",")
    scenario = a.data.split("@")[0].rsplit("-", 1)[0]
    ck = resolve_checkpoints(method_needs(methods), scenario, a.zoo_tag)
    with tempfile.TemporaryDirectory() as tmp:
        config = EvalConfig(episode=EpisodeConfig(max_steps=a.max_steps), checks=ChecksConfig(relation_sources=0, direction_q=0),
                            episodes=a.episodes, rerun=False, progress=False, store=a.store)
        r = evaluate(a.data, methods, tmp, checkpoints=ck, config=config)
    recs = r["records"]
    print(f"{a.data}, {a.episodes} test clutters; checkpoints: " + ", ".join(f"{k}={v}" for k, v in ck.items()))
    print()
    print("| method | queries / episode | all-pairs m(m-1) / episode | ratio | observe s | plan s | act s | total s |")
    print("|---|---|---|---|---|---|---|---|")
    q = {}
    for m in methods:
        rs = [x for x in recs if x["method"] == m]
        q[m] = np.array([x["queries"] for x in rs], float)
        pairs = np.array([pairs_possible(x) for x in rs], float)
        t = {k: np.mean([x["time_s"][k] for x in rs]) for k in ("observe", "plan", "act", "total")}
        print(f"| {m} | {q[m].mean():.1f} | {pairs.mean():.1f} | {q[m].sum() / max(pairs.sum(), 1):.3f} | "
              f"{t['observe']:.2f} | {t['plan']:.2f} | {t['act']:.2f} | {t['total']:.2f} |")
    if "ours" in q and "wo-rb" in q:
        print()
        print(f"recursive broadcasting / all-pairs prediction, same clutters: {q['ours'].sum():.0f} / {q['wo-rb'].sum():.0f} "
              f"= {q['ours'].sum() / max(q['wo-rb'].sum(), 1):.3f} of the queries")
    return 0


if __name__ == "__main__":
    sys.exit(main())
