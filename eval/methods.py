"""Retrieval methods: policies composed from a direction source, a dynamics source and the solver.

Every method is a registry entry ``name -> factory(checkpoints) -> Policy``. A policy sees the
environment only through :meth:`Policy.reset` and :meth:`Policy.act`, so a new method plugs in
without touching the runner::

    @register_method("my-method", needs=("dynamics",))
    def _make(checkpoints): return MyPolicy(...)
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Callable

import numpy as np

from ..datagen.observe import Observation, farthest_point_sample
from ..datagen.probe import direction_score, hemisphere_directions, probe
from .env import Action, RetrievalEnv
from .solver import SolverConfig, SupportGraph, broadcast, next_to_retrieve

UP = np.array([0.0, 0.0, 1.0])


class Policy(abc.ABC):
    """A retrieval method: sees the world through ``reset`` (the episode's env) and ``act``."""

    name = "policy"

    def reset(self, env: RetrievalEnv) -> None:
        self.env = env

    @abc.abstractmethod
    def act(self, obs: Observation) -> Action:
        """The next retrieval given the current observation."""

    @property
    def queries(self) -> int:
        """Predictor queries made so far in this episode."""
        return 0


class NaivePolicy(Policy):
    """Pull the target straight up: the lower bound."""

    name = "naive"

    def act(self, obs: Observation) -> Action:
        return Action(self.env.target, UP.copy(), {"reason": "naive: target straight up"})


# ---------------------------------------------------------------------------- direction sources

class UpDirection:
    """w/o DP: always retrieve straight up."""

    def bind(self, env: RetrievalEnv, obs: Observation) -> None:
        pass

    def __call__(self, i: int) -> np.ndarray:
        return UP.copy()


class OracleDirection:
    """The simulator scores q hemisphere directions on the current state; the best wins."""

    def __init__(self, q: int = 9):
        self.dirs = hemisphere_directions(q)
        self.rollouts = 0

    def bind(self, env: RetrievalEnv, obs: Observation) -> None:
        self.env = env

    def __call__(self, i: int) -> np.ndarray:
        env = self.env
        poses, present = env.poses(), env.present
        scores = []
        for d in self.dirs:
            r = probe(env.geoms, poses, i, d, present, env.cfg.pull)
            scores.append(direction_score(r.translation, env.cfg.thresholds, r.rotation))
            self.rollouts += 1
        return self.dirs[int(np.argmax(scores))].copy()


# ---------------------------------------------------------------------------- dynamics sources

class LDPDynamics:
    """A trained local dynamics predictor queried on particles of the current observation."""

    def __init__(self, model, particles: int):
        self.model = model
        self.r = particles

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
        return self.model.predict_proba(pi, pj, d).numpy()


class OracleDynamics:
    """The simulator answers 'does retrieving i along d move j' on the current state."""

    def bind(self, env: RetrievalEnv, obs: Observation) -> None:
        self.env = env
        self._cache: dict[tuple, np.ndarray] = {}
        self.rollouts = 0

    def __call__(self, queries) -> np.ndarray:
        env = self.env
        out = []
        for i, j, d in queries:
            key = (i, tuple(np.round(d, 6)))
            if key not in self._cache:
                r = probe(env.geoms, env.poses(), i, d, env.present, env.cfg.pull)
                self._cache[key] = env.cfg.thresholds.moved(r.translation, r.rotation)
                self.rollouts += 1
            out.append(1.0 if self._cache[key][j] else 0.0)
        return np.asarray(out)


# ---------------------------------------------------------------------------- solver policy

class SolverPolicy(Policy):
    """Recursive broadcasting from the target, graph adjustment before each retrieval (``ga``),
    then the leaf-first order."""

    def __init__(self, name: str, direction, dynamics, ga: bool = True, cfg: SolverConfig = SolverConfig()):
        self.name, self.direction, self.dynamics, self.ga, self.cfg = name, direction, dynamics, ga, cfg

    def reset(self, env: RetrievalEnv) -> None:
        super().reset(env)
        self.graph: SupportGraph | None = None

    @property
    def queries(self) -> int:
        return 0 if self.graph is None else self.graph.queries

    def act(self, obs: Observation) -> Action:
        env = self.env
        present = env.present
        adj = env.adjacency(obs)
        self.direction.bind(env, obs)
        self.dynamics.bind(env, obs)
        centre_z = {int(k): float(obs.object_points(k)[:, 2].mean()) for k in obs.visible()}

        def run(start):
            return broadcast(self.graph, start, self.direction, lambda i: np.flatnonzero(adj[i]), self.dynamics,
                             self.cfg, present=lambda k: bool(present[k]))

        log = []
        if self.graph is None:
            self.graph = SupportGraph(env.target)
            run([env.target])
            log.append(f"broadcast from target {env.target}: edges {self.graph.edges()}")
        for k in [k for k in self.graph.nodes if not present[k]]:
            self.graph.remove_node(k)
        for _ in range(env.n + 1):
            k = next_to_retrieve(self.graph, lambda k: centre_z.get(k, -np.inf))
            if not self.ga:
                break
            before = self.graph.edges()
            self.graph.directions.pop(k, None)  # re-ask the direction on the new observation
            new = run([k])
            if self.graph.edges() == before:
                break
            log.append(f"graph adjustment from {k}: new nodes {sorted(new)}, edges {self.graph.edges()}")
        d = self.graph.directions.get(k)
        if d is None:
            d = self.graph.directions[k] = np.asarray(self.direction(k), float)
        log.append(f"retrieve {k} along {np.round(d, 3).tolist()}")
        return Action(k, d, {"graph": self.graph.to_json(), "log": log})


# ---------------------------------------------------------------------------- registry

@dataclasses.dataclass(frozen=True)
class MethodEntry:
    name: str
    factory: Callable[[dict], Policy]
    needs: tuple[str, ...]
    doc: str


METHODS: dict[str, MethodEntry] = {}


def register_method(name: str, needs: tuple[str, ...] = (), doc: str = ""):
    def deco(fn):
        METHODS[name] = MethodEntry(name, fn, tuple(needs), doc or (fn.__doc__ or "").strip())
        return fn

    return deco


def list_methods() -> list[str]:
    return sorted(METHODS)


def create_method(name: str, checkpoints: dict | None = None) -> Policy:
    """Build a fresh policy; ``checkpoints`` maps a role ('dynamics', ...) to a loaded model."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; known methods: {', '.join(list_methods())}")
    entry = METHODS[name]
    checkpoints = checkpoints or {}
    missing = [r for r in entry.needs if r not in checkpoints]
    if missing:
        raise ValueError(f"method {name!r} needs a {' and a '.join(missing)} checkpoint (pass --checkpoint)")
    return entry.factory(checkpoints)


@register_method("naive")
def _naive(ck):
    """Pull the target straight up (lower bound)."""
    return NaivePolicy()


@register_method("wo-dp", needs=("dynamics",))
def _wo_dp(ck):
    """Ours w/o DP: particle LDP + recursive broadcasting + graph adjustment, direction always up."""
    model = ck["dynamics"]
    return SolverPolicy("wo-dp", UpDirection(), LDPDynamics(model, model.config.num_particles))


@register_method("oracle")
def _oracle(ck):
    """The simulator answers the direction and dynamics queries on the current state (upper bound)."""
    return SolverPolicy("oracle", OracleDirection(), OracleDynamics())


@register_method("oracle-up")
def _oracle_up(ck):
    """Simulator dynamics with the direction fixed to up: isolates the LDP's errors in wo-dp."""
    return SolverPolicy("oracle-up", UpDirection(), OracleDynamics())
