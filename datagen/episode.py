"""A retrieval episode's world: a clutter rebuilt in SAPIEN, observed and acted on step by step."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..common.configs import check_options, nonnegative_int, one_of, option, positive_int
from .clutter import ClutterSpec
from .gripper import GRASPS, GRIPPER, GraspConfig, execute_grasp, pregrasp_in_collision
from .observe import BACKENDS, Camera, Observation, adjacency, observe
from .probe import ProbeResult, probe
from .sim import FALLEN_Z, TIMESTEP, PullConfig, Sim, MovementThresholds
from .step import retrieve, settle_after

EXECUTIONS = ("kinematic", "gripper")


@dataclasses.dataclass(frozen=True)
class EpisodeConfig:
    """``max_steps``: actions allowed before the episode fails; ``settle_steps``: steps the rebuilt
    scene runs before the first observation (0, the default: the episode starts at the recorded
    poses, see below); ``execution``: how an action is carried out:

    - ``kinematic``: the retrieval step of the probes that make the labels (``pull``: pulled along
      the direction until clear of its neighbours, held, taken away, settled);
    - ``gripper``: the floating parallel-jaw gripper approaches along the grasp pose to the grasp
      point, closes and retrieves along the direction (``grasp``); a held object is taken away,
      a failed grasp leaves it in the scene (the step counts, the episode goes on).

    ``fresh_steps`` (default): every step runs in a scene rebuilt from the current poses, exactly
    as a probe does, so a probe of the current state and the episode's step are the same rollout
    bit for bit (a scene carried over from step to step keeps contact caches and sleep states that
    no probe sees: on 40 desk piles, 7 removals that a fresh scene called safe moved something
    there). Only poses carry over between steps; what a settled step leaves moving is a failure
    already.

    A clutter's recorded poses are its canonical rest (:func:`clutterbench.datagen.clutter.canonical_rest`),
    the poses every label probe starts from, so an episode starts there too and its first step is
    the labelling probe bit for bit. Settling the rebuilt scene first drifts the poses by up to
    0.3 mm, and the probes are not robust to that: in food 1.0.0's ``c000500028``, object 6 pulled
    along probe direction 8 moved objects 0 and 10 in the label and 0, 8, 10 and 12 after a 60-step
    settle, which changed its best direction and broke the oracle's episode. ``settle_steps`` > 0
    is for poses that are not a canonical rest (hand-written ones go through
    :func:`~clutterbench.datagen.clutter.settle_spec` instead).
    """

    max_steps: int = option(12, "step limit per episode", check=positive_int)
    settle_steps: int = option(0, "steps the rebuilt scene runs before the first observation", check=nonnegative_int)
    num_points: int = 4096
    adjacency_eps: float = 0.04
    execution: str = option("kinematic", "kinematic: the object is moved along the direction, as in the probes that "
                            "made the training data; gripper: the floating parallel-jaw gripper grasps where the "
                            "affordance predictor says, then retrieves along the direction", choices=EXECUTIONS)
    grasp: GraspConfig = GRASPS[GRIPPER]
    observation: str = option("raycast", "observation backend: raycast or sapien (needs Vulkan)", check=one_of(*BACKENDS))
    depth_noise: float = 0.0  # m
    views: int = 1
    pull: PullConfig = PullConfig()
    thresholds: MovementThresholds = MovementThresholds()
    camera: Camera = Camera()
    fresh_steps: bool = True

    def __post_init__(self) -> None:
        check_options(self)
        if self.execution == "gripper" and self.pull.physics.timestep != TIMESTEP:
            raise ValueError(f"gripper execution runs the hand's drive tuned at {TIMESTEP:.6g} s physics steps; these "
                             f"episodes' step (their dataset's) uses {self.pull.physics.timestep:.6g} s: run gripper "
                             f"episodes on a dataset made with --timestep {TIMESTEP:.6g}")


@dataclasses.dataclass
class Action:
    """Retrieve object ``obj`` along unit ``direction``; ``info`` is logged with the step.

    ``grasp``: ``{"point": (3,), "rotation": (3,3), "opening": m}`` for ``gripper`` execution (the
    runner's grasp planner fills it in when the method leaves it out)."""

    obj: int
    direction: np.ndarray
    info: dict = dataclasses.field(default_factory=dict)
    grasp: dict | None = None


@dataclasses.dataclass
class StepResult:
    obj: int
    direction: list
    translation: list  # (n,) m of every object, NaN for objects already gone or the manipulated one
    rotation: list
    moved: list  # ids of non-manipulated objects that moved
    displacement_cm: float  # summed translation above the noise floor of the non-manipulated objects
    retrieved: bool = True  # the object left the scene (always so in kinematic execution)
    grasp: dict | None = None  # gripper execution: point, rotation, opening, success, reason
    fell: list = dataclasses.field(default_factory=list)  # ids that fell off the table in this step (then taken away)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


class RetrievalEnv:
    """One episode's SAPIEN scene: the poses (and which objects are present) carry over from step to
    step; with ``EpisodeConfig.fresh_steps`` each step runs in a scene rebuilt from them."""

    def __init__(self, spec: ClutterSpec, target: int, cfg: EpisodeConfig = EpisodeConfig(), seed: int = 0):
        if cfg.pull.measured_held:
            raise ValueError("an episode step takes the retrieved object away: pull.settle must be at least 1 step "
                             "(settle=0 is label rule 1, for regenerating old datasets only)")
        cfg.pull.validate()
        self.spec, self.target, self.cfg, self.seed = spec, int(target), cfg, int(seed)
        self.geoms = spec.geometries()
        self.n = len(self.geoms)
        self.sim = Sim.from_poses(self.geoms, spec.poses, physics=cfg.pull.physics)
        if cfg.settle_steps:
            self.sim.step(cfg.settle_steps)
        self.steps: list[StepResult] = []
        self.fallen = np.zeros(self.n, bool)  # fell off the table: taken out of the scene, never "retrieved"
        self.timing = {"observe": 0.0, "act": 0.0}
        self._obs: Observation | None = None
        self._adj: np.ndarray | None = None
        self._probes: dict[tuple, ProbeResult] = {}
        self.probe_rollouts = 0  # fresh-scene probes made through :meth:`probe`

    @property
    def present(self) -> np.ndarray:
        return self.sim.present

    def poses(self) -> np.ndarray:
        return self.sim.poses()

    @property
    def target_retrieved(self) -> bool:
        return not self.present[self.target] and not self.fallen[self.target]

    @property
    def done(self) -> bool:
        return not self.present[self.target] or len(self.steps) >= self.cfg.max_steps

    @property
    def success(self) -> bool:
        return self.target_retrieved and not any(s.moved for s in self.steps)

    def observe(self) -> Observation:
        t = time.perf_counter()
        seed = self.seed * 1000 + len(self.steps)
        self._obs = observe(self.cfg.observation, self.geoms, self.poses(), self.present, self.cfg.camera, self.cfg.num_points, seed,
                            self.cfg.depth_noise, self.cfg.views)
        self._adj = None
        self.timing["observe"] += time.perf_counter() - t
        return self._obs

    def adjacency(self, obs: Observation) -> np.ndarray:
        """(n,n) bool adjacency of an observation, computed once for the current one (the policy and
        the runner's failure attribution both ask); read-only."""
        if obs is self._obs and self._adj is not None:
            return self._adj
        adj = adjacency(obs, self.n, self.cfg.adjacency_eps)
        adj.flags.writeable = False
        if obs is self._obs:
            self._adj = adj
        return adj

    def step(self, action: Action) -> StepResult:
        if not self.present[action.obj]:
            raise ValueError(f"object {action.obj} was already retrieved")
        if self.cfg.execution == "gripper" and action.grasp is None:
            raise ValueError(f"gripper execution needs a grasp for object {action.obj} (Action.grasp)")
        t = time.perf_counter()
        if self.cfg.fresh_steps:
            self.sim = Sim.from_poses(self.geoms, self.poses(), self.present, self.cfg.pull.physics)
        # The one retrieval step that probes run too (clutterbench.datagen.step): pull until clear,
        # hold, take away, settle, measure both segments as path lengths.
        before = self.poses()
        d = np.asarray(action.direction, float)
        d = d / np.linalg.norm(d)
        grasp_info, retrieved = None, True
        if self.cfg.execution == "kinematic":
            step = retrieve(self.sim, action.obj, d, self.cfg.pull)
        else:
            g = action.grasp
            point, rot, opening = np.asarray(g["point"], float), np.asarray(g["rotation"], float), float(g.get("opening", self.cfg.grasp.hand.max_opening))
            grasp_info = {"point": point.tolist(), "rotation": rot.tolist(), "opening": opening}
            trace: dict = {}
            if pregrasp_in_collision(self.geoms, before, self.present, point, rot, self.cfg.grasp, opening, trace):
                # the hand cannot get there: nothing in the live scene is touched
                grasp_info.update(success=False, reason="pre-grasp pose in collision", lifted_m=0.0, hand=trace)
                res = StepResult(int(action.obj), d.tolist(), _nan_list(np.where(self.present, 0.0, np.nan)),
                                 _nan_list(np.where(self.present, 0.0, np.nan)), [], 0.0, False, grasp_info)
                self.steps.append(res)
                self.timing["act"] += time.perf_counter() - t
                return res
            out = execute_grasp(self.sim, action.obj, point, rot, d, self.cfg.grasp, opening)
            retrieved = out.success
            out.gripper.remove()
            step = settle_after(self.sim, before, action.obj, retrieved, self.cfg.pull)
            grasp_info.update(success=bool(out.success), reason=out.reason, lifted_m=float(out.lifted), hand=out.trace)
        after = step.after
        dt, dr = step.change(self.cfg.pull.measured_held)
        others = self.present.copy()
        others[action.obj] = False  # the manipulated object: gone, or still in the gripper's failed grasp
        th = self.cfg.thresholds
        moved = np.flatnonzero(others & th.moved(np.nan_to_num(dt), np.nan_to_num(dr))).tolist()
        disp = float(np.sum(np.where(others & (np.nan_to_num(dt) > th.floor), np.nan_to_num(dt), 0.0)) * 100)
        dt[~others] = dr[~others] = np.nan
        # The table has no floor: an object that fell off would fall on through every later step. It
        # counts in this step (to the table's level), then it is taken out of the scene.
        fell = np.flatnonzero(others & (after[:, 2] < FALLEN_Z)).tolist()
        for k in fell:
            self.sim.remove(k)
            self.fallen[k] = True
        res = StepResult(int(action.obj), d.tolist(), _nan_list(dt), _nan_list(dr), moved, disp, bool(retrieved), grasp_info,
                         fell)
        self.steps.append(res)
        self.timing["act"] += time.perf_counter() - t
        return res

    def probe(self, i: int, direction: np.ndarray) -> ProbeResult:
        """The retrieval step of object i along ``direction`` in a fresh scene rebuilt from the current
        state (what the oracle asks); cached per state, so the direction and dynamics questions of one
        observation share their rollouts."""
        key = self.probe_key(i, direction)
        if key not in self._probes:
            if len(self._probes) > 4096:
                self._probes.clear()
            self._probes[key] = probe(self.geoms, self.poses(), int(i), np.asarray(direction, float), self.present, self.cfg.pull)
            self.probe_rollouts += 1
        return self._probes[key]

    def probe_key(self, i: int, direction: np.ndarray) -> tuple:
        """Identifies a probe: the current state, the object and the direction."""
        return self.state_key(), int(i), np.asarray(direction, np.float64).round(9).tobytes()

    def state_key(self) -> bytes:
        """Bytes that identify the current physical state (poses and which objects are present)."""
        return self.poses().tobytes() + self.present.tobytes()


def _nan_list(a: np.ndarray) -> list:
    return [None if not np.isfinite(x) else float(x) for x in a]
