"""Grasp planners for ``gripper`` execution: given the observation and the object a method chose,
where to grasp it. Every method is executed with the same planner, so the comparison is between
the methods' choices of object and direction, not between grippers.

- :class:`AffordanceGrasp`: the manipulation affordance predictor (``affordance`` zoo model): its
  scorer ranks the pile candidates and takes the best (where there are none, the paper's rule: the
  target point with the highest M1 - max M2, then the best-scored of ``k`` cVAE grasp poses);
- :class:`TopGrasp`: the analytic planner (top-down at the middle of the object seen from above,
  closing across its narrower middle slice), turned or tilted where the observed neighbours leave
  no room, used when no affordance model is given.

``attempt`` counts the failed grasps of the same object earlier in the episode: a failed grasp can
leave the pile as it was, so the same choice would fail again; each retry takes the planner's next
candidate instead (cycling when they run out).
"""

from __future__ import annotations

import numpy as np

from ..datagen.grasp_candidates import analytic_grasps, frame_with_opening, pile_grasps, pre_opening, principal_axes
from ..datagen.gripper import GRASPS, GRIPPER, GraspConfig
from ..datagen.observe import Observation


RANK_CANDIDATES = 8  # pile candidates the affordance planner scores per grasp


class TopGrasp:
    """The analytic planner in a pile: the first of :func:`~clutterbench.datagen.grasp_candidates.pile_grasps`
    (the planner's top-down grasp when the observed cloud leaves room for the hand, else the first
    turned, tilted or other-axis grasp that it does); where none does, the planner's own first
    choice (:func:`~clutterbench.datagen.grasp_candidates.analytic_grasps`)."""

    name = "top"

    def __init__(self, grasp: GraspConfig = GRASPS[GRIPPER]):
        self.grasp = grasp

    def plan(self, obs: Observation, obj: int, seed: int, attempt: int = 0) -> dict:
        pts = obs.object_points(obj).astype(np.float64)
        if len(pts) < 3:
            raise ValueError(f"object {obj} has {len(pts)} observed points; a grasp needs at least 3")
        grasps = pile_grasps(obs.points, obs.labels, obj, attempt + 1, self.grasp)
        if not grasps or grasps[0][1] > 0:  # no room in the cloud: the planner's own choices
            grasps = [(g, None) for g in analytic_grasps(pts, self.grasp.hand)]
        if grasps:
            g = grasps[attempt % len(grasps)][0]
            return {"point": g.point, "rotation": g.rotation, "opening": g.opening, "planner": self.name}
        # wider than the hand across every axis: the widest top-down grasp, which will not close on it
        middle, minor, _, _ = principal_axes(pts)
        rot = frame_with_opening(np.array([0.0, 0.0, -1.0]), minor)
        return {"point": np.array([middle[0], middle[1], pts[:, 2].max()]), "rotation": rot, "opening": self.grasp.hand.max_opening,
                "planner": self.name}


class AffordanceGrasp:
    """The affordance predictor as a planner. By default (``rank``) it scores the pile candidates the
    grasps datasets are made of (:func:`~clutterbench.datagen.grasp_candidates.pile_grasps`, up to
    :data:`RANK_CANDIDATES`, with room in the cloud first) with its scorer, P(safe success), and takes
    the best: the choice its training measures (``pick_safe`` against the first candidate's
    ``first_safe``). Where the pile offers no candidate, or with ``rank=False``, the paper's rule: the
    target point of highest M1 - max M2, then the best-scored of ``k`` cVAE rotations."""

    name = "affordance"

    def __init__(self, model, k: int = 32, grasp: GraspConfig = GRASPS[GRIPPER], rank: bool = True):
        self.model, self.k, self.grasp, self.rank = model, int(k), grasp, bool(rank)

    def plan(self, obs: Observation, obj: int, seed: int, attempt: int = 0) -> dict:
        import torch

        from .methods import _torch_generator, scene_tensors

        pts = obs.object_points(obj)
        if len(pts) < 3:
            raise ValueError(f"object {obj} has {len(pts)} observed points; a grasp needs at least 3")
        points, labels = scene_tensors(obs)
        mask = labels == int(obj)
        cands = pile_grasps(obs.points, obs.labels, obj, RANK_CANDIDATES, self.grasp) if self.rank else []
        if cands:
            k = len(cands)
            with torch.no_grad():
                p = self.model.score_grasps(points.expand(k, -1, -1), mask.expand(k, -1),
                                            torch.tensor(np.stack([c.point for c, _ in cands]), dtype=torch.float32),
                                            torch.tensor(np.stack([c.rotation for c, _ in cands]), dtype=torch.float32)[:, None],
                                            torch.zeros(k, dtype=torch.long)).reshape(-1)
            best = int(torch.argsort(p, descending=True, stable=True)[attempt % k])  # attempt 0: the best
            c = cands[best][0]
            return {"point": c.point, "rotation": c.rotation, "opening": c.opening, "planner": self.name,
                    "ranked": k, "score": float(p[best])}
        with torch.no_grad():
            point, rot = self.model.select(points, mask, self.k, generator=_torch_generator(seed, obj))
        point = point[0].double().numpy()
        rot = rot[0].double().numpy()
        u, _, vt = np.linalg.svd(rot)  # re-orthonormalise the network's rotation
        rot = u @ vt
        if np.linalg.det(rot) < 0:
            rot[:, 0] *= -1
        return {"point": point, "rotation": rot, "opening": pre_opening(pts, rot, max_opening=self.grasp.hand.max_opening),
                "planner": self.name}
