"""The points around a pair: what a local dynamics predictor with ``context_points`` also sees.

A pair's own particles do not say what else touches the neighbour: whether it stands on the table,
rests on a third object, or has a third object between it and the retrieved one. The context cloud
of a pair ``(O_i, O_j)`` is the observed surroundings of the pair, sampled to a fixed size:

* ``k`` points of the *other* visible objects inside the pair's box (the axis-aligned box around
  both objects' particles, grown by ``margin`` metres on every side), farthest-point sampled from
  their first point (the objects in ascending id order), flag 0;
* the table top under that box as a ``table_grid`` x ``table_grid`` grid of points at ``z = 0``
  (world frame, the table top is ``z = 0``), flag 1. The table is always there, so the cloud is never
  empty (with no other object around the pair, table points stand in for the ``k``), and its height
  below the pair is what the pair's centred coordinates hide.

The cloud is a deterministic function of its inputs. The training data (a dynamics dataset's
particles stream) and the evaluator (the observation's particles) build it with this one function.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..common.sampling import farthest_point_indices

__all__ = ["CONTEXT_CHANNELS", "TABLE_GRID", "context_cloud", "context_size"]

# x, y, z (metres, world frame) and the table flag
CONTEXT_CHANNELS = 4
# table points per side of the grid under the pair's box
TABLE_GRID = 8


def context_size(k: int, table_grid: int = TABLE_GRID) -> int:
    """Points in a context cloud of ``k`` object points."""
    return k + table_grid * table_grid


def context_cloud(pts_i: np.ndarray, pts_j: np.ndarray, others: Sequence[np.ndarray], k: int,
                  margin: float = 0.03, table_grid: int = TABLE_GRID) -> np.ndarray:
    """``(k + table_grid ** 2, 4)`` float32 context of a pair: ``[x, y, z, is_table]`` per point, the
    other objects' ``k`` points first, then the table grid (see the module doc).

    Args:
        pts_i: ``(r, 3)`` particles of the retrieved object, metres, world frame.
        pts_j: ``(r, 3)`` particles of the neighbour, same frame.
        others: the particles ``(r_k, 3)`` of every other visible object, in ascending object id.
        k: other objects' points in the cloud (``>= 1``).
        margin: metres the pair's box grows on each side.
        table_grid: table points per side of the grid under the box.
    """
    if k < 1:
        raise ValueError(f"context cloud size k must be >= 1, got {k}")
    pair = np.concatenate([np.asarray(pts_i, np.float64), np.asarray(pts_j, np.float64)])
    lo, hi = pair.min(0) - margin, pair.max(0) + margin
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], table_grid), np.linspace(lo[1], hi[1], table_grid), indexing="ij")
    table = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size), np.ones(gx.size)], 1)
    inside = [p[((p >= lo) & (p <= hi)).all(1)] for p in (np.asarray(o, np.float64) for o in others)]
    objects = np.concatenate([np.zeros((0, 3))] + inside)
    if len(objects):
        chosen = np.concatenate([objects[farthest_point_indices(objects, k)], np.zeros((k, 1))], 1)
    else:  # nothing else around the pair: the table stands in for the object points
        chosen = table[np.resize(np.arange(len(table)), k)]
    return np.concatenate([chosen, table]).astype(np.float32)
