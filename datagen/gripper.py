"""A floating parallel-jaw gripper in SAPIEN: a fixed root, prismatic x/y/z and revolute z-y-x
joints (the wrist pose), a palm and two PD-driven prismatic fingers. Its contacts are real physics.

Gripper frame: fingers extend along +z (the approach axis, pointing into the object) and open along
±y. A grasp is (point p, rotation r): the finger pads' centre goes to p with the gripper frame's
rotation r. :func:`grasp_rollout` approaches, closes, retrieves along d and reports the outcome.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import sapien
import sapien.physx as physx
from transforms3d.euler import mat2euler

from .objects import ObjectGeometry
from .sim import PullConfig, Sim, MovementThresholds, pose_change

PALM_HALF = (0.012, 0.045, 0.01)  # m
FINGER_HALF = (0.01, 0.006, 0.025)
FINGER_OFFSET = 0.035  # palm centre -> finger-pad centre along +z
MAX_OPENING = 0.09  # m between the pads
_X_TO_Y = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]  # joint frames: PhysX joints act along/about x
_X_TO_NEG_Y = [np.cos(-np.pi / 4), 0.0, 0.0, np.sin(-np.pi / 4)]
_X_TO_Z = [np.cos(-np.pi / 4), 0.0, np.sin(-np.pi / 4), 0.0]
# wrist joints root -> palm: (link name, joint type, joint-frame quaternion); z-y-x Euler for rotation
_WRIST_CHAIN = [("x", "prismatic", [1, 0, 0, 0]), ("y", "prismatic", _X_TO_Y), ("z", "prismatic", _X_TO_Z),
                ("rz", "revolute", _X_TO_Z), ("ry", "revolute", _X_TO_Y), ("rx", "revolute", [1, 0, 0, 0])]


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    """Durations in steps (1/240 s), distances in m, force in N."""

    pregrasp: float = 0.03  # the finger tips start this far back from the grasp point along the approach axis
    depth: float = 0.03  # the pads' centre goes this far beyond the grasp point (a surface point)
    approach_steps: int = 60
    close_steps: int = 60
    grip_force: float = 20.0
    retrieve: PullConfig = PullConfig()
    success_fraction: float = 0.75  # the object must follow the gripper this fraction of the retrieval


def grasp_frame(approach: np.ndarray, yaw: float) -> np.ndarray:
    """Rotation (3,3) whose z axis is ``approach`` and whose y (opening) axis is turned by ``yaw``."""
    z = np.asarray(approach, float) / np.linalg.norm(approach)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x0 = np.cross(ref, z)
    x0 /= np.linalg.norm(x0)
    y0 = np.cross(z, x0)
    x = np.cos(yaw) * x0 + np.sin(yaw) * y0
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


class Gripper:
    """The articulation plus helpers to command the wrist pose and the opening."""

    def __init__(self, sim: Sim):
        scene = sim.scene
        b = scene.create_articulation_builder()
        mat = physx.PhysxMaterial(1.0, 1.0, 0.0)
        root = b.create_link_builder()
        root.set_name("root")
        parent = root
        for name, kind, q in _WRIST_CHAIN:
            link = b.create_link_builder(parent)
            link.set_name(name)
            limits = [[-2.0, 2.0]] if kind == "prismatic" else [[-4 * np.pi, 4 * np.pi]]
            pose = sapien.Pose(q=np.asarray(q, np.float32))
            link.set_joint_properties(kind, limits, pose, pose)
            parent = link
        # the last wrist link carries the palm
        parent.add_box_collision(half_size=PALM_HALF, material=mat, density=500)
        for name, q, side in (("finger_l", _X_TO_Y, 1), ("finger_r", _X_TO_NEG_Y, -1)):
            f = b.create_link_builder(parent)
            f.set_name(name)
            f.add_box_collision(pose=sapien.Pose(p=[0, side * FINGER_HALF[1], 0]), half_size=FINGER_HALF, material=mat, density=500)
            f.set_joint_properties("prismatic", [[0.0, MAX_OPENING / 2]], sapien.Pose(p=[0, 0, FINGER_OFFSET], q=q),
                                   sapien.Pose(q=q))
        self.art = b.build(fix_root_link=True)
        for link in self.art.links:
            link.set_disable_gravity(True)
        self.joints = self.art.active_joints
        for j in self.joints[:3]:
            j.set_drive_property(stiffness=2e4, damping=2e3, force_limit=500)
        for j in self.joints[3:6]:
            j.set_drive_property(stiffness=2e3, damping=2e2, force_limit=200)
        for j in self.joints[6:]:
            j.set_drive_property(stiffness=2e3, damping=1e2, force_limit=20)
        self.sim = sim

    @staticmethod
    def wrist_q(point: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Joint values placing the finger-pad centre at ``point`` with gripper rotation ``rot``."""
        wrist = np.asarray(point, float) - rot[:, 2] * FINGER_OFFSET
        az, ay, ax = mat2euler(rot, axes="rzyx")
        return np.array([*wrist, az, ay, ax])

    def set_wrist(self, q6: np.ndarray, opening: float, teleport: bool = False) -> None:
        targets = np.concatenate([q6, [opening / 2, opening / 2]]).astype(np.float32)
        if teleport:
            self.art.set_qpos(targets)
            self.art.set_qvel(np.zeros_like(targets))
        for j, t in zip(self.joints, targets):
            j.set_drive_target(float(t))

    def close(self, force: float) -> None:
        for j in self.joints[6:]:
            j.set_drive_property(stiffness=2e3, damping=1e2, force_limit=force)
            j.set_drive_target(0.0)

    def opening(self) -> float:
        return float(self.art.qpos[6] + self.art.qpos[7])

    def remove(self) -> None:
        """Take the gripper out of the scene (after a grasp in a live episode)."""
        self.sim.scene.remove_articulation(self.art)

    LINK_NAMES = frozenset(["root", *(name for name, _, _ in _WRIST_CHAIN), "finger_l", "finger_r"])

    def touching(self) -> set[str]:
        """Names of the entities (objects, table) the gripper touches now."""
        out = set()
        for c in self.sim.scene.get_contacts():
            names = [x.entity.name for x in c.bodies]
            if c.points and min(p.separation for p in c.points) < 1e-3 and any(n in self.LINK_NAMES for n in names):
                out |= {n for n in names if n not in self.LINK_NAMES}
        return out


@dataclasses.dataclass
class GraspResult:
    success: bool
    lifted: float  # m the object followed the gripper along d
    opening: float  # m between the pads after closing
    translation: np.ndarray  # (n,) every object's change (the grasped one included)
    rotation: np.ndarray
    moved: np.ndarray  # (n,) bool, non-grasped objects that moved
    reason: str


@dataclasses.dataclass
class GraspOutcome:
    """What :func:`execute_grasp` saw: the object still in the scene, the gripper still in it."""

    success: bool
    lifted: float
    opening: float
    reason: str
    gripper: "Gripper"


def execute_grasp(sim: Sim, obj: int, point: np.ndarray, rot: np.ndarray, direction: np.ndarray,
                  cfg: GraspConfig = GraspConfig(), opening: float = MAX_OPENING) -> GraspOutcome:
    """Run one grasp in a live scene: a gripper is added at the pre-grasp pose, approaches along
    rot's z axis to ``point``, closes and retrieves along ``direction``, then holds.

    The gripper (and the object, whatever happened) stay in ``sim``; the caller measures and then
    removes them (:meth:`Gripper.remove`, :meth:`Sim.remove`)."""
    opening = float(min(MAX_OPENING, opening))
    g = Gripper(sim)
    approach = rot[:, 2]
    pads = np.asarray(point, float) + approach * cfg.depth
    start = g.wrist_q(np.asarray(point, float) - approach * (cfg.pregrasp + FINGER_HALF[2]), rot)
    goal = g.wrist_q(pads, rot)
    g.set_wrist(start, opening, teleport=True)
    sim.step_awake(2)
    if g.touching():
        return GraspOutcome(False, 0.0, opening, "pre-grasp pose in collision", g)
    for s in range(1, cfg.approach_steps + 1):
        g.set_wrist(start + (goal - start) * s / cfg.approach_steps, opening)
        sim.step_awake()
    g.close(cfg.grip_force)
    sim.step_awake(cfg.close_steps)
    held = g.opening()
    obj_start = sim.poses()[obj, :3].copy()
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    r = cfg.retrieve
    wrist0 = goal.copy()
    for s in range(1, r.steps + 1):
        q = wrist0.copy()
        q[:3] += d * r.distance * s / r.steps
        for j, t in zip(g.joints[:6], q):
            j.set_drive_target(float(t))
        sim.step_awake()
    sim.step_awake(r.hold)
    lifted = float(np.dot(sim.poses()[obj, :3] - obj_start, d))
    ok = lifted >= cfg.success_fraction * r.distance and held > 0.002
    reason = "held" if ok else ("fingers closed on nothing" if held <= 0.002 else f"object slipped (followed {lifted * 100:.1f} cm)")
    return GraspOutcome(bool(ok), lifted, held, reason, g)


def pregrasp_in_collision(geoms: list[ObjectGeometry], poses: np.ndarray, present: np.ndarray | None, point: np.ndarray,
                          rot: np.ndarray, cfg: GraspConfig = GraspConfig(), opening: float = MAX_OPENING) -> bool:
    """Would the gripper at the pre-grasp pose touch anything? Checked in a scene rebuilt from
    ``poses``, so a live episode is not pushed around by a gripper placed inside its objects."""
    sim = Sim.from_poses(geoms, poses, present, cfg.retrieve.physics)
    g = Gripper(sim)
    start = g.wrist_q(np.asarray(point, float) - rot[:, 2] * (cfg.pregrasp + FINGER_HALF[2]), rot)
    g.set_wrist(start, float(min(MAX_OPENING, opening)), teleport=True)
    sim.step_awake(2)
    return bool(g.touching())


def grasp_rollout(geoms: list[ObjectGeometry], poses: np.ndarray, obj: int, point: np.ndarray, rot: np.ndarray,
                  direction: np.ndarray = np.array([0.0, 0.0, 1.0]), cfg: GraspConfig = GraspConfig(),
                  th: MovementThresholds = MovementThresholds(), opening: float = MAX_OPENING) -> GraspResult:
    """Approach along rot's z axis to ``point`` on object ``obj`` with the fingers ``opening`` apart
    (see :func:`pre_opening`), close, retrieve along ``direction``, in a scene rebuilt from ``poses``
    (every object present: the grasps stage rolls grasps out on whole piles)."""
    sim = Sim.from_poses(geoms, poses, physics=cfg.retrieve.physics)
    before = sim.poses()
    out = execute_grasp(sim, obj, point, rot, direction, cfg, opening)
    dt, dr = pose_change(before, sim.poses())
    dt, dr = np.nan_to_num(dt), np.nan_to_num(dr)
    n = len(geoms)
    if out.reason == "pre-grasp pose in collision":
        return GraspResult(False, 0.0, out.opening, dt, dr, np.zeros(n, bool), out.reason)
    others = np.ones(n, bool)
    others[obj] = False
    moved = others & th.moved(dt, dr)
    return GraspResult(out.success, out.lifted, out.opening, dt, dr, moved, out.reason)


def frame_with_opening(approach: np.ndarray, opening: np.ndarray) -> np.ndarray:
    """Rotation (3,3) with z = ``approach`` and y (the opening axis) as close to ``opening`` as
    orthogonality allows."""
    z = np.asarray(approach, float) / np.linalg.norm(approach)
    y = np.asarray(opening, float) - np.dot(opening, z) * z
    if np.linalg.norm(y) < 1e-6:
        return grasp_frame(z, 0.0)
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], axis=1)


def pre_opening(points: np.ndarray, rot: np.ndarray, margin: float = 0.03) -> float:
    """Finger opening for the approach: the object's observed extent along the opening axis plus
    ``margin``, at most :data:`MAX_OPENING` (opening wide sweeps the neighbours)."""
    return float(min(MAX_OPENING, np.ptp(np.asarray(points) @ rot[:, 1]) + margin))


def sample_grasps(points: np.ndarray, count: int, rng: np.random.Generator, max_tilt: float = np.deg2rad(20.0),
                  central_fraction: float = 0.3) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` candidate grasps on an object's observed points: (surface point, rotation).

    Points are spread by farthest-point sampling over the upper half of the object (a top-down hand
    cannot reach below its widest part), among the ``central_fraction`` of those points nearest its
    middle seen from above; approaches are straight down or tilted up to ``max_tilt``. Every
    other candidate closes across the object's narrowest horizontal axis (principal axes of the
    observed points, +-15 deg), the rest at a random yaw, so labels hold both likely and unlikely
    grasps.
    """
    from .observe import farthest_point_sample

    z = points[:, 2]
    upper = points[z >= np.quantile(z, 0.5)]
    # grasp points near the middle of the object seen from above: farthest-point sampling over all
    # of the upper half lands on rims and corners, where the pads catch an edge and the object slips
    r_xy = np.linalg.norm(upper[:, :2] - upper[:, :2].mean(0), axis=1)
    central = upper[r_xy <= np.quantile(r_xy, central_fraction)]
    picks = farthest_point_sample(central[rng.permutation(len(central))], count)
    xy = points[:, :2] - points[:, :2].mean(0)
    _, vecs = np.linalg.eigh(xy.T @ xy if len(xy) > 2 else np.eye(2))
    minor = vecs[:, 0]  # eigh sorts ascending: the narrowest spread first
    out = []
    for k, p in enumerate(picks):
        tilt = rng.uniform(0.0, max_tilt)
        az = rng.uniform(0.0, 2 * np.pi)
        approach = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
        jitter = rng.normal(0.0, np.deg2rad(15.0))
        random_yaw = rng.uniform(0.0, np.pi)
        if k % 2 == 0:
            c, s = np.cos(jitter), np.sin(jitter)
            u = np.array([c * minor[0] - s * minor[1], s * minor[0] + c * minor[1], 0.0])
            rot = frame_with_opening(approach, u)
        else:
            rot = grasp_frame(approach, random_yaw)
        out.append((p.astype(np.float64), rot))
    return out


__all__ = ["GraspConfig", "GraspOutcome", "GraspResult", "Gripper", "execute_grasp", "frame_with_opening", "grasp_frame", "grasp_rollout", "pre_opening", "pregrasp_in_collision", "sample_grasps"]
