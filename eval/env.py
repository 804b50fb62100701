"""A retrieval episode's world: a clutter rebuilt in SAPIEN, observed and acted on step by step."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..datagen.clutter import ClutterSpec
from ..datagen.observe import BACKENDS, Camera, Observation, adjacency, observe
from ..datagen.sim import PullConfig, Sim, Thresholds, pose_change


@dataclasses.dataclass(frozen=True)
class EpisodeConfig:
    """``max_steps``: actions allowed before the episode fails; ``settle_steps``: steps the rebuilt
    scene runs before the first observation; ``execution``: how an action is carried out."""

    max_steps: int = 12
    settle_steps: int = 60
    num_points: int = 4096
    adjacency_eps: float = 0.04
    execution: str = "kinematic"
    observation: str = "raycast"
    depth_noise: float = 0.0  # m
    views: int = 1
    pull: PullConfig = PullConfig()
    thresholds: Thresholds = Thresholds()
    camera: Camera = Camera()


@dataclasses.dataclass
class Action:
    """Retrieve object ``obj`` along unit ``direction``; ``info`` is logged with the step."""

    obj: int
    direction: np.ndarray
    info: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class StepResult:
    obj: int
    direction: list
    translation: list  # (n,) m of every object, NaN for objects already gone or the manipulated one
    rotation: list
    moved: list  # ids of non-manipulated objects that moved
    displacement_cm: float  # summed translation above the noise floor of the non-manipulated objects

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


class RetrievalEnv:
    """Holds one live SAPIEN scene for a whole episode (physics carries over between steps)."""

    def __init__(self, spec: ClutterSpec, target: int, cfg: EpisodeConfig = EpisodeConfig(), seed: int = 0):
        if cfg.execution != "kinematic":
            raise ValueError(f"execution mode {cfg.execution!r} is not available yet; expected 'kinematic'")
        if cfg.observation not in BACKENDS:
            raise ValueError(f"unknown observation backend {cfg.observation!r}; expected one of {sorted(BACKENDS)}")
        self.spec, self.target, self.cfg, self.seed = spec, int(target), cfg, int(seed)
        self.geoms = spec.geometries()
        self.n = len(self.geoms)
        self.sim = Sim.from_poses(self.geoms, spec.poses)
        self.sim.step(cfg.settle_steps)
        self.steps: list[StepResult] = []
        self.timing = {"observe": 0.0, "act": 0.0}
        self._obs: Observation | None = None

    @property
    def present(self) -> np.ndarray:
        return self.sim.present

    def poses(self) -> np.ndarray:
        return self.sim.poses()

    @property
    def done(self) -> bool:
        return not self.present[self.target] or len(self.steps) >= self.cfg.max_steps

    @property
    def success(self) -> bool:
        return not self.present[self.target] and not any(s.moved for s in self.steps)

    def observe(self) -> Observation:
        t = time.perf_counter()
        seed = self.seed * 1000 + len(self.steps)
        self._obs = observe(self.cfg.observation, self.geoms, self.poses(), self.present, self.cfg.camera, self.cfg.num_points, seed,
                            self.cfg.depth_noise, self.cfg.views)
        self.timing["observe"] += time.perf_counter() - t
        return self._obs

    def adjacency(self, obs: Observation) -> np.ndarray:
        return adjacency(obs, self.n, self.cfg.adjacency_eps)

    def step(self, action: Action) -> StepResult:
        if not self.present[action.obj]:
            raise ValueError(f"object {action.obj} was already retrieved")
        t = time.perf_counter()
        # Measured like a probe (after the pull and hold, object still held), then the object is
        # taken away and whatever rode on it falls: both segments count, as path lengths.
        before = self.poses()
        self.sim.pull(action.obj, action.direction, self.cfg.pull)
        held = self.poses()
        self.sim.remove(action.obj)
        self.sim.step_awake(self.cfg.pull.hold)
        after = self.poses()
        dt1, dr1 = pose_change(before, held)
        dt2, dr2 = pose_change(held, after)
        dt, dr = dt1 + dt2, dr1 + dr2
        others = self.present.copy()  # the manipulated object is gone now
        th = self.cfg.thresholds
        moved = np.flatnonzero(others & th.moved(np.nan_to_num(dt), np.nan_to_num(dr))).tolist()
        disp = float(np.sum(np.where(others & (np.nan_to_num(dt) > th.floor), np.nan_to_num(dt), 0.0)) * 100)
        dt[~others] = dr[~others] = np.nan
        d = np.asarray(action.direction, float)
        res = StepResult(int(action.obj), (d / np.linalg.norm(d)).tolist(), _nan_list(dt), _nan_list(dr), moved, disp)
        self.steps.append(res)
        self.timing["act"] += time.perf_counter() - t
        return res


def _nan_list(a: np.ndarray) -> list:
    return [None if not np.isfinite(x) else float(x) for x in a]
