"""Observation backends: a labelled single-view partial point cloud of the objects on the table.

Backend ``raycast`` (the default, pip-only): every pixel of a pinhole camera casts one ray against
the posed object meshes with trimesh + embree; the first hit gives the point and, through the hit
triangle, the object label. Backend ``sapien``: SAPIEN's rasteriser ("minimal" shader) renders the
same meshes from the same camera; labels from its segmentation buffer, points from its depth buffer
along the same pixel rays. Both give the same format, and on a kitchen pile the same labels for all
but a pixel or two. The table is known and left out of the cloud, like a segmentation mask would.
Objects no ray reaches (fully occluded) get no points.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import trimesh

from ..common.sampling import farthest_point_sample  # noqa: F401  (re-exported: datagen and eval sample particles through it)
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


def visible_points(labels: np.ndarray, n: int) -> list[int]:
    """Observed points of each of the n objects (0: hidden from every view)."""
    return np.bincount(np.asarray(labels, np.int64), minlength=n)[:n].astype(int).tolist()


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
    return _fixed_count(locs, labels, num_points, seed)


def _fixed_count(points: np.ndarray, labels: np.ndarray, num_points: int, seed: int) -> Observation:
    """Exactly ``num_points`` of the hit pixels, drawn by ``seed`` and kept in pixel order."""
    if len(points) == 0:
        return Observation(np.zeros((0, 3), np.float32), np.zeros(0, np.int32))
    pick = np.random.default_rng(seed).choice(len(points), size=num_points, replace=len(points) < num_points)
    pick.sort()
    return Observation(points[pick].astype(np.float32), labels[pick].astype(np.int32))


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


NEAR, FAR = 0.01, 10.0  # m, clip planes of the SAPIEN camera


def _look_at_quaternion(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """wxyz quaternion of a SAPIEN camera entity (x forward, y left, z up) at eye looking at target."""
    fwd = (target - eye) / np.linalg.norm(target - eye)
    left = np.cross([0.0, 0.0, 1.0], fwd)
    left /= np.linalg.norm(left)
    up = np.cross(fwd, left)
    from transforms3d.quaternions import mat2quat  # robust for every rotation (w may be 0)

    return np.asarray(mat2quat(np.stack([fwd, left, up], axis=1)), dtype=np.float64)


_RENDER_SCENES: dict = {}


def _render_scene(camera: Camera):
    """One render scene + camera per camera model, kept for the life of the process: destroying
    the last render scene frees the compiled pipeline, and compiling it again costs ~4 s on lavapipe."""
    import sapien

    key = (camera.width, camera.height, camera.fov_y)
    if key not in _RENDER_SCENES:
        if not _RENDER_SCENES:
            sapien.render.set_camera_shader_dir("minimal")
        scene = sapien.Scene([sapien.render.RenderSystem()])
        cam = scene.add_camera("observer", camera.width, camera.height, np.deg2rad(camera.fov_y), NEAR, FAR)
        _RENDER_SCENES[key] = (scene, cam)
    return _RENDER_SCENES[key]


@functools.lru_cache(maxsize=1)
def vulkan_available() -> bool:
    """True when SAPIEN can open a render device here (e.g. Mesa >= 23 lavapipe on the CPU)."""
    try:
        import sapien

        sapien.render.RenderSystem()
        return True
    except Exception:
        return False


def observe_sapien(
    geoms: list[ObjectGeometry],
    poses: np.ndarray,
    present: np.ndarray | None = None,
    camera: Camera = Camera(),
    num_points: int = 4096,
    seed: int = 0,
) -> Observation:
    """Same contract as :func:`observe_raycast`, rendered by SAPIEN's rasteriser (needs Vulkan)."""
    import sapien

    present = np.ones(len(geoms), bool) if present is None else np.asarray(present, bool)
    scene, cam = _render_scene(camera)
    entity_to_object, added = {}, []
    try:
        mat = sapien.render.RenderMaterial(base_color=[0.7, 0.7, 0.7, 1.0])
        for k, (g, p) in enumerate(zip(geoms, poses)):
            if not present[k]:
                continue
            m = g.mesh()
            body = sapien.render.RenderBodyComponent()
            body.attach(sapien.render.RenderShapeTriangleMesh(
                np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32),
                np.asarray(m.vertex_normals, np.float32), np.zeros((len(m.vertices), 2), np.float32), mat))
            ent = sapien.Entity()
            ent.add_component(body)
            ent.set_pose(sapien.Pose(p=np.asarray(p[:3], np.float32), q=np.asarray(p[3:7], np.float32)))
            scene.add_entity(ent)
            added.append(ent)
            entity_to_object[ent.per_scene_id] = k
        eye = np.asarray(camera.eye, float)
        cam.entity.set_pose(sapien.Pose(p=eye.astype(np.float32), q=_look_at_quaternion(eye, np.asarray(camera.target, float)).astype(np.float32)))
        scene.update_render()
        cam.take_picture()
        # "minimal" shader: PositionSegmentation holds mm-quantised positions and the entity id in
        # channel 3; positions come from the float depth buffer instead, along the same pixel rays.
        seg = cam.get_picture("PositionSegmentation")[..., 3].reshape(-1)
        depth = cam.get_picture("GbufferDepth").reshape(-1).astype(np.float64)
        near, far = NEAR, FAR
        z_ndc = 2.0 * depth - 1.0
        z_eye = 2.0 * far * near / ((far + near) - z_ndc * (far - near))
        origins, dirs = camera.rays()
        fwd = np.asarray(camera.target, float) - eye
        fwd /= np.linalg.norm(fwd)
        lut = np.full(max(int(seg.max()), max(entity_to_object, default=0)) + 1, -1, dtype=np.int64)
        for eid, k in entity_to_object.items():
            lut[eid] = k
        labels = lut[seg]
        hit = (labels >= 0) & (depth < 1.0)
        pts = origins[hit] + dirs[hit] * (z_eye[hit] / (dirs[hit] @ fwd))[:, None]
        labels = labels[hit]
    finally:
        for ent in added:  # the render scene is shared: leave it empty
            scene.remove_entity(ent)
    return _fixed_count(pts, labels, num_points, seed)


BACKENDS = {"raycast": observe_raycast, "sapien": observe_sapien}


def ring_cameras(views: int, base: Camera = Camera()) -> list[Camera]:
    """``views`` cameras like ``base``, turned about the vertical axis through its target by 360/views deg."""
    if views < 1:
        raise ValueError(f"views must be a positive integer, got {views!r}")
    eye, tgt = np.asarray(base.eye, float), np.asarray(base.target, float)
    out = []
    for k in range(views):
        a = 2 * np.pi * k / views
        c, s = np.cos(a), np.sin(a)
        rel = eye - tgt
        e = tgt + np.array([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1], rel[2]])
        out.append(dataclasses.replace(base, eye=tuple(float(x) for x in e)))
    return out


def observe(backend: str, geoms, poses, present=None, camera: Camera = Camera(), num_points: int = 4096, seed: int = 0,
            depth_noise: float = 0.0, views: int = 1) -> Observation:
    """Dispatch to an observation backend by name (``raycast`` or ``sapien``).

    ``depth_noise`` (m): std of Gaussian noise added to every point along its viewing ray, seeded
    by ``seed`` (a depth camera's dominant error). ``views`` > 1 merges that many cameras on a ring
    around the pile (:func:`ring_cameras`), ``num_points`` in all, split evenly between the views.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown observation backend {backend!r}; expected one of {sorted(BACKENDS)}")
    if depth_noise < 0:
        raise ValueError(f"depth noise must be zero or positive (m), got {depth_noise!r}")
    if backend == "sapien" and not vulkan_available():
        raise RuntimeError("observation backend 'sapien' needs a Vulkan device; install Mesa >= 23 lavapipe "
                           "(`make vulkan`) or use --observation raycast")
    cams = ring_cameras(views, camera)
    counts = [num_points // views + (1 if k < num_points % views else 0) for k in range(views)]
    parts = []
    for k, (cam, count) in enumerate(zip(cams, counts)):
        view_seed = seed if views == 1 else seed * 64 + k
        obs = BACKENDS[backend](geoms, poses, present, cam, count, view_seed)
        if depth_noise > 0 and len(obs.points):
            ray = obs.points.astype(np.float64) - np.asarray(cam.eye, float)
            ray /= np.linalg.norm(ray, axis=1, keepdims=True)
            noise = np.random.default_rng([view_seed, 3]).normal(0.0, depth_noise, size=len(ray))
            obs = Observation((obs.points + ray * noise[:, None]).astype(np.float32), obs.labels)
        parts.append(obs)
    if len(parts) == 1:
        return parts[0]
    return Observation(np.concatenate([p.points for p in parts]), np.concatenate([p.labels for p in parts]))
