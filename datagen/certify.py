"""Certificates: a safe retrieval plan found on the simulator's privileged state, or why there is none.

A *plan* is a sequence of (object, direction) removals that ends with the target. Every removal is
checked twice, with the one retrieval step of :mod:`clutterbench.datagen.step`:

1. in a freshly rebuilt scene of the remaining objects at the poses the episode has reached: it
   must move no remaining object beyond the movement thresholds;
2. then live, in the evaluator's own :class:`~clutterbench.datagen.episode.RetrievalEnv`, which
   carries its physics over from step to step as an episode does. A removal that the fresh scene
   calls safe but that moves something live is a *disagreement*: it is recorded, banned at that
   state, the episode is rebuilt and replayed up to it, and the search goes on.

So a certificate is a plan that an episode, replayed action by action, solves.

The search is greedy with backtracking, bounded by ``CertifyConfig.max_rollouts``. Candidates come
from the ground-truth support graph of the directions sweep: while objects of the target's support
set remain, they are tried leaves first (supporting no remaining object), higher first; the target
itself is tried when its support set is gone, and after the candidates otherwise. Each candidate
tries the probe directions in the sweep's order for it (fewest objects moved, then the least
disturbance). A state from which no removal leads on is marked dead and the search backs up.

A plan is *leaf-first* when each object it removes before the target supports no remaining object
in the ground-truth graph, which is the paper's no-mutual-support assumption holding: such
clutters form the ``standard`` track, every other clutter the ``hard`` track.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .clutter import ClutterSpec
from .episode import Action, EpisodeConfig, RetrievalEnv
from .probe import direction_rank, probe, transitive_closure
from .sim import MovementThresholds

TRACKS = ("standard", "hard")


@dataclasses.dataclass(frozen=True)
class CertifyConfig:
    """``max_rollouts``: fresh-scene probes the search may spend per clutter; ``max_disagreements``:
    live disagreements after which the clutter is given up."""

    max_rollouts: int = 400
    max_disagreements: int = 4


def mutual_support_cycles(support: np.ndarray, among: np.ndarray | None = None) -> list[list[int]]:
    """Strongly connected components with more than one object of the support graph (restricted to
    the objects ``among``): sets of objects that, directly or through others, support each other."""
    n = len(support)
    keep = np.ones(n, bool) if among is None else np.asarray(among, bool)
    reach = transitive_closure(np.asarray(support, bool) & keep[:, None] & keep[None, :])
    both = reach & reach.T
    seen, out = set(), []
    for i in range(n):
        if i in seen or not both[i].any():
            continue
        comp = sorted({i, *np.flatnonzero(both[i]).tolist()})
        seen.update(comp)
        out.append([int(k) for k in comp])
    return out


class _Search:
    def __init__(self, spec: ClutterSpec, target: int, support: np.ndarray, translation: np.ndarray, rotation: np.ndarray,
                 directions: np.ndarray, episode: EpisodeConfig, cfg: CertifyConfig, seed: int):
        self.spec, self.target, self.episode, self.cfg, self.seed = spec, int(target), episode, cfg, int(seed)
        self.support = np.asarray(support, bool)
        self.dirs = np.asarray(directions, np.float64)
        self.th: MovementThresholds = episode.thresholds
        self.n = len(self.support)
        self.needed = transitive_closure(self.support)[self.target]  # objects that must go before the target
        # each object's probe directions in the sweep's order (fewest moved, then least disturbance)
        count, dist = direction_rank(translation, rotation, self.th)
        self.order = [np.lexsort((dist[i], count[i])).tolist() for i in range(self.n)]
        self.rollouts = 0
        self.cache: dict[tuple, bool] = {}
        self.dead: set[frozenset] = set()
        self.banned: set[tuple] = set()
        self.disagreements: list[dict] = []
        self.stuck: list[np.ndarray] = []  # the present-masks of the states the search got stuck in

    def fresh_env(self, plan: list[tuple[int, int]]) -> RetrievalEnv:
        env = RetrievalEnv(self.spec, self.target, self.episode, self.seed)
        for o, k in plan:
            env.step(Action(o, self.dirs[k]))
        return env

    def safe(self, env: RetrievalEnv, o: int, k: int) -> bool:
        key = (env.state_key(), o, k)
        if key not in self.cache:
            r = probe(env.geoms, env.poses(), o, self.dirs[k], env.present, self.episode.pull)
            self.rollouts += 1
            self.cache[key] = not self.th.moved(r.translation, r.rotation).any()
        return self.cache[key]

    def candidates(self, env: RetrievalEnv) -> list[int]:
        present = env.present
        rest = [int(k) for k in np.flatnonzero(present & self.needed)]
        if not rest:
            return [self.target]
        poses = env.poses()

        def key(k):
            leaf = not (self.support[k] & present).any()
            return (not leaf, -poses[k, 2], k)

        return sorted(rest, key=key) + [self.target]

    def run(self) -> dict:
        plan: list[tuple[int, int]] = []
        env = self.fresh_env(plan)
        while True:
            removed = frozenset(np.flatnonzero(~env.present).tolist())
            step = None
            for o in self.candidates(env):
                if o != self.target and removed | {o} in self.dead:
                    continue
                for k in self.order[o]:
                    if (removed, o, k) in self.banned:
                        continue
                    if self.rollouts >= self.cfg.max_rollouts:
                        return self.result(plan, False, "search bound: "
                                           f"{self.cfg.max_rollouts} probe rollouts spent without a safe plan")
                    if self.safe(env, o, k):
                        step = (o, k)
                        break
                if step is not None:
                    break
            if step is None:  # no removal leads on from here
                self.stuck.append(env.present.copy())
                if not plan:
                    return self.result(plan, False, self.why_stuck())
                self.dead.add(removed)
                plan = plan[:-1]
                env = self.fresh_env(plan)
                continue
            res = env.step(Action(step[0], self.dirs[step[1]]))
            if res.moved or res.fell:
                # the fresh scene said safe, the live episode moved something: not a certificate
                self.disagreements.append({"plan": [list(p) for p in plan], "object": step[0], "direction": step[1],
                                           "moved": res.moved, "fell": res.fell})
                self.banned.add((removed, *step))
                if len(self.disagreements) >= self.cfg.max_disagreements:
                    return self.result(plan, False, f"{len(self.disagreements)} removals safe in a fresh scene "
                                                    "moved objects in the live episode")
                env = self.fresh_env(plan)
                continue
            plan.append(step)
            if step[0] == self.target:
                ok = env.success
                return self.result(plan, ok, "" if ok else "the live episode did not succeed")

    def why_stuck(self) -> str:
        """Why the search found no plan, said of the state it reached with the most objects gone."""
        present = min(self.stuck, key=lambda m: (int(m.sum()), m.tobytes()))
        rest = [int(k) for k in np.flatnonzero(present & self.needed)] + [self.target]
        mine = [c for c in mutual_support_cycles(self.support, present) if set(c) & set(rest)]
        gone = np.flatnonzero(~present).tolist()
        after = f" (after removing {', '.join(map(str, gone))})" if gone else ""
        if mine:
            return "mutual support" + after + ": " + "; ".join("objects " + ", ".join(map(str, c)) for c in mine)
        return (f"every direction of every candidate disturbs something{after}: "
                f"objects {', '.join(map(str, rest))} under all {len(self.dirs)} directions")

    def result(self, plan: list[tuple[int, int]], certified: bool, reason: str) -> dict:
        present = np.ones(self.n, bool)
        leaf_first = True
        for o, _ in plan:
            if o != self.target and (self.support[o] & present).any():
                leaf_first = False
            present[o] = False
        cycles = mutual_support_cycles(self.support)
        target_cycles = [c for c in cycles if set(c) & ({self.target} | set(np.flatnonzero(self.needed).tolist()))]
        return {"certified": bool(certified), "track": "standard" if certified and leaf_first else "hard",
                "plan": [[int(o), int(k)] for o, k in plan] if certified else [],
                "plan_length": len(plan) if certified else 0, "leaf_first": bool(certified and leaf_first),
                "reason": reason, "rollouts": self.rollouts, "disagreements": self.disagreements,
                "mutual_support": target_cycles, "dead_states": len(self.dead)}


def certify(spec: ClutterSpec, target: int, support: np.ndarray, translation: np.ndarray, rotation: np.ndarray,
            directions: np.ndarray, episode: EpisodeConfig = EpisodeConfig(), cfg: CertifyConfig = CertifyConfig(),
            seed: int = 0) -> dict:
    """Search a safe retrieval plan for ``target`` (module docstring).

    support: (n,n) ground-truth graph; translation, rotation: (n,q,n) the directions sweep (orders
    each object's directions); directions: (q,3). Returns the certificate record (JSON-ready) with
    ``seconds`` spent."""
    t = time.perf_counter()
    out = _Search(spec, target, support, translation, rotation, directions, episode, cfg, seed).run()
    out["seconds"] = time.perf_counter() - t
    return out
