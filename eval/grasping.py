"""Grasp planners for ``gripper`` execution: given the observation and the object a method chose,
where to grasp it. Every method is executed with the same planner, so the comparison is between
the methods' choices of object and direction, not between grippers.

- :class:`AffordanceGrasp`: the manipulation affordance predictor (``affordance`` zoo model): the
  target point with the highest M1 - max M2, then the best-scored of ``k`` cVAE grasp poses;
- :class:`TopGrasp`: a top-down grasp at the middle of the object's upper half, closing across
  its narrowest horizontal axis (the heuristic used when no affordance model is given).
"""

from __future__ import annotations

import numpy as np

from ..datagen.gripper import pre_opening, sample_grasps
from ..datagen.observe import Observation


class TopGrasp:
    name = "top"

    def plan(self, obs: Observation, obj: int, seed: int) -> dict:
        pts = obs.object_points(obj)
        if len(pts) < 3:
            raise ValueError(f"object {obj} has {len(pts)} observed points; a grasp needs at least 3")
        rng = np.random.default_rng(seed)
        point, rot = sample_grasps(pts, 2, rng, max_tilt=0.0)[0]  # the even candidate: across the minor axis
        return {"point": point, "rotation": rot, "opening": pre_opening(pts, rot), "planner": self.name}


class AffordanceGrasp:
    name = "affordance"

    def __init__(self, model, k: int = 32):
        self.model, self.k = model, int(k)

    def plan(self, obs: Observation, obj: int, seed: int) -> dict:
        import torch

        from .methods import _torch_generator, scene_tensors

        pts = obs.object_points(obj)
        if len(pts) < 3:
            raise ValueError(f"object {obj} has {len(pts)} observed points; a grasp needs at least 3")
        points, labels = scene_tensors(obs)
        mask = labels == int(obj)
        with torch.no_grad():
            point, rot = self.model.select(points, mask, self.k, generator=_torch_generator(seed, obj))
        point = point[0].double().numpy()
        rot = rot[0].double().numpy()
        u, _, vt = np.linalg.svd(rot)  # re-orthonormalise the network's rotation
        rot = u @ vt
        if np.linalg.det(rot) < 0:
            rot[:, 0] *= -1
        return {"point": point, "rotation": rot, "opening": pre_opening(pts, rot), "planner": self.name}
