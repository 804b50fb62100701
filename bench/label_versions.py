"""Label agreement of two directions datasets made from the same clutters, read from their shards
(no physics): a release made under one retrieval step against the same clutters' sweeps under
another, on every pile both hold rather than the few that ``bench/labels.py`` re-simulates.

    .venv/bin/python bench/label_versions.py kitchen-directions@1.0.0 kitchen-directions@1.2.0 --store runs/store

Over the (clutter, object) sweeps both datasets hold: the moved labels of every (pulled, direction,
other) triple, each object's best direction, the ground-truth support graphs' entries, and the share
of moved labels in each; 95% CI from a bootstrap over whole clutters. There is no floor here (that
needs a re-simulation, ``bench/labels.py``), so read it beside that bench's floor rows.
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

from clutterbench.common.stats import cluster_bootstrap
from clutterbench.datasets.manifest import DatasetError
from clutterbench.datasets.reader import read_samples
from clutterbench.datasets.registry import open_dataset


def sweeps(ds, split: str) -> tuple[dict, dict]:
    """(clutter key, object) -> (moved (q, n) bool, best direction); clutter key -> support graph (n, n)."""
    objects = {}
    for s in read_samples(ds.shards("directions", split), fields=["moved.npy", "json"]):
        clutter, obj = s["__key__"].split("_o")
        objects[(clutter, int(obj))] = (s["moved.npy"].astype(bool), int(s["json"]["best"]))
    graphs = {s["__key__"]: s["support.npy"].astype(bool) for s in read_samples(ds.shards("graphs", split), fields=["support.npy"])}
    return objects, graphs


def interval(values: list[float], clusters: list[str]) -> str:
    iv = cluster_bootstrap(values, clusters)
    return f"{iv.mean:.3f} [{iv.low:.3f}, {iv.high:.3f}]" if np.isfinite(iv.low) else f"{iv.mean:.3f}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", help="the reference directions dataset, NAME@VERSION or a folder")
    p.add_argument("b", help="the compared directions dataset of the same clutters")
    p.add_argument("--store", default=None, help="dataset store of both")
    p.add_argument("--split", default="test", help="split compared (default: test)")
    args = p.parse_args()
    try:
        a, b = (open_dataset(x, store=args.store) for x in (args.a, args.b))
    except (DatasetError, FileNotFoundError, ValueError) as e:
        raise SystemExit(f"bench/label_versions.py: {e}")
    for ds in (a, b):
        if ds.kind != "directions":
            raise SystemExit(f"bench/label_versions.py: {ds.ref} holds {ds.kind} records, expected a directions dataset")
        if args.split not in ds.manifest["splits"]:
            raise SystemExit(f"bench/label_versions.py: {ds.ref} has no {args.split!r} split (it has {', '.join(ds.manifest['splits'])})")
    parents = [{e["kind"]: e["manifest_sha256"] for e in ds.manifest["lineage"]}.get("clutters") for ds in (a, b)]
    if parents[0] != parents[1]:
        raise SystemExit(f"bench/label_versions.py: {a.ref} and {b.ref} were made from different clutters datasets "
                         f"(parent manifests {str(parents[0])[:16]}… and {str(parents[1])[:16]}…); compare sweeps of the same clutters")
    (oa, ga), (ob, gb) = sweeps(a, args.split), sweeps(b, args.split)
    both = sorted(set(oa) & set(ob))
    if not both:
        raise SystemExit(f"bench/label_versions.py: {a.ref} and {b.ref} share no swept object in their {args.split} split")
    per = collections.defaultdict(lambda: np.zeros(5))  # equal, triples, moved in a, moved in b, best equal
    for key in both:
        (ma, best_a), (mb, best_b) = oa[key], ob[key]
        if ma.shape != mb.shape:
            raise SystemExit(f"bench/label_versions.py: {key[0]} object {key[1]} was swept along {ma.shape[0]} directions in "
                             f"{a.ref} and {mb.shape[0]} in {b.ref}; compare sweeps of the same probe set")
        others = np.ones(ma.shape, bool)
        others[:, key[1]] = False  # the pulled object itself is no label
        per[key[0]] += [(ma == mb)[others].sum(), others.sum(), ma[others].sum(), mb[others].sum(), best_a == best_b]
    objects = collections.Counter(c for c, _ in both)
    clutters = sorted(per)
    graph_keys = sorted(set(ga) & set(gb) & set(clutters))
    graph = [float((ga[c] == gb[c])[~np.eye(len(ga[c]), dtype=bool)].mean()) for c in graph_keys]
    print(f"\n{b.ref} against {a.ref}, {args.split} split: {len(clutters)} clutters, {len(both)} swept objects "
          "(95% CI over clutters)\n")
    for ds in (a, b):
        print(f"- {ds.ref}: retrieval step {ds.manifest.get('pull', 'not recorded (the old step)')}")
    print("\n| moved labels | best direction | support-graph entries | whole graphs | moved share, a | moved share, b |")
    print("|---|---|---|---|---|---|")
    row = [interval([per[c][0] / per[c][1] for c in clutters], clutters),
           interval([per[c][4] / objects[c] for c in clutters], clutters),
           interval(graph, graph_keys) if graph else "–",
           f"{np.mean([g == 1.0 for g in graph]):.3f}" if graph else "–",
           interval([per[c][2] / per[c][1] for c in clutters], clutters),
           interval([per[c][3] / per[c][1] for c in clutters], clutters)]
    print("| " + " | ".join(row) + " |")
    d = [(per[c][3] - per[c][2]) / per[c][1] for c in clutters]
    print(f"\nmoved share b − a: {interval(d, clutters)} (paired over clutters)")


if __name__ == "__main__":
    main()
