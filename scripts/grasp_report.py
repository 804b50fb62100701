"""How the candidates of a grasps dataset fared: held and safe over all candidates, over those the
cloud check called clear and the obstructed ones, over the first clear candidate of each object
(what the analytic planner takes in episodes), by candidate kind and by object category, and per
object the first candidate against the best any ranking of its candidates could pick. With
``--graphs`` a directions dataset of the same piles splits the first clear candidates into the
objects that are leaves of the ground-truth support graph (retrieving them along their best direction
moves nothing: what the solver retrieves in episodes) and the others.

    .venv/bin/python scripts/grasp_report.py desk-grasps@1.1.0 [--store runs/store] [--split train,test] [--first N]
        [--graphs desk-directions@1.2.0]

Counts with 95% Wilson intervals over candidates (which understate the spread over piles).
"""

from __future__ import annotations

import argparse
import collections
import sys


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("data", help="a grasps dataset, NAME@VERSION or a directory")
    p.add_argument("--store", help="dataset store (default: the configured one)")
    p.add_argument("--split", default="train,test", help="comma-separated splits (default: train,test)")

    def positive(text: str) -> int:
        if not text.isdigit() or int(text) < 1:
            raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer")
        return int(text)

    p.add_argument("--first", type=positive, help="only the first N clutters of each split (to compare datasets "
                   "made with different --first on the same piles)")
    p.add_argument("--graphs", help="a directions dataset of the same piles: first clear candidates of its support "
                   "graphs' leaves apart from the others")
    a = p.parse_args(argv)
    from clutterbench.common.stats import wilson
    from clutterbench.datasets.reader import read_samples
    from clutterbench.datasets.registry import DatasetError, open_dataset

    try:
        ds = open_dataset(a.data, store=a.store)
        if ds.manifest.get("kind") != "grasps":
            raise DatasetError(f"{a.data} is a {ds.manifest.get('kind')} dataset; expected a grasps dataset")
        clutters = ds.parent("clutters", a.store)
        graphs = open_dataset(a.graphs, store=a.store) if a.graphs else None
        if graphs is not None and graphs.manifest.get("kind") != "directions":
            raise DatasetError(f"--graphs {a.graphs} is a {graphs.manifest.get('kind')} dataset; expected a directions dataset")
    except (DatasetError, ValueError, KeyError) as e:
        print(f"grasp_report: error: {e}", file=sys.stderr)
        return 2
    splits = [s for s in a.split.split(",") if s]
    rows, category, leaf = [], {}, {}  # leaf: (clutter, object) -> nothing moves when it goes (--graphs)
    for split in splits:
        if split not in ds.manifest["splits"]:
            print(f"grasp_report: error: split {split!r} is not in {a.data} (it has {', '.join(ds.manifest['splits'])})", file=sys.stderr)
            return 2
        keys = []
        for c in read_samples(clutters.shards("clutters", split)):
            category[c["__key__"]] = [o["category"] for o in c["json"]["clutter"]["objects"]]
            keys.append(c["__key__"])
        kept = set(keys[:a.first] if a.first else keys)
        rows += [(k, r["json"]) for r in read_samples(ds.shards("grasps", split)) if (k := r["__key__"].split("_", 1)[0]) in kept]
        if graphs is not None and split in graphs.manifest["splits"]:
            for r in read_samples(graphs.shards("graphs", split)):
                leaf.update({(r["__key__"], i): not row.any() for i, row in enumerate(r["support.npy"])})

    def line(name: str, js: list[dict]) -> str:
        n, held, safe = len(js), sum(j["success"] for j in js), sum(j["safe"] for j in js)
        if not n:
            return f"| {name} | 0 | – | – |"
        (hl, hh), (sl, sh) = wilson(held / n, n), wilson(safe / n, n)
        return f"| {name} | {n} | {held} ({held / n:.2f} [{hl:.2f}, {hh:.2f}]) | {safe} ({safe / n:.2f} [{sl:.2f}, {sh:.2f}]) |"

    clear = [j for _, j in rows if j.get("cloud_hits", 0) == 0]
    by_object = collections.defaultdict(list)
    for key, j in rows:
        by_object[(key, j["object"])].append(j)
    first = {k: min((j for j in v if j.get("cloud_hits", 0) == 0), key=lambda j: j["index"]) for k, v in by_object.items()
             if any(j.get("cloud_hits", 0) == 0 for j in v)}
    print(f"{a.data} ({', '.join(splits)}): {len(by_object)} objects with candidates, {len(first)} with a clear one\n")
    # what any ranking of an object's candidates can gain over taking its first (the analytic planner's)
    lead = [min(v, key=lambda j: j["index"]) for v in by_object.values()]
    n_obj = max(1, len(by_object))
    print(f"per object: {sum(len(v) for v in by_object.values()) / n_obj:.1f} candidates; the first held "
          f"{sum(j['success'] for j in lead) / n_obj:.2f} and was safe {sum(j['safe'] for j in lead) / n_obj:.2f}; some "
          f"candidate held {sum(any(j['success'] for j in v) for v in by_object.values()) / n_obj:.2f} and was safe "
          f"{sum(any(j['safe'] for j in v) for v in by_object.values()) / n_obj:.2f} (the most a ranking can reach)\n")
    if graphs is not None and not any(k in leaf for k in first):
        print(f"grasp_report: error: --graphs {a.graphs} covers none of {a.data}'s piles", file=sys.stderr)
        return 2
    if graphs is not None:
        leaves = {k: v for k, v in by_object.items() if leaf.get(k)}
        n_leaf = max(1, len(leaves))

        def share(pick) -> str:
            return f"{sum(bool(pick(v)) for v in leaves.values()) / n_leaf:.3f}"

        print(f"leaves of {a.graphs} with candidates: {len(leaves)}; the first clear candidate held "
              f"{sum(first[k]['success'] for k in leaves if k in first) / n_leaf:.3f} and was safe "
              f"{sum(first[k]['safe'] for k in leaves if k in first) / n_leaf:.3f}; "
              f"some clear candidate held {share(lambda v: any(j['success'] for j in v if j.get('cloud_hits', 0) == 0))} and was safe "
              f"{share(lambda v: any(j['safe'] for j in v if j.get('cloud_hits', 0) == 0))} (the most a ranking of the clear ones can reach)\n")
    print("| candidates | n | held | safe |\n|---|---|---|---|")
    print(line("all", [j for _, j in rows]))
    print(line("clear of the cloud", clear))
    print(line("obstructed", [j for _, j in rows if j.get("cloud_hits", 0) > 0]))
    print(line("first clear of each object", list(first.values())))
    if graphs is not None:
        for name, want in (("leaves", True), ("not leaves", False)):
            print(line(f"first clear, {name} of {a.graphs}", [j for k, j in first.items() if leaf.get(k) is want]))
    for kind in sorted({j.get("kind", "?") for j in clear}):
        print(line(f"clear, kind {kind}", [j for j in clear if j.get("kind", "?") == kind]))
    for cat in sorted({category[k][o] for k, o in first if k in category}):
        print(line(f"first clear, {cat}", [j for (k, o), j in first.items() if category.get(k, [None] * (o + 1))[o] == cat]))
    reasons = collections.Counter(j["reason"].split(" (")[0] for j in clear if not j["success"])
    print("\nclear candidates that failed: " + ", ".join(f"{r} {n}" for r, n in reasons.most_common()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
