"""Physics probes: deterministic what-if retrievals in fresh scenes, and the labels derived from them.

``probe(spec, i, d)`` rebuilds the settled clutter in a fresh SAPIEN scene, runs the one retrieval
step of object i along d (:mod:`clutterbench.datagen.step`: pull until clear, hold, take away,
settle) and reports every other object's translation (m) and rotation (rad) change. From a full
sweep of directions we derive direction scores, each object's best direction (fewest objects moved,
then the least disturbance), the ground-truth support graph (i -> j: retrieving i along its best
direction moves j) and the target.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .objects import ObjectGeometry
from .sim import PullConfig, Sim, MovementThresholds, pose_change
from .step import LABEL_RULE, Retrieval, retrieve

SCORE_SCALE = 0.05  # m of summed displacement at which the direction score falls to 1/e
SCORE_SCALE_ROT = float(np.deg2rad(30.0))  # rad of summed rotation with the same weight


@dataclasses.dataclass
class ProbeResult:
    """translation / rotation: (n,) change of every object (the pulled one and absent ones set to 0);
    distance: m the object was pulled (the pull goes on until it clears its neighbours)."""

    translation: np.ndarray
    rotation: np.ndarray
    distance: float = 0.0


def probe(geoms: list[ObjectGeometry], poses: np.ndarray, i: int, direction: np.ndarray,
          present: np.ndarray | None = None, pull: PullConfig = PullConfig()) -> ProbeResult:
    """The retrieval step of object i along ``direction`` in a fresh scene rebuilt from ``poses``."""
    sim = Sim.from_poses(geoms, poses, present, pull.physics)
    return probe_result(retrieve(sim, i, direction, pull), i, present, pull)


def probe_result(r: Retrieval, i: int, present: np.ndarray | None, pull: PullConfig) -> ProbeResult:
    """A probe's measurement of its retrieval step: every other present object's change."""
    dt, dr = r.change(pull.measured_held)
    dt[i] = dr[i] = 0.0
    if present is not None:
        dt[~present] = dr[~present] = 0.0
    return ProbeResult(np.nan_to_num(dt), np.nan_to_num(dr), r.distance)


def null_probe(geoms: list[ObjectGeometry], poses: np.ndarray, i: int, pull: PullConfig = PullConfig()) -> ProbeResult:
    """Object i held still for the length of a pull: the noise floor of the measurement."""
    sim = Sim.from_poses(geoms, poses, physics=pull.physics)
    before = sim.poses()
    sim.bodies[i].set_kinematic(True)
    sim.step_awake(pull.steps + pull.hold)
    dt, dr = pose_change(before, sim.poses())
    dt[i] = dr[i] = 0.0
    return ProbeResult(dt, dr)


def disturbance(translation: np.ndarray, th: MovementThresholds, rotation: np.ndarray | None = None) -> np.ndarray:
    """-log of the direction score: summed translation above the noise floor / 5 cm + summed
    rotation above the rotation floor / 30 deg. translation, rotation: (..., n) (m, rad)."""
    excess = np.clip(np.asarray(translation) - th.floor, 0.0, None).sum(-1) / SCORE_SCALE
    if rotation is not None:
        excess = excess + np.clip(np.asarray(rotation) - th.rotation_floor, 0.0, None).sum(-1) / SCORE_SCALE_ROT
    return excess


def direction_score(translation: np.ndarray, th: MovementThresholds, rotation: np.ndarray | None = None) -> np.ndarray:
    """Score in (0, 1], higher is safer: exp(-disturbance)."""
    return np.exp(-disturbance(translation, th, rotation))


def direction_rank(translation: np.ndarray, rotation: np.ndarray, th: MovementThresholds) -> tuple[np.ndarray, np.ndarray]:
    """The order of directions (label rule 2): (objects moved, disturbance), lower is better, compared
    lexicographically, so one object moved a lot beats two moved a little. (..., n) -> (...), (...)."""
    return th.moved(translation, rotation).sum(-1), disturbance(translation, th, rotation)


def best_index(translation: np.ndarray, rotation: np.ndarray, th: MovementThresholds, rule: int = LABEL_RULE) -> np.ndarray:
    """Index of the best direction along the second-to-last axis of (..., q, n) changes; ties go to
    the first direction ("up"). Rule 1 took the highest score; rule 2 ranks by :func:`direction_rank`."""
    if rule == 1:
        return np.argmax(direction_score(translation, th, rotation), axis=-1)
    count, dist = direction_rank(translation, rotation, th)
    # count is an integer < n and dist >= 0: scaling dist into [0, 1) keeps the order lexicographic
    key = count + dist / (1.0 + dist.max(axis=-1, keepdims=True)) if dist.size else count
    return np.argmin(key, axis=-1)


@dataclasses.dataclass
class SweepResult:
    """Directions sweep of every object: translation/rotation (n, q, n) [pulled, direction, other]."""

    directions: np.ndarray  # (q,3)
    translation: np.ndarray
    rotation: np.ndarray
    thresholds: MovementThresholds
    rule: int = LABEL_RULE

    @property
    def moved(self) -> np.ndarray:
        return self.thresholds.moved(self.translation, self.rotation)

    @property
    def scores(self) -> np.ndarray:
        """(n, q) direction scores."""
        return direction_score(self.translation, self.thresholds, self.rotation)

    @property
    def best_direction(self) -> np.ndarray:
        """(n,) index of the best direction per object (first wins ties, so 'up' is preferred)."""
        return best_index(self.translation, self.rotation, self.thresholds, self.rule)

    def support_graph(self) -> np.ndarray:
        """(n,n) bool, [i, j] = retrieving i along its best direction moves j."""
        n = self.translation.shape[0]
        return self.moved[np.arange(n), self.best_direction]


def sweep(geoms: list[ObjectGeometry], poses: np.ndarray, directions: np.ndarray,
          th: MovementThresholds = MovementThresholds(), pull: PullConfig = PullConfig(), progress=None, rule: int = LABEL_RULE) -> SweepResult:
    n, q = len(geoms), len(directions)
    tr = np.zeros((n, q, n))
    ro = np.zeros((n, q, n))
    for i in range(n):
        for k, d in enumerate(directions):
            r = probe(geoms, poses, i, d, pull=pull)
            tr[i, k], ro[i, k] = r.translation, r.rotation
            if progress is not None:
                progress(1)
    return SweepResult(directions, tr, ro, th, rule)


def transitive_closure(adj: np.ndarray) -> np.ndarray:
    reach = adj.copy().astype(bool)
    for k in range(len(reach)):
        reach |= reach[:, [k]] & reach[[k], :]
    np.fill_diagonal(reach, False)
    return reach


def choose_target(support: np.ndarray, visible: np.ndarray, seed: int = 0, min_support: int = 2) -> int:
    """Target rule: a visible object whose transitive support set (objects that must go first)
    holds at least ``min_support`` objects, drawn uniformly with ``seed``; when no object qualifies,
    the visible object with the largest support set (ties: lowest id).

    Drawing among the qualifying objects, rather than taking the largest set, keeps targets spread
    over the pile: the largest set is nearly always the bottom tray or book under everything.
    """
    size = transitive_closure(support).sum(1)
    size = np.where(visible, size, -1)
    candidates = np.flatnonzero(size >= min_support)
    if len(candidates):
        return int(np.random.default_rng([seed, 11]).choice(candidates))
    return int(np.argmax(size))


def longest_chain(adj: np.ndarray, start: int) -> int:
    """Objects on the longest support chain below ``start`` (0 when it supports nothing).

    adj[i, j] = i supports j. Mutual supports (cycles) are broken by dropping the edges that close
    a cycle in a depth-first search from ``start``; the longest path of the rest is memoised.
    """
    n = len(adj)
    state = np.zeros(n, dtype=np.int8)  # 0 unseen, 1 on the DFS stack, 2 done
    memo = np.zeros(n, dtype=np.int64)

    def visit(u: int) -> int:
        state[u] = 1
        best = 0
        for v in np.flatnonzero(adj[u]):
            v = int(v)
            if state[v] == 1:  # back edge: part of a mutual-support cycle
                continue
            best = max(best, 1 + (visit(v) if state[v] == 0 else memo[v]))
        state[u] = 2
        memo[u] = best
        return best

    return int(visit(int(start)))


def graph_hops(adj: np.ndarray) -> np.ndarray:
    """(n,n) int breadth-first hop counts over an undirected adjacency; -1 where unreachable."""
    n = len(adj)
    hops = np.full((n, n), -1, dtype=np.int64)
    for s in range(n):
        hops[s, s] = 0
        frontier = [s]
        while frontier:
            nxt = []
            for u in frontier:
                for v in np.flatnonzero(adj[u]):
                    if hops[s, v] < 0:
                        hops[s, v] = hops[s, u] + 1
                        nxt.append(int(v))
            frontier = nxt
    return hops
