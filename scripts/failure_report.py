"""Which module's errors cause the failed episodes of an evaluation run.

    .venv/bin/python scripts/failure_report.py RUN [RUN ...]      (a run folder of `clutterbench eval`)

For every failed episode, the first step that moved another object is blamed on
- "direction": the chosen direction was not within the tolerance of the best probed one;
- "missed relation": an object that moved was not in the method's graph as supported by the object
  retrieved, split by why (each step records the retrieved object's neighbours in the view):
  - "mutual": the moved object supports the retrieved one in the graph (an ancestor), so the query
    was skipped under the paper's no-mutual-support assumption; no leaf-first order avoids it;
  - "not adjacent": it was not within the adjacency distance of the retrieved object in the view,
    so it was never asked about;
  - "said no": it was asked about and the dynamics answer was "does not move" (for the oracle:
    the probe on the rebuilt state and the live execution disagree);
- "target too early": the step retrieved the target itself (split by why, as below);
- "other": the relation was predicted and the direction was fine (e.g. the removal let something fall);
plus "step limit" (nothing moved but the target was not out) and "grasp" (gripper execution).
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

from clutterbench.eval.solver import SupportGraph


def blame(rec: dict) -> str:
    for s in rec["step_records"]:
        if s.get("grasp") is not None and not s.get("retrieved", True) and not s["moved"]:
            continue
        if not s["moved"]:
            continue
        if s.get("grasp") is not None and not s["grasp"].get("success", True):
            return "grasp"
        dc = s.get("direction_check")
        if dc is not None and not dc["ok"]:
            return "direction"
        graph = s.get("graph") or {}
        edges = [tuple(e) for e in graph.get("edges", [])]
        children = {j for i, j in edges if i == s["obj"]}
        missed = [m for m in s["moved"] if m not in children]
        kind = "target too early" if s["obj"] == rec["target"] else "missed relation"
        if missed:
            return f"{kind}: " + _why_missed(missed[0], s["obj"], edges, s.get("neighbours"))
        return kind if kind == "target too early" else "other"
    return "step limit" if not rec["target_retrieved"] else "other"


def _why_missed(m: int, obj: int, edges: list[tuple[int, int]], neighbours) -> str:
    graph = SupportGraph(obj)
    for i, j in edges:
        graph.children.setdefault(i, set()).add(j)
    if m in graph.ancestors(obj):
        return "mutual"
    if neighbours is None:
        return "unknown"
    return "said no" if m in neighbours else "not adjacent"


def _cell(c: Counter, kind: str) -> str:
    """The count of a kind, with its split by why in brackets."""
    parts = {k.split(": ", 1)[1]: v for k, v in c.items() if k.startswith(kind + ": ")}
    total = c.get(kind, 0) + sum(parts.values())
    if not parts:
        return str(total)
    return f"{total} (" + ", ".join(f"{k} {v}" for k, v in sorted(parts.items())) + ")"


def main(runs: list[str]) -> int:
    for run in runs:
        for ep_dir in sorted(Path(run).glob("**/episodes")):
            print(f"## {ep_dir.parent}")
            print("| method | episodes | failed | " + " | ".join(KINDS) + " |")
            print("|---|---|---|" + "---|" * len(KINDS))
            for m in sorted(p.name for p in ep_dir.iterdir()):
                recs = [json.loads(p.read_text()) for p in sorted((ep_dir / m).glob("*.json"))]
                c = Counter(blame(r) for r in recs if not r["success"])
                print(f"| {m} | {len(recs)} | {sum(c.values())} | " + " | ".join(_cell(c, k) for k in KINDS) + " |")
            print()
    return 0


KINDS = ["missed relation", "direction", "target too early", "grasp", "step limit", "other"]

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
