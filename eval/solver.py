"""Clutter solver: recursive broadcasting of support relations from the target (paper §IV-E).

The solver knows nothing about models or physics. It asks three questions through callables:

- ``direction(i) -> (3,)``: the retrieval direction of object i (the direction predictor);
- ``neighbours(i) -> iterable[int]``: objects adjacent to i in the current observation;
- ``dynamics(queries) -> (Q,)``: for a batch of (i, j, d), the probability that retrieving i along d
  moves j (the local dynamics predictor). All queries of one frontier level form one batch.

Edges point from supporter to supported: ``i -> j`` means j must be retrieved before i.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Iterable, Sequence

import numpy as np

from ..common.configs import check_options, miss_cost_int, open_probability, option, optional

Query = tuple[int, int, np.ndarray]


@dataclasses.dataclass
class SupportGraph:
    """A DAG over object ids rooted at the target. ``children[i]`` = objects i supports."""

    target: int
    children: dict[int, set[int]] = dataclasses.field(default_factory=dict)
    directions: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)
    queries: int = 0
    batches: int = 0

    def __post_init__(self) -> None:
        self.children.setdefault(self.target, set())

    @property
    def nodes(self) -> set[int]:
        return set(self.children)

    def parents(self, j: int) -> set[int]:
        return {i for i, c in self.children.items() if j in c}

    def ancestors(self, j: int) -> set[int]:
        seen, stack = set(), [j]
        while stack:
            for p in self.parents(stack.pop()):
                if p not in seen:
                    seen.add(p)
                    stack.append(p)
        return seen

    def add_edge(self, i: int, j: int) -> bool:
        """Add i -> j unless it would close a cycle (j already an ancestor of i, or j == i)."""
        if j == i or j in self.ancestors(i) or j in self.children.get(i, ()):
            return False
        self.children.setdefault(i, set()).add(j)
        self.children.setdefault(j, set())
        return True

    def remove_node(self, k: int) -> None:
        self.children.pop(k, None)
        for c in self.children.values():
            c.discard(k)

    def remove_edge(self, i: int, j: int) -> None:
        self.children.get(i, set()).discard(j)

    def prune(self) -> list[int]:
        """Drop the nodes no longer reachable from the target; returns them."""
        seen, stack = {self.target}, [self.target]
        while stack:
            for c in self.children.get(stack.pop(), ()):
                if c not in seen:
                    seen.add(c)
                    stack.append(c)
        gone = sorted(k for k in self.children if k not in seen)
        for k in gone:
            self.remove_node(k)
        return gone

    def edges(self) -> list[tuple[int, int]]:
        return sorted((int(i), int(j)) for i, c in self.children.items() for j in c)

    def to_json(self) -> dict:
        return {"target": self.target, "edges": [list(e) for e in self.edges()], "queries": self.queries,
                "directions": {str(k): [float(x) for x in v] for k, v in sorted(self.directions.items())}}


FALLBACKS = ("none", "least-disturbance")


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """``relation_threshold``: P(moved) above which j counts as supported by i. ``max_levels`` bounds the recursion.

    ``fallback``: what happens when the leaf chosen for retrieval is predicted to move a neighbour
    (mutual support: the paper's solver skips the queries about a node's parents, so it cannot see
    it). ``none`` (the paper) retrieves it anyway; ``least-disturbance`` asks about every neighbour
    of the leaf, parents included, and when one is predicted to move, retrieves instead the
    (object, direction) of the graph with the fewest predicted movers, then the least summed
    P(moved), over each node's predicted direction and ``fallback_q`` hemisphere directions.

    ``recheck`` (graph adjustment, on by default): before a node is retrieved, its parents are asked
    again, with their directions on the current observation, whether they still move it; edges that
    no longer hold are dropped, and nodes no longer reachable from the target leave the graph. The
    paper's graph adjustment only adds edges, so an edge made stale by earlier removals (the
    target's first direction moved an object that its direction now leaves alone) kept the solver
    retrieving objects it no longer needed to touch, some of them mutually supported.
    """

    relation_threshold: float = option(0.5, "P(moved) above which a predicted relation counts as support",
                                       check=open_probability)
    miss_cost: int | None = option(None, "take each method's relation threshold from its relation model's checkpoint: "
                                         "the threshold calibrated on validation clutters for this cost of a missed "
                                         "relation, in false ones (1: the most accurate; metrics.json calibration "
                                         "by_miss_cost); models without a calibration keep --relation-threshold",
                                   check=optional(miss_cost_int), default_text="off")
    max_levels: int = 32
    fallback: str = "none"
    fallback_q: int = 9
    recheck: bool = True

    def __post_init__(self) -> None:
        check_options(self)
        if not isinstance(self.max_levels, int) or self.max_levels < 1:
            raise ValueError(f"solver max_levels must be a positive integer, got {self.max_levels!r}")
        if self.fallback not in FALLBACKS:
            raise ValueError(f"solver fallback {self.fallback!r} must be one of {', '.join(FALLBACKS)}")
        if not isinstance(self.fallback_q, int) or self.fallback_q < 1 or (self.fallback_q - 1) % 2:
            raise ValueError(f"solver fallback_q {self.fallback_q!r} must be 1 + 2k hemisphere directions")


def broadcast(
    graph: SupportGraph,
    start: Sequence[int],
    direction: Callable[[int], np.ndarray],
    neighbours: Callable[[int], Iterable[int]],
    dynamics: Callable[[list[Query]], np.ndarray],
    cfg: SolverConfig = SolverConfig(),
    present: Callable[[int], bool] = lambda k: True,
) -> set[int]:
    """Grow ``graph`` level by level from ``start``; returns the nodes that were new to the graph.

    For every frontier node i: d_i from the direction predictor, then one LDP query per neighbour j
    that is present and not one of i's parents (under the paper's no-mutual-support assumption).
    """
    new_nodes: set[int] = set()
    frontier = list(dict.fromkeys(start))
    expanded: set[int] = set()
    for _ in range(cfg.max_levels):
        if not frontier:
            break
        queries: list[Query] = []
        for i in frontier:
            expanded.add(i)
            d = graph.directions.get(i)
            if d is None:
                d = graph.directions[i] = np.asarray(direction(i), dtype=np.float64)
            skip = graph.parents(i)
            for j in sorted({int(x) for x in neighbours(i)}):
                if j != i and j not in skip and present(j):
                    queries.append((i, j, d))
        if not queries:
            break
        probs = np.asarray(dynamics(queries), dtype=np.float64).reshape(-1)
        graph.queries += len(queries)
        graph.batches += 1
        nxt = []
        for (i, j, _), p in zip(queries, probs):
            if p > cfg.relation_threshold:
                if j not in graph.children:
                    new_nodes.add(j)
                if graph.add_edge(i, j) and j not in expanded and j not in nxt:
                    nxt.append(j)
        frontier = nxt
    return new_nodes


def next_to_retrieve(graph: SupportGraph, height: Callable[[int], float]) -> int:
    """A node that supports nothing still in the graph; the target only when it is the last node.

    Among several leaves the highest (largest ``height``) goes first, then the lowest id.
    """
    leaves = [k for k, c in graph.children.items() if not c and k != graph.target]
    if not leaves:
        return graph.target
    return min(leaves, key=lambda k: (-height(k), k))
