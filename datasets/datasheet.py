"""A datasheet (markdown) per dataset: counts, category and chain-depth histograms, label balance."""

from __future__ import annotations

import collections
import json
import os
from pathlib import Path

import numpy as np

from .manifest import load_manifest, shard_paths
from .reader import read_samples


def _json_members(paths: list[Path]):
    """The ``.json`` member of every sample, without decoding the arrays (cheap on large shards)."""
    for s in read_samples(paths, fields=["json"]):
        yield s["json"]


def _hist(values, bins=None) -> str:
    c = collections.Counter(values)
    keys = sorted(c) if bins is None else bins
    total = max(1, sum(c.values()))
    width = max(c.values(), default=1)
    rows = []
    for k in keys:
        n = c.get(k, 0)
        rows.append(f"| {k} | {n} | {n / total:.0%} | {'#' * round(20 * n / width)} |")
    return "| value | count | share | |\n|---|---|---|---|\n" + "\n".join(rows)


def datasheet(directory: str | os.PathLike) -> str:
    """Markdown datasheet of one dataset; its sections depend on the record kind."""
    directory = Path(directory)
    m = load_manifest(directory)
    kind = m.get("kind", "?")
    title = f"{m['name']}@{m['version']}" if m.get("version") else m["name"]
    out = [f"# Datasheet: {title}", "",
           f"- kind `{kind}`, scenario `{m.get('scenario', '?')}`; format {m['format_version']}, clutterbench "
           f"{m.get('code_version', '?')}, SAPIEN {m.get('sapien_version', '?')}",
           f"- generator: `{json.dumps(m['generator'], sort_keys=True)}`",
           "- lineage: " + (", ".join(f"{p['name']}@{p['version']} (manifest sha256 `{p['manifest_sha256'][:16]}…`)"
                                      for p in m.get("lineage", [])) or "none (a root dataset)"),
           f"- moved = translation > {m['thresholds']['translation'] * 100:.1f} cm or rotation > "
           f"{np.rad2deg(m['thresholds']['rotation']):.0f} deg; noise floors {m['thresholds']['floor'] * 1000:.0f} mm / "
           f"{np.rad2deg(m['thresholds'].get('rotation_floor', 0)):.0f} deg",
           f"- {len(m['shards'])} shards, {sum(s['samples'] for s in m['shards'])} samples, "
           f"{sum(s['bytes'] for s in m['shards']) / 1e6:.1f} MB"]
    splits = m.get("splits", {})
    for split in [s for s in ("train", "test") if s in splits] + sorted(set(splits) - {"train", "test"}):
        info = splits[split]
        out += ["", f"## split `{split}`", ""]
        if kind == "clutters":
            clutters = list(_json_members(shard_paths(directory, m, "clutters", split)))
            n_obj = [c["n"] for c in clutters]
            cats = [o["category"] for c in clutters for o in c["clutter"]["objects"]]
            vis = [len(c["visible"]) for c in clutters]
            null_t = np.array([c["null_translation_max"] for c in clutters]) * 1000
            null_r = np.rad2deg([c["null_rotation_max"] for c in clutters])
            rej = info.get("rejected", [])
            out += [f"{len(clutters)} clutters (seeds {info['seed_range'][0]}–{info['seed_range'][1] - 1}), {sum(n_obj)} objects "
                    f"(mean {np.mean(n_obj):.1f}, min {min(n_obj)}, max {max(n_obj)}), {np.mean(vis):.1f} visible per clutter "
                    f"on average; piles rejected: {len(rej)} of {len(rej) + len(clutters)} "
                    f"({len(rej) / max(1, len(rej) + len(clutters)):.0%}); largest null-rollout change per clutter: median "
                    f"{np.median(null_t):.2f} mm / {np.median(null_r):.2f} deg, max {np.max(null_t):.2f} mm / {np.max(null_r):.2f} deg.",
                    "", "### objects per clutter", "", _hist(n_obj), "", "### categories", "", _hist(cats)]
            if rej:
                out += ["", "### rejected piles", ""] + [f"- {r}" for r in rej]
        elif kind == "directions":
            graphs = list(_json_members(shard_paths(directory, m, "graphs", split)))
            support = [len(g["support_set"]) for g in graphs]
            depth = [g["support_depth"] for g in graphs]
            best = [b for g in graphs for b in g["best"]]
            out += [f"{len(graphs)} clutters, {info['objects']} objects, {info['rollouts']} rollouts, {info['support_edges']} "
                    f"support edges; clutters offering a target with a support set of at least 2 objects: "
                    f"{info['offers_target_2']} of {len(graphs)} ({info['offers_target_2'] / max(1, len(graphs)):.0%}).",
                    "", "### target support-set size (objects that must go first)", "", _hist(support),
                    "", "### target support-chain depth", "", _hist(depth),
                    "", "### best direction index per object (0 = straight up)", "", _hist(best)]
            if graphs and "hidden_support" in graphs[0]:
                hidden = [g for g in graphs if g["hidden_support"]]
                out += ["", f"Targets with hidden supporters (an object that must go before the target shows no point in "
                            f"the view): {len(hidden)} of {len(graphs)} ({len(hidden) / max(1, len(graphs)):.0%}); "
                            f"clutters with mutual support (two objects that each move the other under their best "
                            f"direction): {info.get('mutual_support_clutters', 0)} of {len(graphs)}."]
        elif kind == "dynamics":
            dyn = list(_json_members(shard_paths(directory, m, "dynamics", split)))
            adj = [d for d in dyn if d.get("adjacent", True)]
            by_dir = collections.defaultdict(list)
            for d in adj:
                by_dir[d["direction_index"]].append(d["moved"])
            hops = [d["hops"] for d in dyn]
            out += [f"{len(dyn)} pairs, {len(adj)} adjacent; moved: {np.mean([d['moved'] for d in dyn]):.0%} of all, "
                    f"{np.mean([d['moved'] for d in adj]) if adj else 0:.0%} of adjacent pairs"
                    + (f", {np.mean([d['moved'] for d in dyn if not d.get('adjacent', True)]):.0%} of non-adjacent pairs"
                       if len(adj) < len(dyn) else "") + ".",
                    "", "### adjacent pairs by direction", "", "| direction index | adjacent pairs | moved |", "|---|---|---|"]
            out += [f"| {k} | {len(v)} | {np.mean(v):.0%} |" for k, v in sorted(by_dir.items())]
            out += ["", "### observed-adjacency hops between i and j (-1: unreachable)", "", _hist(hops)]
        elif kind == "certificates":
            certs = list(_json_members(shard_paths(directory, m, "certificates", split)))
            n = max(1, len(certs))
            tracks = collections.Counter(c["track"] for c in certs)
            certified = [c for c in certs if c["certified"]]
            cost = m.get("cost", {}).get(split, {})
            out += [f"{len(certs)} clutters: {len(certified)} certified ({len(certified) / n:.0%}); tracks: standard "
                    f"{tracks['standard']} ({tracks['standard'] / n:.0%}), hard {tracks['hard']} ({tracks['hard'] / n:.0%}); "
                    f"certified but not leaf-first: {sum(1 for c in certified if not c['leaf_first'])}; "
                    f"{info['rollouts']} probe rollouts ({info['rollouts'] / n:.1f} per clutter), "
                    f"{info['disagreements']} live disagreements (a removal safe in a fresh scene that moved something live)"
                    + (f"; {cost['seconds_per_clutter']:.1f} s per clutter on the machine that built it" if cost else "") + ".",
                    "", "### plan length of the certified clutters", "", _hist([c["plan_length"] for c in certified]),
                    "", "### sizes of the mutual-support cycles that touch the target's support set", "",
                    _hist([len(cy) for c in certs for cy in c["mutual_support"]]),
                    "", "### why the others are not certified", "", "| reason | count |", "|---|---|"]
            why = collections.Counter(c["reason"].split(":")[0].split(" (after")[0] for c in certs if not c["certified"])
            out += [f"| {k} | {v} |" for k, v in why.most_common()]
        elif kind == "grasps":
            grasps = list(_json_members(shard_paths(directory, m, "grasps", split)))
            reasons = collections.Counter(g["reason"].split(" (")[0] for g in grasps)
            out += [f"{len(grasps)} candidate grasps: {np.mean([g['success'] for g in grasps]):.0%} held, "
                    f"{np.mean([g['safe'] for g in grasps]):.0%} safe (held and nothing else moved).",
                    "", "### outcomes", "", "| outcome | count |", "|---|---|"]
            out += [f"| {k} | {v} |" for k, v in reasons.most_common()]
    return "\n".join(out) + "\n"


def write_datasheet(directory: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Write the datasheet atomically to ``out`` (default ``<directory>/datasheet.md``)."""
    path = Path(out) if out else Path(directory) / "datasheet.md"
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(datasheet(directory))
    os.replace(tmp, path)
    return path
