"""Observation backends: a labelled single-view partial point cloud of the objects on the table.

Backend ``raycast`` (the default, pip-only): every pixel of a pinhole camera casts one ray against
the posed object meshes with trimesh + embree; the first hit gives the point and, through the hit
triangle, the object label. The table is known and left out of the cloud, like a segmentation
mask would. Objects no ray reaches (fully occluded) get no points.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from .objects import ObjectGeometry
from .sim import transform_points


@dataclasses.dataclass(frozen=True)
class Camera:
    """Pinhole camera looking from ``eye`` at ``target`` (metres, z up), vertical field of view in degrees."""

    eye: tuple = (0.45, 0.0, 0.50)
    target: tuple = (0.0, 0.0, 0.03)
    width: int = 240
    height: int = 180
    fov_y: float = 55.0

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        eye, tgt = np.asarray(self.eye, float), np.asarray(self.target, float)
        fwd = (tgt - eye) / np.linalg.norm(tgt - eye)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        th = np.tan(np.deg2rad(self.fov_y) / 2)
        tw = th * self.width / self.height
        u = (np.arange(self.width) + 0.5) / self.width * 2 - 1
        v = 1 - (np.arange(self.height) + 0.5) / self.height * 2
        uu, vv = np.meshgrid(u, v)
        d = fwd + uu[..., None] * tw * right + vv[..., None] * th * up
        d = d.reshape(-1, 3)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(eye, d.shape).copy(), d


@dataclasses.dataclass
class Observation:
    """points (N,3) float32 in metres (world frame); labels (N,) int32 object ids."""

    points: np.ndarray
    labels: np.ndarray

    def object_points(self, k: int) -> np.ndarray:
        return self.points[self.labels == k]

    def visible(self) -> np.ndarray:
        return np.unique(self.labels)


def posed_scene_mesh(geoms: list[ObjectGeometry], poses: np.ndarray, present: np.ndarray) -> tuple[trimesh.Trimesh, np.ndarray]:
    """One mesh of all present objects at their poses, and the object id of every triangle."""
    meshes, owner = [], []
    for k, (g, p) in enumerate(zip(geoms, poses)):
        if not present[k]:
            continue
        m = g.mesh()
        meshes.append(trimesh.Trimesh(vertices=transform_points(p, m.vertices), faces=m.faces, process=False))
        owner.append(np.full(len(m.faces), k, dtype=np.int32))
    return trimesh.util.concatenate(meshes), np.concatenate(owner)


def observe_raycast(
    geoms: list[ObjectGeometry],
    poses: np.ndarray,
    present: np.ndarray | None = None,
    camera: Camera = Camera(),
    num_points: int = 4096,
    seed: int = 0,
) -> Observation:
    """Ray-cast a labelled partial cloud with exactly ``num_points`` points (resampled by ``seed``)."""
    present = np.ones(len(geoms), bool) if present is None else np.asarray(present, bool)
    if not present.any():
        return Observation(np.zeros((0, 3), np.float32), np.zeros(0, np.int32))
    mesh, owner = posed_scene_mesh(geoms, poses, present)
    origins, dirs = camera.rays()
    locs, ray_idx, tri_idx = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    order = np.argsort(ray_idx, kind="stable")  # embree returns hits in no fixed order
    locs, tri_idx = locs[order], tri_idx[order]
    labels = owner[tri_idx]
    rng = np.random.default_rng(seed)
    if len(locs) == 0:
        return Observation(np.zeros((0, 3), np.float32), np.zeros(0, np.int32))
    pick = rng.choice(len(locs), size=num_points, replace=len(locs) < num_points)
    pick.sort()
    return Observation(locs[pick].astype(np.float32), labels[pick].astype(np.int32))


def adjacency(obs: Observation, n: int, eps: float = 0.04) -> np.ndarray:
    """(n,n) bool: objects whose observed points come within ``eps`` m of each other.

    4 cm because contacts are mostly hidden in a single view: on the demo piles, 2 cm links only 76%
    of the direct ground-truth support pairs, 4 cm 88% at a mean degree of 1.7.
    """
    adj = np.zeros((n, n), dtype=bool)
    ids = [k for k in obs.visible()]
    clouds = {k: obs.object_points(k).astype(np.float64) for k in ids}
    for a_i, a in enumerate(ids):
        for b in ids[a_i + 1:]:
            pa, pb = clouds[a], clouds[b]
            # cheap reject on bounding boxes before the pairwise distances
            if np.any(pa.min(0) - eps > pb.max(0)) or np.any(pb.min(0) - eps > pa.max(0)):
                continue
            d2 = ((pa[:, None, :] - pb[None, :, :]) ** 2).sum(-1)
            if d2.min() < eps * eps:
                adj[a, b] = adj[b, a] = True
    return adj


def farthest_point_sample(points: np.ndarray, m: int) -> np.ndarray:
    """(m,3) farthest-point sample starting from index 0; fewer points are tiled up to m."""
    n = len(points)
    if n == 0:
        raise ValueError("cannot sample particles from an object with no observed points")
    if n <= m:
        reps = np.resize(np.arange(n), m)
        return points[reps]
    chosen = np.zeros(m, dtype=np.int64)
    dist = np.full(n, np.inf)
    cur = 0
    for s in range(m):
        chosen[s] = cur
        dist = np.minimum(dist, ((points - points[cur]) ** 2).sum(1))
        cur = int(np.argmax(dist))
    return points[chosen]
