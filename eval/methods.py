"""Retrieval methods: policies composed from zoo models, the simulator and the clutter solver.

Every method is a registry entry ``name -> factory(models, solver) -> Policy`` that names the zoo
architectures it needs (``needs``); the runner loads one checkpoint per architecture and passes
them in as ``models[arch]``, with the solver's settings (:class:`SolverConfig`: the relation
threshold, the recursion bound). A policy sees the environment only through :meth:`Policy.reset` (the
episode's env) and :meth:`Policy.act`, so a new method plugs in without touching the runner::

    @register_method("my-method", needs=("ldp-particle",))
    def _make(models, solver):
        return SolverPolicy("my-method", UpDirection(), LDPDynamics(models["ldp-particle"]), cfg=solver)

Besides the action, a policy reports the relation predictions it made during the last ``act``
(``relations``: ``(i, j, d, moved?)``) so the runner can score them against the simulator, and the
number of predictor queries (``queries``).
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Callable

import numpy as np

from ..datagen.observe import Observation, farthest_point_sample
from ..common.directions import hemisphere_directions
from ..datagen.probe import best_index
from ..datagen.episode import Action, RetrievalEnv
from .solver import SolverConfig, SupportGraph, broadcast, next_to_retrieve

UP = np.array([0.0, 0.0, 1.0])


def _torch_generator(*seeds: int):
    import torch

    g = torch.Generator()
    g.manual_seed(int(np.random.SeedSequence([int(s) & 0xFFFFFFFF for s in seeds]).generate_state(1)[0]))
    return g


def scene_tensors(obs: Observation):
    """The observed cloud as model inputs: points ``(1, N, 3)`` float32 and labels ``(1, N)`` long."""
    import torch

    return (torch.from_numpy(np.ascontiguousarray(obs.points, np.float32))[None],
            torch.from_numpy(np.asarray(obs.labels, np.int64))[None])


class Policy(abc.ABC):
    """A retrieval method: sees the world through ``reset`` (the episode's env) and ``act``."""

    name = "policy"
    exact_relations = False  # relations come from the simulator itself (the oracle)

    def reset(self, env: RetrievalEnv) -> None:
        self.env = env
        self.relations: list[tuple[int, int, np.ndarray, bool]] = []
        # every relation the dynamics was asked about in this step, with the P(moved) it gave (the
        # oracle's probe: 0 or 1) (step records' ``asked``: what another relation threshold would decide)
        self.asked: list[tuple[int, int, float]] = []
        self._queries = 0

    @abc.abstractmethod
    def act(self, obs: Observation) -> Action:
        """The next retrieval given the current observation."""

    @property
    def queries(self) -> int:
        """Predictor queries made so far in this episode."""
        return self._queries


class NaivePolicy(Policy):
    """Pull the target straight up: the lower bound."""

    name = "naive"

    def act(self, obs: Observation) -> Action:
        self.relations = []
        return Action(self.env.target, UP.copy(), {"log": ["naive: target straight up"]})


# ---------------------------------------------------------------------------- direction sources

class UpDirection:
    """w/o DP (and the baselines without a direction model): always retrieve straight up."""

    queries = 0

    def bind(self, env: RetrievalEnv, obs: Observation) -> None:
        """Nothing to prepare: the answer does not depend on the scene."""

    def __call__(self, i: int) -> np.ndarray:
        return UP.copy()


class CVAEDirection:
    """The retrieval direction predictor: ``k`` cVAE proposals for object i in the observed scene,
    the best-scored one wins (paper §IV-C). Proposals are seeded by (episode seed, step, object)."""

    def __init__(self, model, k: int = 16):
        self.model, self.k, self.queries = model, int(k), 0

    def bind(self, env: RetrievalEnv, obs: Observation) -> None:
        self.env, self.step = env, len(env.steps)
        self.points, self.labels = scene_tensors(obs)

    def __call__(self, i: int) -> np.ndarray:
        import torch

        mask = self.labels == int(i)
        if not bool(mask.any()):
            return UP.copy()  # hidden: nothing to condition on
        self.queries += 1
        with torch.no_grad():
            d = self.model.select(self.points, mask, self.k, generator=_torch_generator(self.env.seed, self.step, i))
        d = d[0] if isinstance(d, tuple) else d
        d = d.reshape(3).double().numpy()
        return d / np.linalg.norm(d)


class OracleDirection:
    """The simulator probes q hemisphere directions on the current state; the best (fewest objects
    moved, then the least disturbance: the ground truth's rule) wins. q = 17 is the releases' probe
    set, so the oracle can choose every direction a certificate may use."""

    def __init__(self, q: int = 17):
        self.dirs = hemisphere_directions(q)
        self.queries = 0

    def bind(self, env: RetrievalEnv, obs: Observation) -> None:
        self.env = env

    def __call__(self, i: int) -> np.ndarray:
        rs = [self.env.probe(i, d) for d in self.dirs]
        best = best_index(np.stack([r.translation for r in rs]), np.stack([r.rotation for r in rs]), self.env.cfg.thresholds)
        return self.dirs[int(best)].copy()


# ---------------------------------------------------------------------------- dynamics sources

class LDPDynamics:
    """A trained local dynamics predictor (``ldp-particle``, ``ldp-object``) queried on particles
    of the current observation; one call = one batch (a frontier level of the solver)."""

    def __init__(self, model):
        self.model = model
        self.r = int(getattr(model.config, "num_particles", 256))
        self.context_points = int(getattr(model.config, "context_points", 0))

    def bind(self, env: RetrievalEnv, obs: Observation) -> None:
        self.obs = obs
        self._cache: dict[int, np.ndarray] = {}

    def particles(self, k: int) -> np.ndarray:
        if k not in self._cache:
            self._cache[k] = farthest_point_sample(self.obs.object_points(k), self.r).astype(np.float32)
        return self._cache[k]

    def __call__(self, queries) -> np.ndarray:
        import torch

        pi = torch.from_numpy(np.stack([self.particles(i) for i, _, _ in queries]))
        pj = torch.from_numpy(np.stack([self.particles(j) for _, j, _ in queries]))
        d = torch.from_numpy(np.stack([np.asarray(q[2], np.float32) for q in queries]))
        context = None
        if self.context_points:  # the pair's surroundings, built as the training data's (models/context.py)
            from ..models.context import context_cloud

            visible = sorted(int(k) for k in self.obs.visible())
            cfg = self.model.config
            context = torch.from_numpy(np.stack([
                context_cloud(self.particles(i), self.particles(j), [self.particles(k) for k in visible if k not in (i, j)],
                              self.context_points, cfg.context_margin) for i, j, _ in queries]))
        with torch.no_grad():
            return self.model.predict_proba(pi, pj, d, context).numpy()


class OracleDynamics:
    """The simulator answers 'does retrieving i along d move j' on the current state."""

    def bind(self, env: RetrievalEnv, obs: Observation) -> None:
        self.env = env

    def __call__(self, queries) -> np.ndarray:
        th = self.env.cfg.thresholds
        out = []
        for i, j, d in queries:
            r = self.env.probe(i, d)
            out.append(1.0 if th.moved(r.translation, r.rotation)[j] else 0.0)
        return np.asarray(out)


def _heights(obs: Observation) -> dict[int, float]:
    return {int(k): float(obs.object_points(k)[:, 2].mean()) for k in obs.visible()}


# ---------------------------------------------------------------------------- solver policy

class SolverPolicy(Policy):
    """Ours and its ablations: recursive broadcasting from the target (RB), graph adjustment before
    each retrieval (``ga``), then the leaf-first order."""

    def __init__(self, name: str, direction, dynamics, ga: bool = True, cfg: SolverConfig = SolverConfig(),
                 exact: bool = False, neighbours: str = "view"):
        if neighbours not in ("view", "all"):
            raise ValueError(f"neighbours must be 'view' (adjacent in the observation) or 'all', got {neighbours!r}")
        self.name, self.direction, self.dynamics, self.ga, self.cfg = name, direction, dynamics, ga, cfg
        self.exact_relations = exact
        self.neighbours = neighbours  # "all": every present object is asked about (a diagnostic)

    def reset(self, env: RetrievalEnv) -> None:
        super().reset(env)
        self.graph: SupportGraph | None = None
        if hasattr(self.direction, "queries"):
            self.direction.queries = 0

    @property
    def queries(self) -> int:
        return (0 if self.graph is None else self.graph.queries) + getattr(self.direction, "queries", 0) + self._queries

    def _fallback(self, k: int, d: np.ndarray, neighbours, present: np.ndarray, dynamics, log: list) -> tuple[int, np.ndarray]:
        """``SolverConfig.fallback == "least-disturbance"``: keep leaf k unless it is predicted to move a
        neighbour (parents included); then the graph's (object, direction) with the fewest predicted
        movers, then the least summed P(moved)."""
        th = self.cfg.relation_threshold
        own = [(k, int(j), d) for j in neighbours(k)]
        if not own:
            return k, d
        p = np.asarray(dynamics(own), float).reshape(-1)
        self._queries += len(own)
        if not (p > th).any():
            return k, d
        movers = [q[1] for q, pk in zip(own, p) if pk > th]
        options = []
        for c in sorted(c for c in self.graph.nodes if present[c]):
            dc = self.graph.directions.get(c)
            if dc is None:
                dc = self.graph.directions[c] = np.asarray(self.direction(c), float)
            for dd in [dc, *hemisphere_directions(self.cfg.fallback_q)]:
                options.append((c, np.asarray(dd, float), [(c, int(j), dd) for j in neighbours(c)]))
        queries = [q for _, _, qs in options for q in qs]
        p = np.asarray(dynamics(queries), float).reshape(-1) if queries else np.zeros(0)
        self._queries += len(queries)
        best, at = None, 0
        for c, dd, qs in options:
            pc = p[at:at + len(qs)]
            at += len(qs)
            key = (int((pc > th).sum()), float(pc.sum()), c != k, c == self.env.target)
            if best is None or key < best[0]:
                best = (key, c, dd)
        (count, total, _, _), c, dd = best
        log.append(f"no safe leaf: {k} is predicted to move {movers}; least predicted disturbance: {c} along "
                   f"{np.round(dd, 3).tolist()} ({count} predicted to move, summed P {total:.2f}, {len(queries)} queries)")
        return c, dd

    def _recheck(self, k: int, rechecked: set[int], dynamics, log: list, seen=lambda k: True) -> bool:
        """Ask k's parents again (directions on the current observation) whether they still move k;
        drop the edges that no longer hold. True when k left the graph. A pair the observation does
        not show (``seen`` false for either object, e.g. hidden since an earlier step) keeps its
        edge: there is nothing to ask the predictors about."""
        if not seen(k):
            return False
        parents = [p for p in sorted(self.graph.parents(k)) if seen(p)]
        for p in parents:
            if p not in rechecked:  # once per observation: the direction on this observation
                self.graph.directions[p] = np.asarray(self.direction(p), float)
                rechecked.add(p)
        queries = [(p, k, self.graph.directions[p]) for p in parents]
        if not queries:
            return False
        probs = np.asarray(dynamics(queries), float).reshape(-1)
        self.graph.queries += len(queries)
        stale = [p for p, pk in zip(parents, probs) if pk <= self.cfg.relation_threshold]
        for p in stale:
            self.graph.remove_edge(p, k)
        if not stale:
            return False
        gone = self.graph.prune()
        log.append(f"recheck of {k}: no longer moved by {stale}; left the graph: {gone}")
        return k in gone

    def act(self, obs: Observation) -> Action:
        env = self.env
        present = env.present
        adj = env.adjacency(obs) if self.neighbours == "view" else ~np.eye(env.n, dtype=bool)
        self.direction.bind(env, obs)
        self.dynamics.bind(env, obs)
        heights = _heights(obs)
        self.relations, self.asked = [], []

        def dynamics(queries):
            p = np.asarray(self.dynamics(queries), dtype=np.float64).reshape(-1)
            self.relations.extend((i, j, np.asarray(d, float), bool(pk > self.cfg.relation_threshold)) for (i, j, d), pk in zip(queries, p))
            self.asked.extend((int(i), int(j), float(pk)) for (i, j, _), pk in zip(queries, p))
            return p

        def run(start):
            return broadcast(self.graph, start, self.direction, lambda i: np.flatnonzero(adj[i]), dynamics,
                             self.cfg, present=lambda k: bool(present[k]))

        log = []
        if self.graph is None:
            self.graph = SupportGraph(env.target)
            run([env.target])
            log.append(f"broadcast from target {env.target}: edges {self.graph.edges()}")
        for k in [k for k in self.graph.nodes if not present[k]]:
            self.graph.remove_node(k)
        rechecked: set[int] = set()
        visible = set(int(v) for v in obs.visible())
        seen = (lambda k: True) if self.neighbours == "all" else (lambda k: k in visible)
        if self.ga and self.cfg.recheck:
            # the target first: after earlier removals its direction on this observation may leave
            # alone objects its first direction moved
            for c in sorted(self.graph.children[env.target]):
                if c in self.graph.nodes:
                    self._recheck(c, rechecked, dynamics, log, seen)
        for _ in range(2 * env.n + 2):
            k = next_to_retrieve(self.graph, lambda k: heights.get(k, -np.inf))
            if not self.ga:
                break
            if self.cfg.recheck and k != env.target and self._recheck(k, rechecked, dynamics, log, seen):
                continue  # k is no longer needed: choose again
            before = self.graph.edges()
            self.graph.directions.pop(k, None)  # re-ask the direction on the new observation
            new = run([k])
            if self.graph.edges() == before:
                break
            log.append(f"graph adjustment from {k}: new nodes {sorted(new)}, edges {self.graph.edges()}")
        d = self.graph.directions.get(k)
        if d is None:
            d = self.graph.directions[k] = np.asarray(self.direction(k), float)
        if self.cfg.fallback == "least-disturbance":
            k, d = self._fallback(k, d, lambda i: [j for j in np.flatnonzero(adj[i]) if j != i and present[j]], present,
                                  dynamics, log)
        log.append(f"retrieve {k} along {np.round(d, 3).tolist()}")
        return Action(k, d, {"graph": self.graph.to_json(), "log": log})


# ---------------------------------------------------------------------------- whole-graph policies

def plan_from_relations(moves: np.ndarray, target: int, candidates: np.ndarray, heights: dict[int, float]) -> tuple[int, list[tuple[int, int]]]:
    """Pick the next object from a predicted relation matrix ``moves[i, j]`` ("retrieving i moves j").

    The graph is the part reachable from the target over edges among ``candidates`` (present,
    visible objects), with a cycle guard; the next object is a leaf (it moves nothing still in the
    graph), the highest first, the target when nothing else is left."""
    g = SupportGraph(int(target))
    cand = {int(c) for c in candidates} | {int(target)}
    frontier, seen = [int(target)], {int(target)}
    while frontier:
        nxt = []
        for i in frontier:
            for j in sorted(cand):
                if j != i and moves[i, j]:
                    g.add_edge(i, j)
                    if j not in seen:
                        seen.add(j)
                        nxt.append(j)
        frontier = nxt
    return next_to_retrieve(g, lambda k: heights.get(k, -np.inf)), g.edges()


class AllPairsPolicy(Policy):
    """w/o RB: one model answers, for every ordered pair of present visible objects, whether
    retrieving i (along its predicted direction) moves j, directly or through others; no recursion.
    The relation matrix is predicted again on every observation."""

    def __init__(self, name: str, model, direction, cfg: SolverConfig = SolverConfig()):
        self.name, self.model, self.direction, self.cfg = name, model, direction, cfg
        self.dynamics = LDPDynamics(model)

    def reset(self, env: RetrievalEnv) -> None:
        super().reset(env)
        self.direction.queries = 0

    @property
    def queries(self) -> int:
        return self._queries + self.direction.queries

    def act(self, obs: Observation) -> Action:
        env = self.env
        self.direction.bind(env, obs)
        self.dynamics.bind(env, obs)
        vis = [int(k) for k in obs.visible() if env.present[k]]
        dirs = {i: np.asarray(self.direction(i), float) for i in vis}
        queries = [(i, j, dirs[i]) for i in vis for j in vis if i != j]
        moves = np.zeros((env.n, env.n), bool)
        self.asked = []
        if queries:
            p = np.asarray(self.dynamics(queries)).reshape(-1)
            self._queries += len(queries)
            for (i, j, _), pk in zip(queries, p):
                moves[i, j] = pk > self.cfg.relation_threshold
            self.asked = [(int(i), int(j), float(pk)) for (i, j, _), pk in zip(queries, p)]
        self.relations = [(i, j, d, bool(moves[i, j])) for i, j, d in queries]
        k, edges = plan_from_relations(moves, env.target, np.array(vis), _heights(obs))
        d = dirs.get(k, UP)
        graph = {"target": env.target, "edges": [list(e) for e in edges], "queries": self.queries}
        return Action(k, d, {"graph": graph, "log": [f"all-pairs graph from target {env.target}: edges {edges}",
                                                     f"retrieve {k} along {np.round(d, 3).tolist()}"]})


class GraphModelPolicy(Policy):
    """RD-GNN: a GNN over every observed object classifies all pairwise relations at once; plan
    from the predicted graph (re-predicted on every observation); no direction model, so straight up."""

    def __init__(self, name: str, model, cfg: SolverConfig = SolverConfig()):
        self.name, self.model, self.cfg = name, model, cfg

    def act(self, obs: Observation) -> Action:
        import torch

        env = self.env
        pts, lab = scene_tensors(obs)
        with torch.no_grad():
            p = self.model.predict_proba(pts, lab, torch.tensor([env.n])).numpy()[0]
        self._queries += 1
        vis = [int(k) for k in obs.visible() if env.present[k]]
        moves = np.zeros((env.n, env.n), bool)
        m = p.shape[0]
        self.asked = []
        for i in vis:
            for j in vis:
                if i != j and i < m and j < m:
                    moves[i, j] = p[i, j] > self.cfg.relation_threshold
                    self.asked.append((i, j, float(p[i, j])))
        self.relations = [(i, j, UP.copy(), bool(moves[i, j])) for i in vis for j in vis if i != j]
        k, edges = plan_from_relations(moves, env.target, np.array(vis), _heights(obs))
        graph = {"target": env.target, "edges": [list(e) for e in edges], "queries": self.queries}
        return Action(k, UP.copy(), {"graph": graph, "log": [f"RD-GNN graph from target {env.target}: edges {edges}",
                                                             f"retrieve {k} straight up"]})


class SafePickingPolicy(Policy):
    """SafePicking adapted to multi-step retrieval (see :mod:`clutterbench.models.safepicking`): the
    learned value of extracting each object along each of M discrete motions; retrieve the target
    when its best value clears the model's threshold, else the best-valued object near it."""

    def __init__(self, name: str, model):
        self.name, self.model = name, model
        self.motions = hemisphere_directions(int(model.config.num_motions))

    def act(self, obs: Observation) -> Action:
        import torch

        env = self.env
        pts, lab = scene_tensors(obs)
        valid = torch.zeros(1, env.n, dtype=torch.bool)
        vis = [int(k) for k in obs.visible() if env.present[k]]
        self.relations = []
        if env.target not in vis:
            # nothing of the target is observed, so it has no value to compute: pull it blind, as
            # the solver methods do with a target they cannot see
            return Action(env.target, UP.copy(), {"log": ["safepicking: the target is not visible; retrieve it straight up"]})
        valid[0, vis] = True
        obj, motion = self.model.act(pts, lab, env.n, valid, torch.tensor([env.target]))
        self._queries += 1
        self.relations = []
        k, m = int(obj[0]), int(motion[0])
        d = self.motions[m].copy()
        return Action(k, d, {"log": [f"safepicking: retrieve {k} along motion {m} {np.round(d, 3).tolist()}"]})


# ---------------------------------------------------------------------------- registry

@dataclasses.dataclass(frozen=True)
class MethodEntry:
    name: str
    factory: Callable[[dict, SolverConfig], Policy]
    needs: tuple[str, ...]  # zoo architectures, e.g. ("ldp-particle", "direction-cvae")
    doc: str
    group: str  # "ours", "ablation", "baseline", "bound", "diagnostic"
    uses: tuple[str, ...]  # the SolverConfig fields the method reads


METHODS: dict[str, MethodEntry] = {}
SOLVER_FIELDS = tuple(f.name for f in dataclasses.fields(SolverConfig))


def register_method(name: str, needs: tuple[str, ...] = (), doc: str = "", group: str = "baseline",
                    uses: tuple[str, ...] = SOLVER_FIELDS):
    """Register ``fn(models, solver) -> Policy`` under ``name``; ``uses``: the solver settings it reads
    (every one, for the recursive solver's methods), so that a setting a method ignores is said."""
    unknown = [u for u in uses if u not in SOLVER_FIELDS]
    if unknown:
        raise ValueError(f"method {name!r} uses unknown solver settings {unknown}; expected some of {', '.join(SOLVER_FIELDS)}")

    def deco(fn):
        METHODS[name] = MethodEntry(name, fn, tuple(needs), doc or (fn.__doc__ or "").strip(), group, tuple(uses))
        return fn

    return deco


def unused_settings(methods, solver: SolverConfig) -> list[str]:
    """One sentence per solver setting changed from its default that a named method ignores."""
    default, out = SolverConfig(), []
    for f in SOLVER_FIELDS:
        if getattr(solver, f) != getattr(default, f):
            deaf = [m for m in methods if m in METHODS and f not in METHODS[m].uses]
            if deaf:
                out.append(f"{', '.join(deaf)} {'does' if len(deaf) == 1 else 'do'} not use the solver's {f} "
                           f"({getattr(solver, f)!r}); {'its' if len(deaf) == 1 else 'their'} episodes run as with the default")
    return out


def method_solver(name: str, models: dict, solver: SolverConfig) -> tuple[SolverConfig, str | None]:
    """The solver method ``name`` runs with, and a sentence when it does not get what was asked.

    With ``solver.miss_cost`` set, its relation threshold is the one that its relation model's
    checkpoint (the first of its models whose ``metrics.json`` ``calibration`` has a
    ``relation_threshold``) was calibrated to on validation clutters for that cost of a missed
    relation (``by_miss_cost``; cost 1 is also the plain ``relation_threshold``). A method without such
    a model keeps ``solver.relation_threshold``; the sentence says so."""
    if solver.miss_cost is None or name not in METHODS or "miss_cost" not in METHODS[name].uses or not METHODS[name].needs:
        return solver, None  # (the oracles answer from the simulator: 0 or 1, the same at any threshold)
    k = solver.miss_cost
    for arch in METHODS[name].needs:
        cal = (getattr(models.get(arch), "checkpoint_metrics", None) or {}).get("calibration") or {}
        if "relation_threshold" not in cal:
            continue
        t = ((cal.get("by_miss_cost") or {}).get(str(k)) or {}).get("relation_threshold")
        if t is None and k == 1:
            t = cal["relation_threshold"]
        if t is None:
            return solver, (f"{name}: the {arch} checkpoint was calibrated before thresholds per miss cost were recorded; "
                            f"it keeps --relation-threshold {solver.relation_threshold}")
        return dataclasses.replace(solver, relation_threshold=float(t)), None
    return solver, f"{name}: no checkpoint of its models carries a relation threshold calibration; it keeps --relation-threshold {solver.relation_threshold}"


def list_methods() -> list[str]:
    return list(METHODS)


def method_needs(names) -> list[str]:
    """The zoo architectures the named methods need, in first-use order."""
    out: list[str] = []
    for n in names:
        if n not in METHODS:
            raise ValueError(f"unknown method {n!r}; known methods: {', '.join(list_methods())}")
        out += [a for a in METHODS[n].needs if a not in out]
    return out


def create_method(name: str, models: dict | None = None, solver: SolverConfig = SolverConfig()) -> Policy:
    """Build a fresh policy; ``models`` maps a zoo architecture ('ldp-particle', ...) to a loaded model."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; known methods: {', '.join(list_methods())}")
    entry = METHODS[name]
    models = models or {}
    missing = [a for a in entry.needs if a not in models]
    if missing:
        raise ValueError(f"method {name!r} needs a {' and a '.join(missing)} checkpoint "
                         f"(pass --checkpoint {missing[0]}=PATH or --zoo-tag TAG)")
    return entry.factory(models, solver)


@register_method("ours", needs=("ldp-particle", "direction-cvae"), group="ours")
def _ours(m, solver):
    """Direction predictor + particle LDP + recursive broadcasting + graph adjustment (the paper's method)."""
    return SolverPolicy("ours", CVAEDirection(m["direction-cvae"]), LDPDynamics(m["ldp-particle"]), cfg=solver)


@register_method("wo-dp", needs=("ldp-particle",), group="ablation")
def _wo_dp(m, solver):
    """Ours w/o DP: the direction is always straight up."""
    return SolverPolicy("wo-dp", UpDirection(), LDPDynamics(m["ldp-particle"]), cfg=solver)


@register_method("wo-pr", needs=("ldp-object", "direction-cvae"), group="ablation")
def _wo_pr(m, solver):
    """Ours w/o PR: the LDP sees object-level features (ldp-object) instead of particles."""
    return SolverPolicy("wo-pr", CVAEDirection(m["direction-cvae"]), LDPDynamics(m["ldp-object"]), cfg=solver)


@register_method("wo-rb", needs=("allpairs", "direction-cvae"), group="ablation", uses=("relation_threshold", "miss_cost"))
def _wo_rb(m, solver):
    """Ours w/o RB: one model predicts every pair's relation (direct or indirect); no recursion."""
    return AllPairsPolicy("wo-rb", m["allpairs"], CVAEDirection(m["direction-cvae"]), solver)


@register_method("wo-ga", needs=("ldp-particle", "direction-cvae"), group="ablation")
def _wo_ga(m, solver):
    """Ours w/o GA: the first support graph is used for the whole episode."""
    return SolverPolicy("wo-ga", CVAEDirection(m["direction-cvae"]), LDPDynamics(m["ldp-particle"]), ga=False, cfg=solver)


@register_method("rd-gnn", needs=("rd-gnn",), group="baseline", uses=("relation_threshold", "miss_cost"))
def _rd_gnn(m, solver):
    """RD-GNN baseline: a GNN predicts the whole relation graph; plan from it; retrieve straight up."""
    return GraphModelPolicy("rd-gnn", m["rd-gnn"], solver)


@register_method("safepicking", needs=("safepicking",), group="baseline", uses=())
def _safepicking(m, solver):
    """SafePicking baseline: object-level pose map, learned values over discrete extraction motions, multi-step."""
    return SafePickingPolicy("safepicking", m["safepicking"])


@register_method("oracle", group="bound")
def _oracle(m, solver):
    """The simulator answers the direction and dynamics queries on the current state, about every
    present object (privileged neighbours, not only those adjacent in the view): the upper bound."""
    return SolverPolicy("oracle", OracleDirection(), OracleDynamics(), cfg=solver, exact=True, neighbours="all")


@register_method("oracle-view", group="diagnostic")
def _oracle_view(m, solver):
    """The oracle asking only about the objects adjacent in the view, as the learned methods do:
    isolates the limit of view-based adjacency (occluded contacts, gaps over 4 cm)."""
    return SolverPolicy("oracle-view", OracleDirection(), OracleDynamics(), cfg=solver, exact=True)


@register_method("naive", group="bound", uses=())
def _naive(m, solver):
    """Pull the target straight up (lower bound)."""
    return NaivePolicy()


@register_method("oracle-up", group="diagnostic")
def _oracle_up(m, solver):
    """Simulator dynamics with the direction fixed to up: isolates the LDP's errors in wo-dp."""
    return SolverPolicy("oracle-up", UpDirection(), OracleDynamics(), cfg=solver, exact=True)


@register_method("ours-ms", needs=("ldp-particle", "direction-cvae"), group="extension")
def _ours_ms(m, solver):
    """Ours with the mutual-support fallback: when the chosen leaf is predicted to move a neighbour,
    retrieve the (object, direction) with the least predicted disturbance (beyond the paper)."""
    return SolverPolicy("ours-ms", CVAEDirection(m["direction-cvae"]), LDPDynamics(m["ldp-particle"]),
                        cfg=dataclasses.replace(solver, fallback="least-disturbance"))


@register_method("oracle-ms", group="bound")
def _oracle_ms(m, solver):
    """The oracle with the mutual-support fallback (the simulator answers every query)."""
    return SolverPolicy("oracle-ms", OracleDirection(), OracleDynamics(),
                        cfg=dataclasses.replace(solver, fallback="least-disturbance"), exact=True, neighbours="all")


PAPER_METHODS = ["ours", "wo-dp", "wo-pr", "wo-rb", "wo-ga", "rd-gnn", "safepicking", "oracle", "naive"]
