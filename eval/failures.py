"""Which module's error caused each failed episode.

For every failed episode, the first step that moved another object is blamed on
- "direction": the chosen direction moved another object while one of the probed directions moved
  none (where every probed direction moves something, no direction could have saved the step: the
  object was not free to go yet, and the step is blamed on the relations below);
- "missed relation": an object that moved was not in the method's graph as supported by the object
  retrieved, split by why (each step records the retrieved object's neighbours in the view):
  - "mutual": the moved object supports the retrieved one in the graph (an ancestor), so the query
    was skipped under the paper's no-mutual-support assumption; no leaf-first order avoids it;
  - "hidden": it had no point in the view at all, so no method that reads the view could ask
    about it (records from before steps kept what was visible count these as "not adjacent");
  - "not adjacent": it was seen, but not within the adjacency distance of the retrieved object in
    the view, so it was never asked about;
  - "said no": it was asked about and the dynamics answer was "does not move" (for the oracle:
    the probe on the rebuilt state and the live execution disagree); step records' ``asked`` keep
    the P(moved) the dynamics gave (the oracle's probe: 0 or 1), so the report says what another
    relation threshold would decide;
  where several missed objects moved, the most direct reason any of them has is named (mutual,
  then said no, then hidden, then not adjacent: a distant object most often moved through a
  neighbour that was asked about);
- "target too early": the step retrieved the target itself (split by why, as above);
- "other": the relation was predicted and the direction was fine;
plus "step limit" (nothing moved but the target was not out) and "grasp" (gripper execution).
"""

from __future__ import annotations

from collections import Counter

from .solver import SupportGraph

FAILURE_KINDS = ["missed relation", "direction", "target too early", "grasp", "step limit", "other"]
# where several missed objects moved in one step, the reason named is the first of these that any of
# them has: a mutual pair, then a neighbour the model was asked about, then a hidden object, then a
# seen but distant one (most often pushed through one of the others)
WHY_ORDER = ["mutual", "said no", "hidden", "not adjacent", "unknown"]


def blame(rec: dict) -> str:
    """The cause of a failed episode's first disturbing step (module docstring)."""
    return _first_disturbing(rec)[0]


def said_no_probability(rec: dict) -> float | None:
    """For a failure blamed on a neighbour the predictor "said no" about: the largest P(moved) it gave,
    in that step, for the retrieved object moving any of the neighbours that moved unpredicted (a
    relation threshold below it would have put that relation in the graph). None for other failures
    and for records that predate step records' ``asked``."""
    why, s, said_no = _first_disturbing(rec)
    if not why.endswith("said no") or "asked" not in s:
        return None
    p = [pk for i, j, pk in s["asked"] if i == s["obj"] and j in said_no]
    return max(p) if p else None


def _first_disturbing(rec: dict) -> tuple[str, dict | None, list[int]]:
    """(the blame, the first step that moved another object, the movers missed as "said no" there)."""
    for s in rec["step_records"]:
        if not s["moved"]:
            continue
        if s.get("grasp") is not None and not s["grasp"].get("success", True):
            return "grasp", s, []
        dc = s.get("direction_check")
        if dc is not None and not dc["ok"] and dc.get("best_moved", 0) == 0:
            return "direction", s, []
        graph = s.get("graph") or {}
        edges = [tuple(e) for e in graph.get("edges", [])]
        children = {j for i, j in edges if i == s["obj"]}
        missed = [m for m in s["moved"] if m not in children]
        kind = "target too early" if s["obj"] == rec["target"] else "missed relation"
        if missed:
            # several objects can move in one step, one of them pushed through another: the
            # cause is the most direct one (module docstring, WHY_ORDER)
            graph = SupportGraph(s["obj"])
            for i, j in edges:
                graph.children.setdefault(i, set()).add(j)
            parents = graph.ancestors(s["obj"])
            whys = [_why_missed(m, parents, s.get("neighbours"), s.get("visible")) for m in missed]
            return f"{kind}: " + min(whys, key=WHY_ORDER.index), s, [m for m, w in zip(missed, whys) if w == "said no"]
        return (kind if kind == "target too early" else "other"), s, []
    return ("step limit" if not rec["target_retrieved"] else "other"), None, []


def _why_missed(m: int, ancestors: set[int], neighbours, visible=None) -> str:
    """Why moved object ``m`` was missed; ``ancestors``: the retrieved object's ancestors in the method's graph."""
    if m in ancestors:
        return "mutual"
    if neighbours is None:
        return "unknown"
    if m in neighbours:
        return "said no"
    return "hidden" if visible is not None and m not in visible else "not adjacent"


def failure_counts(records) -> Counter:
    return Counter(blame(r) for r in records if not r["success"])


SAID_NO_CUTS = (0.4, 0.3, 0.2, 0.1)


def said_no_summary(records) -> dict | None:
    """The P(moved) of :func:`said_no_probability` over the failed episodes that record it: n, median,
    quartiles, and how many lie above each of :data:`SAID_NO_CUTS` (None when none records it)."""
    import numpy as np

    p = np.array([q for r in records if not r["success"] for q in [said_no_probability(r)] if q is not None])
    if not len(p):
        return None
    return {"n": int(len(p)), "median": float(np.median(p)), "q25": float(np.quantile(p, 0.25)),
            "q75": float(np.quantile(p, 0.75)), "above": {str(c): int((p > c).sum()) for c in SAID_NO_CUTS}}


def failure_cell(c: Counter, kind: str) -> str:
    """The count of a kind, with its split by why in brackets."""
    parts = {k.split(": ", 1)[1]: v for k, v in c.items() if k.startswith(kind + ": ")}
    total = c.get(kind, 0) + sum(parts.values())
    if not parts:
        return str(total)
    return f"{total} (" + ", ".join(f"{k} {v}" for k, v in sorted(parts.items())) + ")"
