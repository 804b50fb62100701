"""Farthest-point sampling of point clouds (numpy), shared by the generators' particles, the
evaluator's particles and the dynamics predictors' context clouds."""

from __future__ import annotations

import numpy as np

__all__ = ["farthest_point_indices", "farthest_point_sample"]


def farthest_point_indices(points: np.ndarray, m: int) -> np.ndarray:
    """``(m,)`` int64 indices into ``points`` ``(n, 3)`` by farthest-point sampling from index 0;
    with ``n <= m`` the indices ``0..n-1`` are tiled up to ``m``."""
    n = len(points)
    if n == 0:
        raise ValueError("cannot sample particles from an object with no observed points")
    if n <= m:
        return np.resize(np.arange(n), m)
    chosen = np.zeros(m, dtype=np.int64)
    dist = np.full(n, np.inf)
    cur = 0
    for s in range(m):
        chosen[s] = cur
        dist = np.minimum(dist, ((points - points[cur]) ** 2).sum(1))
        cur = int(np.argmax(dist))
    return chosen


def farthest_point_sample(points: np.ndarray, m: int) -> np.ndarray:
    """(m,3) farthest-point sample starting from index 0; fewer points are tiled up to m."""
    return points[farthest_point_indices(points, m)]

