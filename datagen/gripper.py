"""A floating parallel-jaw gripper in SAPIEN: a fixed root, prismatic x/y/z and revolute z-y-x
joints (the wrist pose), a palm and two PD-driven prismatic fingers. Its contacts are real physics.

Gripper frame: fingers extend along +z (the approach axis, pointing into the object) and open along
±y. A grasp is (point p, rotation r): the finger pads' centre goes ``depth`` beyond p along the approach
with the gripper frame's rotation r. :func:`grasp_rollout` approaches, closes, retrieves along d and
reports the outcome; where grasps come from is :mod:`clutterbench.datagen.grasp_candidates`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import sapien
import sapien.physx as physx
from transforms3d.euler import mat2euler

from .objects import ObjectGeometry
from .sim import PullConfig, Sim, MovementThresholds, pose_change

FINGER_HALF = (0.01, 0.006, 0.025)  # m: each finger's box; its inner face is the pad, 5 cm along the approach
FINGER_OFFSET = 0.035  # palm centre -> finger-pad centre along +z
_X_TO_Y = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]  # joint frames: PhysX joints act along/about x
_X_TO_NEG_Y = [np.cos(-np.pi / 4), 0.0, 0.0, np.sin(-np.pi / 4)]
_X_TO_Z = [np.cos(-np.pi / 4), 0.0, np.sin(-np.pi / 4), 0.0]
# wrist joints root -> palm: (link name, joint type, joint-frame quaternion); z-y-x Euler for rotation
_WRIST_CHAIN = [("x", "prismatic", [1, 0, 0, 0]), ("y", "prismatic", _X_TO_Y), ("z", "prismatic", _X_TO_Z),
                ("rz", "revolute", _X_TO_Z), ("ry", "revolute", _X_TO_Y), ("rx", "revolute", [1, 0, 0, 0])]
PALM_LINK = _WRIST_CHAIN[-1][0]  # the last wrist link carries the palm
PALM_HALF_DEPTH, PALM_HALF_THICKNESS = 0.012, 0.01  # m: the palm box across the opening and along the approach
TRACE_EVERY = 10  # physics steps between the points of the palm's recorded path


@dataclasses.dataclass(frozen=True)
class HandConfig:
    """The parallel-jaw hand: its stroke and how its fingers close (``bench/grasps.py`` and
    ``clutterbench testbed`` measure what holds).

    ``max_opening`` (m between the pads) and ``palm_half_width`` (m, along the opening axis);
    ``finger_stiffness`` (N/m) of the finger drives and ``close_target`` (m, each finger's drive
    target when closing: below 0 is past closed, so the grip force saturates at the force limit on
    thin objects too instead of fading with the remaining gap); ``solver_iterations`` of the hand's
    articulation (0: SAPIEN's own, no setter call); ``table_clearance`` (m): a downward approach
    stops where the finger tips are this far above the table (None: no limit).
    """

    max_opening: float
    palm_half_width: float
    finger_stiffness: float
    close_target: float
    solver_iterations: int
    table_clearance: float | None


# 1: the hand of the 0.x grasps datasets (9 cm stroke, stiff fingers closing to 0): 14% of its grasps
#    held on the demo piles; most objects are wider than its stroke, and its stiff fingers squeeze
#    thin ones (pens) out from under the pads;
# 2: a 14 cm stroke (a Robotiq 2F-140's), soft finger drives pushing 2 cm past closed, 40 solver
#    iterations for the hand (at SAPIEN's own, 7 of 48 book grasps slipped in the hand), finger tips
#    kept 1.5 mm above the table (README.md, "Gripper": every testbed grasp of 13 categories held);
# 3: gripper 2's fingers on a 20 cm stroke (a wider palm), so that the flat wide objects of desk and
#    kitchen piles (books, tablets, trays, plates, bowls: 13-20 cm across their narrow side) fit;
# 5: gripper 3's stroke and fingers on a compact palm, 10 cm across (the fingers ride out past its
#    ends when opened wider): gripper 3's 23 cm palm, just above the object's top, met any taller
#    neighbour within 11.5 cm, so that 16% of the support graphs' leaves had no clear candidate for it alone.
HANDS = {1: HandConfig(0.09, 0.045, 2e3, 0.0, 0, None), 2: HandConfig(0.14, 0.085, 300.0, -0.02, 40, 0.0015),
         3: HandConfig(0.20, 0.115, 300.0, -0.02, 40, 0.0015), 5: HandConfig(0.20, 0.05, 300.0, -0.02, 40, 0.0015)}
HANDS[6] = HANDS[5]  # gripper 6 is gripper 5's hand with more pile candidates (GRASPS)
GRIPPER = 6  # the default hand and grasp execution (episodes, the grasps stage, the testbed)
HAND = HANDS[GRIPPER]
MAX_OPENING = HAND.max_opening  # every hand from gripper 3 on: the 20 cm stroke


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    """Durations in steps (1/240 s), distances in m, force in N.

    ``lift`` (m): straight up after closing, before the retrieval along the direction (0: the
    retrieval starts at the grasp). ``slip_tolerance`` (m): a grasp holds when the object ends within
    this of where it was in the hand when the fingers closed (and followed the hand at least
    ``success_fraction`` of the retrieval); ``inf``: only the second test (the 0.x datasets').
    """

    pregrasp: float = 0.03  # the finger tips start this far back from the grasp point along the approach axis
    depth: float = 0.02  # the pads' centre goes this far beyond the grasp point (a surface point)
    approach_steps: int = 60
    close_steps: int = 60
    grip_force: float = 20.0
    retrieve: PullConfig = PullConfig()
    success_fraction: float = 0.75  # the object must follow the gripper this fraction of the retrieval
    hand: HandConfig = HANDS[3]  # GraspConfig() is gripper 3 (GRASPS); the default one is GRASPS[GRIPPER]
    lift: float = 0.0
    lift_steps: int = 120
    slip_tolerance: float = 0.02
    # the wrist held at the grasp pose this long before the fingers close: its drives lag the 60-step
    # approach by about 8 mm, so without the dwell the pads of a thin slab (a 1 cm tablet) closed above it
    dwell_steps: int = 60
    # pile candidates: the pads stop above the other objects' observed points between them, which the
    # closing fingers would pinch (grasp_candidates.fit_depth); False in grippers 1 and 2
    fit_depth: bool = True
    # pile candidates of an object whose top face is tilted (a leaning tablet or book): the grasp along
    # the face's normal comes first and is centred on the object's observed points, not on its upper
    # edge (a top-down grasp meets a tilted slab's two edges centimetres apart in height); False in 1 and 2
    normal_first: bool = True
    # a guarded approach (N): through the approach and the dwell, the wrist stops where contacts with
    # anything but the grasped object push the hand back along its approach harder than this (a finger
    # landing on a neighbour hidden under the object's edge, or on the table; a finger that meets the
    # object itself goes on, as a round one's side is where it closes), and backs off
    # ``guard_backoff`` m; None: the wrist goes to the grasp pose whatever it meets (grippers 1-3: in
    # sundries piles a finger pressed a bottle under a tilted box with 60-120 N while the other pad
    # squeezed the box, which then slid out). The trace records the step where the guard stopped it.
    guard_force: float | None = None
    guard_backoff: float = 0.003
    # a finger landing on the grasped object itself (N): where the object pushes the hand back along
    # its approach harder than this before the pads reach the grasp, a finger is on its top (its far
    # side was hidden, so the observed extent was short and off centre): the wrist backs off
    # ``widen_backoff`` m, that finger moves ``widen`` m further out (the other stays; at most the
    # stroke) and the approach goes on, once; None: off
    widen_force: float | None = None
    widen: float = 0.05
    widen_backoff: float = 0.03
    widen_steps: int = 30
    # pile candidates: how far (m) the hand's swept boxes must stay from other objects' observed points
    # to count as clear of the cloud (grasp_candidates.points_in_hand), and the turns (deg) of the top
    # grasp's opening axis tried after the analytic planner's two (grasp_candidates.YAWS)
    clearance_margin: float = 0.005
    yaws: tuple[float, ...] = (30.0, -30.0, 60.0, -60.0)
    # fit_depth's reach (grasp_candidates.fit_depth): the pads' gap alone, not the fingers beside it;
    # and the least grip (m) its back-off may leave on the object (0: any)
    fit_inner: bool = False
    min_grip: float = 0.0
    # with ``min_grip``: the grip asked of an object narrower across the pads than twice it is at most
    # this share of that width (a pen 1 cm across is held at its middle with 5 mm of grip; seen from
    # above, only its upper half is observed, so 1 cm of grip dropped every pen lying on another
    # object); 0: ``min_grip`` for every object
    min_grip_share: float = 0.0
    # pile candidates: the centred ones moved along the object's horizontal major axis by these shares
    # of its observed length (grasp_candidates.pile_grasps), tried after every centred one, so that a
    # leaf whose middle is crowded is grasped where its neighbours leave room; () off
    offcentre: tuple[float, ...] = ()


# the grasp execution of each gripper version (GenConfig.gripper; datasets record theirs)
GRASPS = {1: GraspConfig(depth=0.03, hand=HANDS[1], slip_tolerance=float("inf"), dwell_steps=0, fit_depth=False, normal_first=False),
          2: GraspConfig(hand=HANDS[2], dwell_steps=0, fit_depth=False, normal_first=False), 3: GraspConfig(),
          4: GraspConfig(guard_force=5.0)}
HANDS[4] = HANDS[3]  # gripper 4 is gripper 3's hand with the guarded approach
# gripper 5: the compact palm; pile candidates with a 2 mm clearance in the cloud check (the raycast
# cloud has no depth noise), the top grasp turned in steps of 15 deg, fit_depth between the pads alone
# and 1 cm of grip kept; a finger landing on the object's top moved out (DESIGN.md; README.md, "Gripper")
GRASPS[5] = GraspConfig(hand=HANDS[5], clearance_margin=0.002, yaws=(15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0, 75.0, -75.0, 90.0),
                        fit_inner=True, min_grip=0.01, widen_force=15.0)
# gripper 6: gripper 5 with the grip asked of thin objects at most half their width across the pads,
# and the centred candidates moved 20% and 35% of the object's length either way along its major
# axis after them (README.md, "Gripper")
GRASPS[6] = dataclasses.replace(GRASPS[5], min_grip_share=0.5, offcentre=(0.2, -0.2, 0.35, -0.35))


class Gripper:
    """The articulation plus helpers to command the wrist pose and the opening."""

    def __init__(self, sim: Sim, hand: HandConfig = HAND):
        self.hand = hand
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
        parent.add_box_collision(half_size=(PALM_HALF_DEPTH, hand.palm_half_width, PALM_HALF_THICKNESS), material=mat, density=500)
        for name, q, side in (("finger_l", _X_TO_Y, 1), ("finger_r", _X_TO_NEG_Y, -1)):
            f = b.create_link_builder(parent)
            f.set_name(name)
            f.add_box_collision(pose=sapien.Pose(p=[0, side * FINGER_HALF[1], 0]), half_size=FINGER_HALF, material=mat, density=500)
            f.set_joint_properties("prismatic", [[0.0, hand.max_opening / 2]], sapien.Pose(p=[0, 0, FINGER_OFFSET], q=q),
                                   sapien.Pose(q=q))
        self.art = b.build(fix_root_link=True)
        self.palm = next(link for link in self.art.links if link.name == PALM_LINK)
        if hand.solver_iterations:
            self.art.set_solver_position_iterations(hand.solver_iterations)
        for link in self.art.links:
            link.set_disable_gravity(True)
        self.joints = self.art.active_joints
        for j in self.joints[:3]:
            j.set_drive_property(stiffness=2e4, damping=2e3, force_limit=500)
        for j in self.joints[3:6]:
            j.set_drive_property(stiffness=2e3, damping=2e2, force_limit=200)
        for j in self.joints[6:]:
            j.set_drive_property(stiffness=hand.finger_stiffness, damping=1e2, force_limit=20)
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
        """Drive both fingers towards the hand's close target with at most ``force`` N each."""
        for j in self.joints[6:]:
            j.set_drive_property(stiffness=self.hand.finger_stiffness, damping=1e2, force_limit=force)
            j.set_drive_target(self.hand.close_target)

    def palm_pose(self) -> sapien.Pose:
        return self.palm.entity_pose

    def boxes(self) -> list[dict]:
        """The hand's collision boxes now, in the world frame: ``{"link", "center", "quaternion"
        (wxyz), "half_size"}`` for the palm and each finger (what a recording draws)."""
        out = []
        for link in self.art.links:
            for shape in link.collision_shapes:
                pose = link.entity_pose * shape.local_pose
                out.append({"link": link.name, "center": [float(x) for x in pose.p], "quaternion": [float(x) for x in pose.q],
                            "half_size": [float(x) for x in shape.half_size]})
        return out

    def pad_contacts(self, entity_name: str) -> list[list[float]]:
        """World points where the fingers touch the entity named ``entity_name`` now."""
        pts = []
        for c in self.sim.scene.get_contacts():
            names = {x.entity.name for x in c.bodies}
            if entity_name in names and names & self.FINGER_LINKS:
                pts += [[float(x) for x in p.position] for p in c.points if p.separation < 1e-3]
        return pts

    def pushback(self, approach: np.ndarray, ignore: str = "", only: str | None = None) -> float:
        """The force (N) with which contacts push the hand back against ``approach`` now, summed
        over its links' contacts with everything else (the table included) but the entity named
        ``ignore`` (the object being grasped), or with the entity named ``only`` alone."""
        out = 0.0
        for c in self.sim.scene.get_contacts():
            names = [x.entity.name for x in c.bodies]
            ours = [n in self.LINK_NAMES for n in names]
            if ours[0] == ours[1] or not c.points or ignore in names or (only is not None and only not in names):
                continue
            sign = 1.0 if ours[0] else -1.0  # a contact point's impulse acts on its first body
            out += sign * float(np.dot(sum(np.asarray(p.impulse, float) for p in c.points), -approach))
        return out / self.sim.scene.timestep

    def finger_side(self, entity_name: str, across: np.ndarray) -> float:
        """+1 or -1: the side along ``across`` of the finger that touches the entity named
        ``entity_name`` hardest now (+1 where neither does)."""
        best, side = 0.0, 1.0
        palm = np.asarray(self.palm_pose().p, float)
        for c in self.sim.scene.get_contacts():
            links = [x for x in c.bodies if x.entity.name in self.FINGER_LINKS]
            if not links or entity_name not in [x.entity.name for x in c.bodies] or not c.points:
                continue
            force = float(sum(np.linalg.norm(p.impulse) for p in c.points))
            if force > best:
                best = force
                side = 1.0 if np.dot(np.asarray(links[0].entity.pose.p, float) - palm, across) >= 0 else -1.0
        return side

    def opening(self) -> float:
        return float(self.art.qpos[6] + self.art.qpos[7])

    def remove(self) -> None:
        """Take the gripper out of the scene (after a grasp in a live episode)."""
        self.sim.scene.remove_articulation(self.art)

    FINGER_LINKS = frozenset(["finger_l", "finger_r"])
    LINK_NAMES = frozenset(["root", *(name for name, _, _ in _WRIST_CHAIN), *FINGER_LINKS])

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
    slip: float = 0.0  # m the object moved in the hand from closing to the end
    trace: dict | None = None  # the hand's boxes per phase, the palm's path, the pad contacts (Gripper.boxes)


def clear_of_table(pads: np.ndarray, rot: np.ndarray, opening: float, clearance: float | None) -> float:
    """How far (m) the pads must back off along the approach so that no finger ends closer than
    ``clearance`` to the table top (0 when they are clear, or the approach does not go down)."""
    approach_z = rot[2, 2]
    if clearance is None or approach_z >= 0:
        return 0.0
    reach = abs(rot[2, 0]) * FINGER_HALF[0] + abs(rot[2, 1]) * FINGER_HALF[1] + abs(approach_z) * FINGER_HALF[2]
    lowest = min(pads[2] + side * rot[2, 1] * (opening / 2 + FINGER_HALF[1]) for side in (1, -1)) - reach
    return max(0.0, (clearance - lowest) / -approach_z)


def grasp_pads(point: np.ndarray, rot: np.ndarray, opening: float, cfg: GraspConfig) -> tuple[np.ndarray, float]:
    """Where the pads' centre ends: ``cfg.depth`` beyond ``point`` along the approach, backed off
    by the returned distance (m) where the fingers would reach the table."""
    pads = np.asarray(point, float) + rot[:, 2] * cfg.depth
    back = clear_of_table(pads, rot, opening, cfg.hand.table_clearance)
    return (pads - rot[:, 2] * back if back > 0 else pads), back


def approach_path(point: np.ndarray, rot: np.ndarray, opening: float, cfg: GraspConfig) -> tuple[np.ndarray, np.ndarray]:
    """Wrist joint values of the pre-grasp pose and of the grasp (:func:`grasp_pads`)."""
    point = np.asarray(point, float)
    approach = rot[:, 2]
    pads, back = grasp_pads(point, rot, opening, cfg)
    start_at = point - approach * (cfg.pregrasp + FINGER_HALF[2])
    if back > 0:
        start_at = start_at - approach * back
    return Gripper.wrist_q(start_at, rot), Gripper.wrist_q(pads, rot)


def _move(step, g: Gripper, q: np.ndarray, offset: np.ndarray, steps: int) -> np.ndarray:
    """Drive the wrist from joint values ``q`` by ``offset`` (m) in ``steps`` even physics steps
    (``step()`` takes one); the end values."""
    for s in range(1, steps + 1):
        target = q.copy()
        target[:3] += offset * s / steps
        for j, t in zip(g.joints[:6], target):
            j.set_drive_target(float(t))
        step()
    end = q.copy()
    end[:3] += offset
    return end


def execute_grasp(sim: Sim, obj: int, point: np.ndarray, rot: np.ndarray, direction: np.ndarray,
                  cfg: GraspConfig = GRASPS[GRIPPER], opening: float = MAX_OPENING) -> GraspOutcome:
    """Run one grasp in a live scene: a gripper is added at the pre-grasp pose, approaches along
    rot's z axis to ``point``, closes, lifts ``cfg.lift`` and retrieves along ``direction``, then holds.

    The gripper (and the object, whatever happened) stay in ``sim``; the caller measures and then
    removes them (:meth:`Gripper.remove`, :meth:`Sim.remove`)."""
    opening = float(min(cfg.hand.max_opening, opening))
    g = Gripper(sim, cfg.hand)
    trace = {"phases": [], "path": []}  # the hand's boxes at each phase and the palm's path (recordings)

    def snapshot(phase: str) -> None:
        trace["phases"].append({"phase": phase, "boxes": g.boxes()})

    taken = 0  # physics steps since the approach began

    def step(n: int = 1) -> None:
        nonlocal taken
        for _ in range(n):
            sim.step_awake()
            if taken % TRACE_EVERY == 0:
                trace["path"].append([float(x) for x in g.palm_pose().p])
            taken += 1

    start, goal = approach_path(point, rot, opening, cfg)
    g.set_wrist(start, opening, teleport=True)
    sim.step_awake(2)
    snapshot("pre-grasp")
    if g.touching():
        return GraspOutcome(False, 0.0, opening, "pre-grasp pose in collision", g, trace=trace)
    approach = np.asarray(rot, float)[:, 2]
    target, guarded = sim.entities[obj].name, False

    def guard() -> bool:  # the guarded approach: stop where something pushes the hand back
        nonlocal goal, guarded
        if cfg.guard_force is None or guarded or g.pushback(approach, target) <= cfg.guard_force:
            return False
        guarded = True
        goal = np.asarray(g.art.qpos[:6], float).copy()
        goal[:3] -= approach * cfg.guard_backoff
        g.set_wrist(goal, opening)
        trace["guarded_at"] = taken
        return True

    def widen(s: int) -> bool:  # a finger on the object's top: back off, move that finger out, go on (once)
        nonlocal opening, start, goal
        if cfg.widen_force is None or "widened_at" in trace or g.pushback(approach, only=target) <= cfg.widen_force:
            return False
        across = np.asarray(rot, float)[:, 1]
        side = g.finger_side(target, across)
        new_opening = float(min(cfg.hand.max_opening, opening + cfg.widen))
        shift = np.r_[across * side * (new_opening - opening) / 2, np.zeros(3)]
        start, goal, opening = start + shift, goal + shift, new_opening
        g.set_wrist(start + (goal - start) * s / cfg.approach_steps - np.r_[approach * cfg.widen_backoff, np.zeros(3)], opening)
        step(cfg.widen_steps)
        trace["widened_at"] = taken
        return True

    for s in range(1, cfg.approach_steps + 1):
        g.set_wrist(start + (goal - start) * s / cfg.approach_steps, opening)
        step()
        if guard():
            break
        widen(s)
    for _ in range(cfg.dwell_steps):
        step()
        guard()
    g.close(cfg.grip_force)
    step(cfg.close_steps)
    held = g.opening()
    snapshot("closed")
    trace["pads"] = g.pad_contacts(sim.entities[obj].name)
    in_hand = g.palm_pose().inv() * sim.bodies[obj].entity_pose
    q = goal.copy()
    if cfg.lift > 0:
        q = _move(step, g, q, np.array([0.0, 0.0, cfg.lift]), cfg.lift_steps)
    obj_start = sim.poses()[obj, :3].copy()
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    r = cfg.retrieve
    _move(step, g, q, d * r.distance, r.steps)
    step(r.hold)
    snapshot("end")
    lifted = float(np.dot(sim.poses()[obj, :3] - obj_start, d))
    slip = float(np.linalg.norm((g.palm_pose().inv() * sim.bodies[obj].entity_pose).p - in_hand.p))
    if held <= 0.002:
        reason = "fingers closed on nothing"
    elif lifted < cfg.success_fraction * r.distance:
        reason = f"object slipped (followed {lifted * 100:.1f} cm)"
    elif slip > cfg.slip_tolerance:
        reason = f"object slipped in the hand ({slip * 100:.1f} cm)"
    else:
        reason = "held"
    return GraspOutcome(reason == "held", lifted, held, reason, g, slip, trace)


def pregrasp_in_collision(geoms: list[ObjectGeometry], poses: np.ndarray, present: np.ndarray | None, point: np.ndarray,
                          rot: np.ndarray, cfg: GraspConfig = GRASPS[GRIPPER], opening: float = MAX_OPENING,
                          trace: dict | None = None) -> bool:
    """Would the gripper at the pre-grasp pose touch anything? Checked in a scene rebuilt from
    ``poses``, so a live episode is not pushed around by a gripper placed inside its objects.
    ``trace``: when given, receives the hand's boxes at the pre-grasp pose (as :func:`execute_grasp`'s)."""
    sim = Sim.from_poses(geoms, poses, present, cfg.retrieve.physics)
    g = Gripper(sim, cfg.hand)
    opening = float(min(cfg.hand.max_opening, opening))
    start, _ = approach_path(point, rot, opening, cfg)
    g.set_wrist(start, opening, teleport=True)
    sim.step_awake(2)
    if trace is not None:
        trace.update(phases=[{"phase": "pre-grasp", "boxes": g.boxes()}], path=[], pads=[])
    return bool(g.touching())


def grasp_rollout(geoms: list[ObjectGeometry], poses: np.ndarray, obj: int, point: np.ndarray, rot: np.ndarray,
                  direction: np.ndarray = np.array([0.0, 0.0, 1.0]), cfg: GraspConfig = GRASPS[GRIPPER],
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


__all__ = ["GRASPS", "GRIPPER", "HAND", "HANDS", "GraspConfig", "GraspOutcome", "GraspResult", "Gripper", "HandConfig", "approach_path", "clear_of_table",
           "grasp_pads",
           "execute_grasp", "grasp_rollout", "pregrasp_in_collision"]
