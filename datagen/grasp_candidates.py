"""Where to grasp an object, from its observed points: the candidates of the grasps datasets and the
analytic planner of the gripper testbed and of ``gripper`` episodes.

Every candidate is (point, rotation) in the convention of :mod:`clutterbench.datagen.gripper`: the
rotation's z axis is the approach, its y axis the opening between the pads.

- :func:`sample_grasps`: the grasps datasets' candidates (gripper 1), spread over the object's
  upper middle with random tilts and yaws, so that labels hold both likely and unlikely grasps;
- :func:`analytic_grasps`: the analytic planner (gripper 2): a top-down grasp across the narrowest
  horizontal axis at the middle of the object seen from above, and a side grasp for standing objects;
- :func:`pile_grasps`: the grasps datasets' candidates of gripper 2 in a pile and the episodes'
  analytic planner: the planner's, the other axis, turned and tilted top grasps, a tilted top
  face's normal, checked against the observed cloud (:func:`hand_boxes`), clear ones first.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .gripper import (FINGER_HALF, FINGER_OFFSET, GRASPS, GRIPPER, HAND, MAX_OPENING, PALM_HALF_DEPTH, PALM_HALF_THICKNESS, GraspConfig,
                      HandConfig, grasp_pads)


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


def frame_with_opening(approach: np.ndarray, opening: np.ndarray) -> np.ndarray:
    """Rotation (3,3) with z = ``approach`` and y (the opening axis) as close to ``opening`` as
    orthogonality allows."""
    z = np.asarray(approach, float) / np.linalg.norm(approach)
    y = np.asarray(opening, float) - np.dot(opening, z) * z
    if np.linalg.norm(y) < 1e-6:
        return grasp_frame(z, 0.0)
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], axis=1)


def pre_opening(points: np.ndarray, rot: np.ndarray, margin: float = 0.03, max_opening: float = MAX_OPENING) -> float:
    """Finger opening for the approach: the object's observed extent along the opening axis plus
    ``margin``, at most ``max_opening`` (opening wide sweeps the neighbours)."""
    return float(min(max_opening, np.ptp(np.asarray(points) @ rot[:, 1]) + margin))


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


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One planned grasp: ``kind`` ("top" or "side"), the surface point, the rotation, the opening (m)
    and the object's observed extent across the pads (m)."""

    kind: str
    point: np.ndarray
    rotation: np.ndarray
    opening: float
    width: float


SIDE_MIN_HEIGHT = 0.06  # m: objects at least this tall also get a side grasp
SIDE_DEPTH = 0.02  # m the pads go in from the near side; the palm stays clear of the object
SIDE_MAX_LENGTH = 2 * (SIDE_DEPTH + 0.02)  # m: longer objects are held too far from their middle from the side


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The observed object seen from above: the middle of its extent and its (minor, major)
    horizontal axes as 3-vectors, with the extents (m) along each."""
    xy = np.asarray(points, float)[:, :2]
    c = xy.mean(0)
    _, vecs = np.linalg.eigh((xy - c).T @ (xy - c) if len(xy) > 2 else np.eye(2))
    axes, extents = [], []
    middle = c.copy()
    for v in (vecs[:, 0], vecs[:, 1]):  # eigh sorts ascending: the narrowest spread first
        a = (xy - c) @ v
        middle = middle + v * (a.max() + a.min()) / 2
        axes.append(np.array([v[0], v[1], 0.0]))
        extents.append(float(np.ptp(a)))
    return np.array([*middle, 0.0]), axes[0], axes[1], np.array(extents)


def _middle_slice(pts: np.ndarray, middle: np.ndarray, across: np.ndarray, along: np.ndarray, length: float):
    """The points within 1 cm (or a tenth of ``length``) of the middle along ``along``, and their
    width (m) and middle along ``across``."""
    near = pts[np.abs((pts[:, :2] - middle[:2]) @ along[:2]) <= max(0.01, length / 10)]
    near = near if len(near) >= 3 else pts
    a = (near[:, :2] - middle[:2]) @ across[:2]
    return near, float(np.ptp(a)), middle + across * (a.max() + a.min()) / 2


def analytic_grasps(points: np.ndarray, hand: HandConfig = HAND, margin: float = 0.03) -> list[Candidate]:
    """The analytic planner's grasps of one object whose observed points are ``points`` (N,3), in
    the order it prefers them; only grasps whose width across the pads plus ``margin`` fits the hand.

    The pads close across one horizontal principal axis, through the middle slice of the object
    along the other (the points within 1 cm of its middle, or a tenth of its length): of the two
    axes, the one whose slice is narrower. So a curved object (a banana) is grasped where its body
    is, and a mug across its body beside the handle, even where a one-sided view makes the handle's
    axis look the narrower.

    - ``top``: straight down onto the slice's top (the hand's ``table_clearance`` keeps the finger
      tips off the table on flat objects);
    - ``side``: for standing objects (at least :data:`SIDE_MIN_HEIGHT` tall, taller than they are
      long, and at most :data:`SIDE_MAX_LENGTH` long, so that the pads reach near the middle),
      horizontally at half the height from the side whose observed surface is nearer the middle
      (away from a handle). Heights are the object's own: from its lowest observed point to its top.
    """
    pts = np.asarray(points, float)
    middle, minor, major, extents = principal_axes(pts)
    options = [(_middle_slice(pts, middle, minor, major, extents[1]), minor, major),
               (_middle_slice(pts, middle, major, minor, extents[0]), major, minor)]
    (mid, width, centre), across, along = min(options, key=lambda o: o[0][1])
    if width + margin > hand.max_opening:
        return []
    opening = float(min(hand.max_opening, width + margin))
    top = float(mid[:, 2].max())
    out = [Candidate("top", np.array([centre[0], centre[1], top]), frame_with_opening(np.array([0.0, 0.0, -1.0]), across),
                     opening, width)]
    # the object's own observed height (its top over its lowest observed point): on the table the
    # same as its top's height, but a flat object lying on top of a pile is not a standing one
    low, height = float(pts[:, 2].min()), float(pts[:, 2].max() - pts[:, 2].min())
    if height >= max(SIDE_MIN_HEIGHT, extents[1]) and extents[1] <= SIDE_MAX_LENGTH:
        reach = (pts[:, :2] - centre[:2]) @ along[:2]
        toward = 1.0 if reach.max() <= -reach.min() else -1.0  # the nearer side
        approach = -toward * along
        z = max(low + height / 2, FINGER_HALF[0] + (hand.table_clearance or 0.0) + 0.002)
        point = np.array([centre[0], centre[1], z]) - approach * float(np.max(reach * toward))
        out.append(Candidate("side", point, frame_with_opening(approach, across), opening, width))
    return out


def hand_boxes(point: np.ndarray, rot: np.ndarray, opening: float, cfg: GraspConfig = GRASPS[GRIPPER]) -> list[tuple]:
    """The volume the hand sweeps from the pre-grasp pose to the grasp (as
    :func:`~clutterbench.datagen.gripper.approach_path` moves it): ``(centre, rotation, half sizes)``
    of the palm and of each open finger, each box stretched back along the approach over its travel."""
    approach, across = rot[:, 2], rot[:, 1]
    pads, _ = grasp_pads(point, rot, opening, cfg)
    stretch = (cfg.depth + cfg.pregrasp + FINGER_HALF[2]) / 2  # half the travel from the pre-grasp pose
    fingers = [pads + across * side * (opening / 2 + FINGER_HALF[1]) for side in (1, -1)]
    palm = pads - approach * FINGER_OFFSET
    halves = [FINGER_HALF, FINGER_HALF, (PALM_HALF_DEPTH, cfg.hand.palm_half_width, PALM_HALF_THICKNESS)]
    return [(c - approach * stretch, rot, np.array([h[0], h[1], h[2] + stretch])) for c, h in zip([*fingers, palm], halves)]


def points_in_hand(points: np.ndarray, boxes: list[tuple], margin: float = 0.005) -> int:
    """How many of ``points`` lie inside any of the hand's boxes grown by ``margin`` m."""
    pts = np.asarray(points, float).reshape(-1, 3)
    inside = np.zeros(len(pts), bool)
    for centre, rot, half in boxes:
        local = (pts - centre) @ rot
        inside |= np.all(np.abs(local) <= half + margin, axis=1)
    return int(inside.sum())


ELONGATED = 2.5  # a top variant whose width across the pads exceeds this many times the narrowest is dropped (pads at a pen's ends)
MIN_BETWEEN = 3  # observed points of the object a candidate's closing pads must have between them


def points_between_pads(own: np.ndarray, c: "Candidate", cfg: GraspConfig = GRASPS[GRIPPER]) -> int:
    """How many of the object's observed points lie between the pads where they close (at
    :func:`~clutterbench.datagen.gripper.grasp_pads`, after the table clearance): none means the
    fingers would close on nothing, e.g. a tilted grasp of a pen lifted clear of the table."""
    pads, _ = grasp_pads(c.point, c.rotation, c.opening, cfg)
    return points_in_hand(own, [(pads, c.rotation, np.array([FINGER_HALF[0], c.opening / 2, FINGER_HALF[2]]))], margin=0.0)


PINCH_CLEARANCE = 0.003  # m: the finger tips stop this far short of another object's point between the pads


def fit_depth(c: "Candidate", others: np.ndarray, cfg: GraspConfig = GRASPS[GRIPPER],
              own: np.ndarray | None = None) -> "Candidate | None":
    """The candidate moved back along its approach so that the closing pads end above the observed
    points of other objects that lie between them (the tips :data:`PINCH_CLEARANCE` short of the
    shallowest), or unchanged when none does. Without it the pads, 5 cm long and centred
    ``cfg.depth`` beyond the grasp point, reach past a thin object's underside and pinch the rim of
    what it lies on (a box on a wider box came up together with it).

    "Between" is the pads' closing gap and the fingers' own width beside it, or with
    ``cfg.fit_inner`` the gap alone (a neighbour under a finger is the cloud check's to find: lifting
    the hand over it left the pads closing on the object's top centimetre). With ``cfg.min_grip``
    and the object's observed points ``own``, a candidate whose tips end less than that far (m) beyond
    the object's shallowest point between the pads is dropped (None); with ``cfg.min_grip_share`` the
    grip asked is at most that share of the object's width across the pads (``c.width``)."""
    pads, _ = grasp_pads(c.point, c.rotation, c.opening, cfg)
    local = (np.asarray(others, float).reshape(-1, 3) - pads) @ c.rotation
    reach = c.opening / 2 + (0.0 if cfg.fit_inner else 2 * FINGER_HALF[1])
    between = ((np.abs(local[:, 0]) <= FINGER_HALF[0]) & (np.abs(local[:, 1]) <= reach) & (np.abs(local[:, 2]) <= FINGER_HALF[2]))
    if not between.any():
        return c
    back = FINGER_HALF[2] + PINCH_CLEARANCE - float(local[between, 2].min())
    if cfg.min_grip > 0 and own is not None and back > 0:
        mine = (np.asarray(own, float).reshape(-1, 3) - pads) @ c.rotation
        gap = (np.abs(mine[:, 0]) <= FINGER_HALF[0]) & (np.abs(mine[:, 1]) <= c.opening / 2)
        need = min(cfg.min_grip, cfg.min_grip_share * c.width) if cfg.min_grip_share > 0 else cfg.min_grip
        if not gap.any() or FINGER_HALF[2] - back - float(mine[gap, 2].min()) < need:
            return None
    return dataclasses.replace(c, point=c.point - c.rotation[:, 2] * back)


YAWS = GraspConfig.yaws  # deg: the top grasp's opening axis turned, for a clear way between neighbours (grippers 1-4)
TILT = 20.0  # deg: the top grasp tilted away from each horizontal axis


def _variants(own: np.ndarray, hand: HandConfig, margin: float, normal_first: bool = False,
              yaws: tuple[float, ...] = YAWS) -> list[Candidate]:
    """The pile's candidates of one object, in preference order: the analytic planner's, the top
    grasp across the other axis, the top grasp with its opening turned (``yaws``, deg) and tilted
    (:data:`TILT`), and along the normal of a top face tilted more than 15 deg (a leaning book) at
    the centre of the top face's points; with ``normal_first`` the normal grasps come first, at the
    centre of all the object's observed points: closing along the face's level line (both pads at
    one height, ``normal-level``), then across the object's horizontal minor axis."""
    cands = analytic_grasps(own, hand, margin)
    middle, minor, major, extents = principal_axes(own)
    down = np.array([0.0, 0.0, -1.0])

    top = next((c for c in cands if c.kind == "top"), None)
    narrowest = top.width if top is not None else float(extents[0])

    def add(kind: str, point: np.ndarray, rot: np.ndarray) -> None:
        width = float(np.ptp(own @ rot[:, 1]))
        if width + margin <= hand.max_opening and width <= ELONGATED * max(narrowest, 0.02):
            cands.append(Candidate(kind, point, rot, float(width + margin), width))

    centre = top.point if top is not None else np.array([middle[0], middle[1], float(own[:, 2].max())])
    base = top.rotation[:, 1] if top is not None else minor
    other = major if abs(base @ major) < abs(base @ minor) else minor
    add("top-across", centre, frame_with_opening(down, other))
    for yaw in yaws:
        c, s_ = np.cos(np.radians(yaw)), np.sin(np.radians(yaw))
        add("top-yaw", centre, frame_with_opening(down, np.array([c * base[0] - s_ * base[1], s_ * base[0] + c * base[1], 0.0])))
    for axis in (base, -base, np.cross([0.0, 0.0, 1.0], base), -np.cross([0.0, 0.0, 1.0], base)):
        t = np.radians(TILT)
        add("top-tilt", centre, frame_with_opening(np.cos(t) * down + np.sin(t) * axis, base))
    top_z = float(own[:, 2].max())
    upper = own[own[:, 2] >= top_z - 0.02]
    if len(upper) >= 10:
        c0 = upper.mean(0)
        _, _, vt = np.linalg.svd(upper - c0, full_matrices=False)
        normal = vt[2] if vt[2][2] > 0 else -vt[2]
        if np.degrees(np.arccos(np.clip(normal[2], -1, 1))) > 15.0:
            if normal_first:  # first: closing along the face's level line, both pads at one height
                n0 = len(cands)
                level = np.cross(normal, [0.0, 0.0, 1.0])
                add("normal-level", own.mean(0), frame_with_opening(-normal, level / np.linalg.norm(level)))
                add("normal", own.mean(0), frame_with_opening(-normal, minor))
                cands = cands[n0:] + cands[:n0]
            else:
                add("normal", c0, frame_with_opening(-normal, minor))
    return cands


def offcentre(variants: list[Candidate], own: np.ndarray, shares: tuple[float, ...]) -> list[Candidate]:
    """``variants`` moved along the object's horizontal major axis by each of ``shares`` of its
    observed length along it, share by share (the opening and the width across the pads kept); side
    grasps stay as they are (a standing object's side grasp approaches along that axis)."""
    _, _, major, _ = principal_axes(own)
    length = float(np.ptp(np.asarray(own, float) @ major))
    return [dataclasses.replace(v, point=v.point + major * share * length) for share in shares for v in variants if v.kind != "side"]


def pile_grasps(points: np.ndarray, labels: np.ndarray, obj: int, count: int, cfg: GraspConfig = GRASPS[GRIPPER],
                margin: float = 0.03) -> list[tuple[Candidate, int]]:
    """Up to ``count`` grasps of object ``obj`` in an observed pile, each with the number of observed
    points of the other objects that the hand's swept volume would hit (:func:`hand_boxes`; 0: clear
    of the cloud).

    The candidates (:func:`_variants`) that are clear come first, in preference order; when none is
    clear, the one that would hit the fewest points alone (the record of a grasp the pile leaves no
    room for). A candidate whose pads would close with fewer than :data:`MIN_BETWEEN` of the
    object's observed points between them is dropped, and so is a turned or crossed top grasp more
    than :data:`ELONGATED` times as wide across the pads as the narrowest (a pen held by its ends).
    With ``cfg.fit_depth`` the pads stop above other objects' points between them (:func:`fit_depth`;
    with ``cfg.min_grip``, gripper 5's, a candidate left with less grip than that is dropped). With
    ``cfg.offcentre`` (gripper 6) the centred candidates moved along the object's major axis
    (:func:`offcentre`) follow them. Each opening is the object's observed extent across the pads + ``margin``; an object
    wider than the hand across every candidate's axis gets none.
    """
    pts = np.asarray(points, float)
    own, others = pts[labels == obj], pts[labels != obj]
    if len(own) < 3:
        return []
    variants = _variants(own, cfg.hand, margin, cfg.normal_first, cfg.yaws)
    if cfg.offcentre:
        variants += offcentre(variants, own, cfg.offcentre)
    if cfg.fit_depth:
        variants = [f for c in variants if (f := fit_depth(c, others, cfg, own)) is not None]
    scored = [(c, points_in_hand(others, hand_boxes(c.point, c.rotation, c.opening, cfg), cfg.clearance_margin)) for c in variants
              if points_between_pads(own, c, cfg) >= MIN_BETWEEN]
    clear = [x for x in scored if x[1] == 0]
    if clear:
        return clear[:count]
    return sorted(scored, key=lambda x: x[1])[:1]


__all__ = ["Candidate", "analytic_grasps", "fit_depth", "frame_with_opening", "grasp_frame", "hand_boxes", "offcentre", "pile_grasps", "points_between_pads", "points_in_hand",
           "pre_opening", "principal_axes", "sample_grasps"]
