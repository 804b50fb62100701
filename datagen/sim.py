"""SAPIEN CPU physics: tables, objects, settling, and the kinematic retrieval pull.

Poses are stored as 7-vectors ``[x, y, z, qw, qx, qy, qz]`` (metres, SAPIEN's wxyz quaternion).
Every physics what-if runs in a *fresh* scene rebuilt from poses: SAPIEN's ``pack()/unpack()`` does
not restore contact caches, so the same pull repeated in one scene differs by centimetres, while a
fresh scene is bit-identical run to run and across processes (DESIGN.md §2).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Generator
from typing import TypeVar

import numpy as np

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # "Failed to find system libvulkan": we never render here
    import sapien
    import sapien.physx as physx

from .objects import ObjectGeometry

T = TypeVar("T")
TIMESTEP = 1.0 / 240.0
TABLE_HALF = (0.4, 0.4, 0.025)  # table top at z = 0
GRAVITY = -9.81
PHYSX_SECONDS = [0.0]  # wall time spent inside PhysX stepping in this process (read by bench/datagen.py)
FALLEN_Z = -0.05  # m: below this an object has fallen off the table


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """PhysX settings of the scenes every probe and episode step runs in (``bench/labels.py``
    measures a setting's speed and its agreement with the default).

    ``contact_offset`` (m): how far apart two shapes start generating contacts (PhysX's default,
    1 cm); ``solver_iterations``: position iterations of every object's TGS solve (SAPIEN's default,
    10). The defaults are what every dataset before the field was recorded was made with; a scene
    built with them makes no PhysX setter call, so those datasets regenerate byte for byte.
    ``contact_offset`` must stay above the pull's ``clearance``: the pull asks PhysX whether a
    neighbour is still within it, and PhysX reports only pairs within the contact offset.
    ``timestep`` (s): the scene's physics step (1/240 s, what every dataset before the field ran); a
    retrieval's step counts (:class:`PullConfig`) are steps of it.
    """

    contact_offset: float = 0.01
    solver_iterations: int = 10
    timestep: float = TIMESTEP

    def validate(self) -> None:
        if not (isinstance(self.timestep, (int, float)) and 1 / 1000 <= self.timestep <= 1 / 60):
            raise ValueError(f"physics timestep must be in [1/1000, 1/60] s, got {self.timestep!r}")
        if not (isinstance(self.contact_offset, (int, float)) and 0 < self.contact_offset <= 0.05):
            raise ValueError(f"physics contact_offset must be in (0, 0.05] m, got {self.contact_offset!r}")
        if not isinstance(self.solver_iterations, int) or not 1 <= self.solver_iterations <= 255:
            raise ValueError(f"physics solver_iterations must be an integer in 1..255, got {self.solver_iterations!r}")

    @property
    def is_default(self) -> bool:
        return self == PhysicsConfig()

    def to_json(self) -> dict:
        """The fields; the time step only when it is not 1/240 s (manifests from before the field)."""
        d = dataclasses.asdict(self)
        if self.timestep == TIMESTEP:
            d.pop("timestep")
        return d

    def steps(self, n: int, timestep: float = TIMESTEP) -> int:
        """Physics steps of this config's time step that last as long as ``n`` steps of ``timestep``
        (1/240 s unless given); a phase of 0 steps stays 0, any other lasts at least one step."""
        return max(1, int(round(n * timestep / self.timestep))) if n else 0


PHYSX_DEFAULTS = PhysicsConfig()


@dataclasses.dataclass(frozen=True)
class PullConfig:
    """The kinematic retrieval of one object (:func:`clutterbench.datagen.step.retrieve`).

    The object moves ``distance`` m along d over ``steps`` physics steps; while any other object
    still touches it (closer than ``clearance`` m) the pull goes on at the same speed in stretches
    of ``extend`` m, up to ``max_distance`` m in all, so a neighbour is not measured while it still
    leans on the pulled object. Then the object is held still for ``hold`` steps, taken away, and
    the scene runs ``settle`` more steps before anything is measured (whatever rested on it falls).

    ``settle == 0`` is label rule 1 (datasets before 1.0.0): no extension, no removal, measured
    while the object is still held (:data:`RULE1_PULL`). ``physics``: the PhysX settings of the
    scene the step runs in (the same for a label's probe and an episode's step).
    """

    distance: float = 0.20
    steps: int = 120
    hold: int = 60
    settle: int = 60
    max_distance: float = 0.40
    extend: float = 0.05
    clearance: float = 0.005
    physics: PhysicsConfig = PHYSX_DEFAULTS

    def validate(self) -> None:
        self.physics.validate()
        if self.physics.contact_offset <= self.clearance:
            raise ValueError(f"physics contact_offset {self.physics.contact_offset} m must exceed the pull clearance "
                             f"{self.clearance} m (PhysX reports only neighbours within the contact offset)")
        for name in ("distance", "max_distance", "extend"):
            if not getattr(self, name) > 0:
                raise ValueError(f"pull {name} must be positive (m), got {getattr(self, name)!r}")
        if self.max_distance < self.distance:
            raise ValueError(f"pull max_distance {self.max_distance} m must be at least distance {self.distance} m")
        for name in ("steps", "hold", "settle"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < (1 if name == "steps" else 0):
                raise ValueError(f"pull {name} must be a {'positive' if name == 'steps' else 'non-negative'} step count, got {v!r}")

    def at_timestep(self, timestep: float) -> "PullConfig":
        """The same step in another physics time step: every phase lasts as long (and the pull keeps
        its speed), counted in steps of ``timestep``."""
        if timestep == self.physics.timestep:
            return self
        physics = dataclasses.replace(self.physics, timestep=timestep)
        n = lambda k: physics.steps(k, self.physics.timestep)
        return dataclasses.replace(self, steps=n(self.steps), hold=n(self.hold), settle=n(self.settle), physics=physics)

    @property
    def measured_held(self) -> bool:
        """Label rule 1: measured while the object is still held, before it is taken away."""
        return self.settle == 0

    def to_json(self) -> dict:
        """The manifest's ``pull`` field; rule 1 manifests carry the three fields that rule had, and
        ``physics`` is named only when it is not the default (what manifests without it were made with)."""
        d = dataclasses.asdict(self)
        d["physics"] = self.physics.to_json()
        if self.physics.is_default:
            d.pop("physics")
        return {k: d[k] for k in ("distance", "steps", "hold")} if self == RULE1_PULL else d

    @staticmethod
    def from_json(d: dict) -> "PullConfig":
        """Inverse of :meth:`to_json` (a manifest's ``pull``)."""
        d = dict(d)
        if set(d) == {"distance", "steps", "hold"}:
            return RULE1_PULL
        physics = PhysicsConfig(**d.pop("physics", {}))
        return PullConfig(**d, physics=physics)


RULE1_PULL = PullConfig(settle=0, max_distance=0.20)


@dataclasses.dataclass(frozen=True)
class MovementThresholds:
    """When an object counts as moved (every label, check and success): an object 'moved' when it translated more than ``translation`` m or rotated more than
    ``rotation`` rad. ``floor`` m and ``rotation_floor`` rad bound the null-rollout noise: smaller
    changes count as 0 in accumulated displacement and in direction scores."""

    translation: float = 0.01
    rotation: float = float(np.deg2rad(10.0))
    floor: float = 0.003
    rotation_floor: float = float(np.deg2rad(5.0))

    def moved(self, dt: np.ndarray, dr: np.ndarray) -> np.ndarray:
        return (np.asarray(dt) > self.translation) | (np.asarray(dr) > self.rotation)


def pose_to_vec(p: sapien.Pose) -> np.ndarray:
    return np.concatenate([np.asarray(p.p, dtype=np.float64), np.asarray(p.q, dtype=np.float64)])


def vec_to_pose(v) -> sapien.Pose:
    v = np.asarray(v, dtype=np.float64)
    return sapien.Pose(p=v[:3].astype(np.float32), q=v[3:7].astype(np.float32))


# The two quaternion helpers below stay hand-written on purpose: every committed dataset's bytes
# (observed points, null-rollout maxima in the manifests) come from these exact formulas. scipy's
# Rotation normalises the float32-stored quaternions first, which changes the results in the last
# bits (on 2,000 random poses: 0 matrices bit-identical, max difference 1.4e-7; angles up to 4.5e-7 rad),
# so the datasets would no longer regenerate byte for byte.
def quat_angle(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between wxyz quaternions, broadcasting over leading axes."""
    d = np.abs(np.sum(np.asarray(q0) * np.asarray(q1), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def pose_change(before: np.ndarray, after: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n,7) poses -> translation (n,) m and rotation (n,) rad."""
    return np.linalg.norm(after[:, :3] - before[:, :3], axis=1), quat_angle(before[:, 3:], after[:, 3:])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform_points(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ quat_to_matrix(pose[3:]).T + pose[:3]


class Sim:
    """A physics-only SAPIEN scene holding a table and a list of objects (index = object id).

    Removed objects stay in ``bodies`` as ``None`` so that ids never shift.
    """

    def __init__(self, physics: PhysicsConfig = PHYSX_DEFAULTS) -> None:
        self.physics = physics
        self.scene = sapien.Scene([physx.PhysxCpuSystem()])
        self.scene.set_timestep(physics.timestep)
        self.bodies: list[physx.PhysxRigidDynamicComponent | None] = []
        self.entities: list[sapien.Entity | None] = []
        self._add_table()

    def _add_table(self) -> None:
        mat = physx.PhysxMaterial(0.6, 0.6, 0.0)
        body = physx.PhysxRigidStaticComponent()
        shape = physx.PhysxCollisionShapeBox(half_size=np.array(TABLE_HALF, dtype=np.float32), material=mat)
        self._configure(shape)
        body.attach(shape)
        ent = sapien.Entity()
        ent.name = "table"
        ent.add_component(body)
        ent.set_pose(sapien.Pose(p=[0.0, 0.0, -TABLE_HALF[2]]))
        self.scene.add_entity(ent)

    def add_object(self, geom: ObjectGeometry, pose: np.ndarray, name: str = "") -> int:
        mat = physx.PhysxMaterial(geom.friction, geom.friction, 0.0)
        body = physx.PhysxRigidDynamicComponent()
        for part in geom.parts:
            shape = physx.PhysxCollisionShapeConvexMesh(
                vertices=np.ascontiguousarray(part, dtype=np.float32), scale=np.ones(3, dtype=np.float32), material=mat
            )
            shape.set_density(geom.density)
            self._configure(shape)
            body.attach(shape)
        if len(body.collision_shapes) != len(geom.parts):  # PhysX silently drops shapes that fail to cook
            raise RuntimeError(f"{len(geom.parts) - len(body.collision_shapes)} convex parts of a {geom.category} failed to cook")
        if self.physics.solver_iterations != PHYSX_DEFAULTS.solver_iterations:
            body.set_solver_position_iterations(self.physics.solver_iterations)
        body.set_max_depenetration_velocity(1.0)
        body.set_angular_damping(0.5)
        body.set_linear_damping(0.1)
        ent = sapien.Entity()
        ent.name = name or f"obj{len(self.bodies)}"
        ent.add_component(body)
        ent.set_pose(vec_to_pose(pose))
        self.scene.add_entity(ent)
        self.bodies.append(body)
        self.entities.append(ent)
        return len(self.bodies) - 1

    def _configure(self, shape) -> None:
        # the default makes no call: the scenes of the datasets made before the setting existed stay bit-identical
        if self.physics.contact_offset != PHYSX_DEFAULTS.contact_offset:
            shape.set_contact_offset(self.physics.contact_offset)

    @classmethod
    def from_poses(cls, geoms: list[ObjectGeometry], poses: np.ndarray, present: np.ndarray | None = None,
                   physics: PhysicsConfig = PHYSX_DEFAULTS) -> "Sim":
        """Fresh scene with every present object at its pose (velocities zero)."""
        sim = cls(physics)
        for k, (g, p) in enumerate(zip(geoms, poses)):
            sim.add_object(g, p)
        if present is not None:
            for k in np.flatnonzero(~np.asarray(present, dtype=bool)):
                sim.remove(int(k))
        return sim

    # ------------------------------------------------------------------ state
    @property
    def present(self) -> np.ndarray:
        return np.array([b is not None for b in self.bodies], dtype=bool)

    def poses(self) -> np.ndarray:
        """(n,7) poses; removed objects get NaN rows."""
        out = np.full((len(self.bodies), 7), np.nan)
        for k, b in enumerate(self.bodies):
            if b is not None:
                out[k] = pose_to_vec(b.entity_pose)
        return out

    def max_speed(self) -> float:
        """Fastest linear speed (m/s) of the objects still above the table top's level; objects that
        fell off the table fall forever (there is no floor) and are the caller's to re-drop."""
        v = [np.linalg.norm(b.linear_velocity) for b in self.bodies if b is not None and b.entity_pose.p[2] > FALLEN_Z]
        return float(max(v)) if v else 0.0

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            t = time.perf_counter()
            self.scene.step()
            PHYSX_SECONDS[0] += time.perf_counter() - t

    def settle(self, max_steps: int = 600, speed: float = 0.005, check_every: int = 20) -> int:
        """Step until every object is slower than ``speed`` m/s; returns steps taken."""
        taken = 0
        while taken < max_steps:
            self.step(check_every)
            taken += check_every
            if self.max_speed() < speed:
                break
        return taken

    def settle_awake(self, window: int = 60, translation: float = 0.001, rotation: float = float(np.deg2rad(1.0)),
                     max_steps: int = 2400) -> bool:
        """Step awake until no object moves more than ``translation`` m / ``rotation`` rad over a
        ``window`` of steps; True when that happened within ``max_steps``.

        Awake piles jitter in place at ~1-2 cm/s without going anywhere, so rest is judged by
        displacement over a window, not by velocity.
        """
        taken = 0
        while taken < max_steps:
            before = self.poses()
            self.step_awake(window)
            taken += window
            dt, dr = pose_change(before, self.poses())
            keep = np.isfinite(dt) & (before[:, 2] > FALLEN_Z)
            if not keep.any() or (dt[keep].max() < translation and dr[keep].max() < rotation):
                return True
        return False

    def contacts(self, tol: float = 1e-3) -> np.ndarray:
        """(n,n) bool, symmetric: objects whose shapes touch (separation < ``tol`` m) now."""
        # match by entity name: the Python wrappers of contact bodies are not the stored ones
        index = {e.name: k for k, e in enumerate(self.entities) if e is not None}
        out = np.zeros((len(self.bodies), len(self.bodies)), dtype=bool)
        for c in self.scene.get_contacts():
            a, b = (index.get(x.entity.name) for x in c.bodies)
            if a is not None and b is not None and c.points and min(p.separation for p in c.points) < tol:
                out[a, b] = out[b, a] = True
        return out

    def remove(self, k: int) -> None:
        ent = self.entities[k]
        if ent is not None:
            self.scene.remove_entity(ent)
        self.bodies[k] = None
        self.entities[k] = None

    def top_z_over(self, xy: np.ndarray, radius: float) -> float:
        """Highest AABB top of objects whose AABB comes within ``radius`` of the xy point."""
        top = 0.0
        for b in self.bodies:
            if b is None:
                continue
            lo, hi = b.compute_global_aabb_tight()
            if np.all(xy + radius >= lo[:2]) and np.all(xy - radius <= hi[:2]):
                top = max(top, float(hi[2]))
        return top

    # ------------------------------------------------------------------ actions
    def pull(self, k: int, direction: np.ndarray, cfg: PullConfig = PullConfig()) -> float:
        """Retrieve object k kinematically along unit ``direction`` and hold it there; returns the
        distance pulled (m): ``cfg.distance``, extended while a neighbour still touches it."""
        return self.run(self.pull_program(k, direction, cfg))

    def run(self, program: Generator[None, None, T]) -> T:
        """Drive a step program (it yields once per physics step it needs; every step is awake)."""
        while True:
            try:
                next(program)
            except StopIteration as done:
                return done.value
            self.step_awake()

    def pull_program(self, k: int, direction: np.ndarray, cfg: PullConfig = PullConfig()) -> Generator[None, None, float]:
        """:meth:`pull` as a step program: it sets the kinematic target of each step, yields for the
        step to be taken (by :meth:`run`, or in lockstep with other scenes by
        :func:`clutterbench.datagen.batch.probe_batch`) and returns the distance pulled."""
        body = self.bodies[k]
        d = np.asarray(direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        start = pose_to_vec(body.entity_pose)
        body.set_kinematic(True)
        for s in range(1, cfg.steps + 1):
            target = start.copy()
            target[:3] += d * cfg.distance * s / cfg.steps
            body.set_kinematic_target(vec_to_pose(target))
            yield
        pulled = cfg.distance
        per_step = cfg.distance / cfg.steps  # m: the extension keeps the pull's speed
        while pulled < cfg.max_distance - 1e-9 and self.touching(k, cfg.clearance):
            goal = min(cfg.max_distance, pulled + cfg.extend)
            n = max(1, int(round((goal - pulled) / per_step)))
            for s in range(1, n + 1):
                target = start.copy()
                target[:3] += d * (pulled + (goal - pulled) * s / n)
                body.set_kinematic_target(vec_to_pose(target))
                yield
            pulled = goal
        for _ in range(cfg.hold):
            yield
        return pulled

    def touching(self, k: int, tol: float) -> bool:
        """Does any other object come closer than ``tol`` m to object k (PhysX contact pairs, which
        are reported within the shapes' contact offset of 1 cm)?"""
        name = self.entities[k].name
        others = {e.name for j, e in enumerate(self.entities) if e is not None and j != k}
        for c in self.scene.get_contacts():
            a, b = (x.entity.name for x in c.bodies)
            if (a == name and b in others) or (b == name and a in others):
                if c.points and min(p.separation for p in c.points) < tol:
                    return True
        return False

    def step_awake(self, n: int = 1) -> None:
        """Step with every dynamic body woken first. PhysX does not wake a sleeping body when a
        kinematic neighbour moves away from it: a book leaning on a box stayed leaning on thin air
        when the box was pulled out sideways. Every what-if (pull, hold, null rollout) steps this way."""
        for _ in range(n):
            for b in self.bodies:
                if b is not None and not b.kinematic:
                    b.wake_up()
            t = time.perf_counter()
            self.scene.step()
            PHYSX_SECONDS[0] += time.perf_counter() - t
