"""A datasheet (markdown) per dataset: counts, category and chain-depth histograms, label balance."""

from __future__ import annotations

import collections
import json
import os
import tarfile
from pathlib import Path

import numpy as np

from .manifest import load_manifest, shard_paths


def _json_members(paths: list[Path]):
    """The ``.json`` member of every sample, without decoding the arrays (cheap on large shards)."""
    for p in paths:
        with tarfile.open(p) as tar:
            for m in tar:
                if m.name.endswith(".json"):
                    yield json.load(tar.extractfile(m))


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
    directory = Path(directory)
    m = load_manifest(directory)
    gen = m["generator"]
    out = [f"# Datasheet: {m['name']} ({directory.name})", "",
           f"- format {m['format_version']}, clutterbench {m.get('code_version', '?')}, SAPIEN {m.get('sapien_version', '?')}, "
           f"config hash `{m.get('config_hash', '?')}`",
           f"- generator: `{json.dumps(gen, sort_keys=True)}`",
           f"- moved = translation > {m['thresholds']['translation'] * 100:.1f} cm or rotation > "
           f"{np.rad2deg(m['thresholds']['rotation']):.0f} deg; noise floors {m['thresholds']['floor'] * 1000:.0f} mm / "
           f"{np.rad2deg(m['thresholds'].get('rotation_floor', 0)):.0f} deg",
           f"- {len(m['shards'])} shards, {sum(s['bytes'] for s in m['shards']) / 1e6:.1f} MB"]
    rejected = m.get("summary", {}).get("rejected", [])
    splits = m.get("summary", {}).get("splits", {})
    accepted = sum(s["clutters"] for s in splits.values())
    out.append(f"- piles rejected: {len(rejected)} of {len(rejected) + accepted} "
               f"({len(rejected) / max(1, len(rejected) + accepted):.0%})" + (f"; reasons: {'; '.join(rejected[:5])}" if rejected else ""))
    for split in sorted(splits):
        clutters = list(_json_members(shard_paths(directory, m, "clutters", split)))
        dyn = list(_json_members(shard_paths(directory, m, "dynamics", split)))
        n_obj = [c["n"] for c in clutters]
        cats = [o["category"] for c in clutters for o in c["clutter"]["objects"]]
        support = [len(c.get("support_set", [])) for c in clutters]
        depth = [c.get("support_depth", 0) for c in clutters]
        null_t = np.array([c.get("null_translation_max", np.nan) for c in clutters]) * 1000
        null_r = np.rad2deg([c.get("null_rotation_max", np.nan) for c in clutters])
        labelled = all("support_set" in c for c in clutters)
        summary = f"{len(clutters)} clutters, {sum(n_obj)} objects (mean {np.mean(n_obj):.1f}, min {min(n_obj)}, max {max(n_obj)})"
        if labelled:
            summary += (f"; targets with a support set of at least 2 objects: {np.mean(np.array(support) >= 2):.0%}; "
                        f"largest null-rollout change per clutter: median {np.median(null_t):.2f} mm / {np.median(null_r):.2f} deg, "
                        f"max {np.max(null_t):.2f} mm / {np.max(null_r):.2f} deg")
        out += ["", f"## split `{split}`", "", summary + ".",
                "", "### objects per clutter", "", _hist(n_obj),
                "", "### categories", "", _hist(cats)]
        if labelled:
            out += ["", "### target support-set size (objects that must go first)", "", _hist(support),
                    "", "### target support-chain depth", "", _hist(depth)]
        else:
            out += ["", "(support sets and chain depths are not recorded in this dataset's format)"]
        if dyn:
            adj = [d for d in dyn if d.get("adjacent", True)]
            by_dir = collections.defaultdict(list)
            for d in adj:
                by_dir[d["direction_index"]].append(d["moved"])
            out += ["", "### dynamics label balance", "",
                    f"{len(dyn)} pairs, {len(adj)} adjacent; moved: {np.mean([d['moved'] for d in dyn]):.0%} of all, "
                    f"{np.mean([d['moved'] for d in adj]):.0%} of adjacent pairs"
                    + (f", {np.mean([d['moved'] for d in dyn if not d.get('adjacent', True)]):.0%} of non-adjacent pairs" if len(adj) < len(dyn) else "") + ".",
                    "", "| direction index | adjacent pairs | moved |", "|---|---|---|"]
            out += [f"| {k} | {len(v)} | {np.mean(v):.0%} |" for k, v in sorted(by_dir.items())]
        grasps = list(_json_members(shard_paths(directory, m, "grasps", split)))
        if grasps:
            reasons = collections.Counter(g["reason"].split(" (")[0] for g in grasps)
            out += ["", "### grasps (floating gripper)", "",
                    f"{len(grasps)} candidate grasps: {np.mean([g['success'] for g in grasps]):.0%} held, "
                    f"{np.mean([g['safe'] for g in grasps]):.0%} safe (held and nothing else moved); outcomes: "
                    + ", ".join(f"{k} {v}" for k, v in reasons.most_common()) + "."]
    return "\n".join(out) + "\n"


def write_datasheet(directory: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Write the datasheet atomically to ``out`` (default ``<directory>/datasheet.md``)."""
    path = Path(out) if out else Path(directory) / "datasheet.md"
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(datasheet(directory))
    os.replace(tmp, path)
    return path
