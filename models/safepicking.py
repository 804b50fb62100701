"""SafePicking baseline (Wada et al., 2022) (architecture ``"safepicking"``, role ``policy``).

SafePicking builds an *object-level map* of the pile (a pose per object) and learns the value of
discrete extraction motions from it. Here:

* **Pose map** (:func:`object_pose_map`, :meth:`SafePicking.object_features`): for each object ``k``
  of a labelled scene, from its observed points (metres, world frame, z up), the
  :data:`FEATURE_NAMES` = centroid (3), extents along its principal axes (3, max - min of the
  projections), the principal axes (9, rows sorted by decreasing variance, each flipped so its
  largest-magnitude component is positive, the third set to ``axis0 x axis1``), lowest and highest
  point height (2), a visibility flag (1: at least one observed point) and the object's share of
  the scene's points (1). An object without points has all zeros.
* **Encoder** (:meth:`SafePicking.forward`): each object becomes a token from its features with the
  centroid replaced by its offset to the target's centroid (so the policy is invariant to
  horizontal translation; the centroid height is kept), lengths divided by ``length_scale``, plus
  an "is target" flag; tokens pass an MLP and ``num_layers`` pre-norm self-attention blocks
  across objects (a set transformer: padded objects are masked out as keys, so the map is
  permutation-equivariant and padding never changes valid outputs).
* **Value head**: an MLP on ``[h_k, h_target]`` -> ``sigmoid`` -> ``values (B, n, M)`` in (0, 1):
  the predicted score (the ``directions`` records' ``scores.npy``, ``exp(-disturbance)``) of
  extracting object ``k`` along motion ``m``. The ``M = num_motions`` motions are the dataset's
  hemisphere directions in the order of ``clutterbench.common.directions.hemisphere_directions(M)``
  (:meth:`SafePicking.motion_directions`). Invalid (padded) objects get value 0.
* **Training** replaces the original reinforcement learning with regression (:meth:`SafePicking.loss`,
  L1 or MSE, masked to valid objects and finite targets) on the per-object direction scores.

Adapted to multi-step retrieval
-------------------------------
SafePicking picks one object and one motion per step by the learned value. For retrieving a
target from the pile the evaluator runs, until the target has been retrieved or its step limit is
reached:

1. Observe the remaining pile (points, labels); ``valid`` marks the objects still present
   (``k < n_objects`` and not yet removed); build ``object_features`` and ``values = forward(...)``.
2. ``v_t = max_m values[target, m]``. If ``v_t >= min_retrieve_value`` (config, default 0.9), retrieve
   the target along ``argmax_m values[target, m]``; done.
3. Otherwise the *blockers* are the valid, visible objects ``j != target`` whose observed points
   come within ``near_distance`` (config, default 0.04 m, the datasets' ``adjacency_eps``) of a
   target point (:func:`near_target`). If there are none, retrieve the target along its best motion
   anyway. Else retrieve the blocker ``j* = argmax_j max_m values[j, m]`` (lowest index on ties)
   along ``argmax_m values[j*, m]``, remove it, and go back to 1.

:func:`choose_action` is the reference implementation of steps 2-3 on tensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .layers import coerce_fields, mlp
from .registry import register_model

__all__ = [
    "FEATURE_NAMES",
    "NUM_FEATURES",
    "SafePicking",
    "SafePickingConfig",
    "choose_action",
    "near_target",
    "object_pose_map",
    "safepicking",
]

FEATURE_NAMES = (
    "cx", "cy", "cz",
    "extent0", "extent1", "extent2",
    "axis0x", "axis0y", "axis0z", "axis1x", "axis1y", "axis1z", "axis2x", "axis2y", "axis2z",
    "zmin", "zmax",
    "visible",
    "point_share",
)
NUM_FEATURES = len(FEATURE_NAMES)
LOSSES = ("l1", "mse")
# Token inputs: offset to target (3), centroid height (1), extents (3), axes (9), zmin/zmax (2),
# visible (1), point share (1), is-target (1).
_TOKEN_IN = 21


@torch.no_grad()
def object_pose_map(points: Tensor, labels: Tensor, n: int) -> Tensor:
    """Object-level pose map of a labelled scene (see the module docstring for the features).

    Args:
        points: ``(B, N, 3)`` observed points, metres, world frame.
        labels: ``(B, N)`` integer object ids; ids outside ``[0, n)`` (e.g. -1 padding) are ignored.
        n: number of object slots.

    Returns:
        ``(B, n, NUM_FEATURES)`` float features in the order of :data:`FEATURE_NAMES`.
    """
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (B, N, 3), got {tuple(points.shape)}")
    if labels.shape != points.shape[:2]:
        raise ValueError(f"labels must have shape {tuple(points.shape[:2])} to match points, got {tuple(labels.shape)}")
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n (object slots) must be a positive integer, got {n!r}")
    dtype = points.dtype
    ids = torch.arange(n, device=points.device)
    member = labels.to(points.device).long().unsqueeze(1) == ids.view(1, n, 1)  # (B, n, N)
    w = member.to(dtype)
    count = w.sum(-1)  # (B, n)
    visible = count > 0
    centroid = torch.einsum("bkn,bnc->bkc", w, points) / count.clamp_min(1.0).unsqueeze(-1)
    centred = (points.unsqueeze(1) - centroid.unsqueeze(2)) * w.unsqueeze(-1)  # (B, n, N, 3)
    cov = torch.einsum("bkni,bknj->bkij", centred, centred) / count.clamp_min(1.0)[..., None, None]
    _, vecs = torch.linalg.eigh(cov.double())  # ascending eigenvalues, eigenvectors in columns
    axes = vecs.flip(-1).transpose(-1, -2).to(dtype)  # rows, by decreasing variance
    pick = axes.abs().argmax(-1, keepdim=True)
    sign = torch.where(axes.gather(-1, pick) < 0, -1.0, 1.0).to(dtype)
    axes = axes * sign
    axes = torch.stack([axes[..., 0, :], axes[..., 1, :], torch.linalg.cross(axes[..., 0, :], axes[..., 1, :], dim=-1)], -2)
    proj = torch.einsum("bkni,bkji->bknj", centred, axes)  # (B, n, N, 3)
    inside = member.unsqueeze(-1)
    big = torch.tensor(float("inf"), dtype=dtype, device=points.device)
    extents = torch.where(inside, proj, -big).amax(2) - torch.where(inside, proj, big).amin(2)
    z = points[..., 2].unsqueeze(1).expand_as(w)
    zmax = torch.where(member, z, -big).amax(-1)
    zmin = torch.where(member, z, big).amin(-1)
    share = count / max(points.shape[1], 1)
    feats = torch.cat([
        centroid, extents, axes.flatten(-2), zmin.unsqueeze(-1), zmax.unsqueeze(-1),
        visible.to(dtype).unsqueeze(-1), share.unsqueeze(-1),
    ], dim=-1)
    return torch.where(visible.unsqueeze(-1), feats, torch.zeros_like(feats))


@torch.no_grad()
def near_target(points: Tensor, labels: Tensor, target: Tensor, n: int, distance: float, chunk: int = 1024) -> Tensor:
    """Objects whose observed points come within ``distance`` of the target's points.

    Args:
        points: ``(B, N, 3)`` metres; labels: ``(B, N)`` object ids (outside ``[0, n)`` ignored).
        target: ``(B,)`` target ids; n: object slots; distance: metres (``<=``).
        chunk: target-side points per distance block.

    Returns:
        ``(B, n)`` bool; the target itself and objects without points are False.
    """
    labels = labels.to(points.device).long()
    target = target.to(points.device).long()
    is_t = labels == target.unsqueeze(1)
    closest = torch.full(labels.shape, float("inf"), dtype=points.dtype, device=points.device)
    for start in range(0, points.shape[1], max(1, int(chunk))):
        d = torch.cdist(points[:, start:start + chunk], points, compute_mode="donot_use_mm_for_euclid_dist")
        d = torch.where(is_t[:, start:start + chunk].unsqueeze(-1), d, torch.full_like(d, float("inf")))
        closest = torch.minimum(closest, d.amin(1))
    ok = (labels >= 0) & (labels < n) & ~is_t
    out = torch.full((labels.shape[0], n), float("inf"), dtype=points.dtype, device=points.device)
    out = out.scatter_reduce(1, labels.clamp(0, n - 1), torch.where(ok, closest, torch.full_like(closest, float("inf"))),
                             reduce="amin")
    return out <= distance


def choose_action(values: Tensor, valid: Tensor, target: Tensor, near: Tensor, min_retrieve_value: float) -> tuple[Tensor, Tensor]:
    """One step of the multi-step retrieval rule (module docstring, steps 2-3).

    Args:
        values: ``(B, n, M)`` from :meth:`SafePicking.forward`.
        valid: ``(B, n)`` bool, objects present.
        target: ``(B,)`` target ids.
        near: ``(B, n)`` bool, visible objects near the target (:func:`near_target`).
        min_retrieve_value: the target is retrieved when its best value is at least this.

    Returns:
        ``(object (B,), motion (B,))`` long: which object to retrieve and along which motion index.
    """
    rows = torch.arange(values.shape[0], device=values.device)
    best_val, best_motion = values.max(dim=-1)  # (B, n), first on ties
    blockers = near.to(torch.bool) & valid.to(torch.bool)
    blockers[rows, target] = False
    blocker_val = torch.where(blockers, best_val, torch.full_like(best_val, float("-inf")))
    blocker = blocker_val.argmax(dim=1)
    go_target = (best_val[rows, target] >= min_retrieve_value) | ~blockers.any(dim=1)
    obj = torch.where(go_target, target.to(blocker), blocker)
    return obj, best_motion[rows, obj]


@dataclass(frozen=True)
class SafePickingConfig:
    """Hyper-parameters of :class:`SafePicking` (JSON-serialisable via ``dataclasses.asdict``).

    Attributes:
        num_motions: ``M``, discrete extraction motions = ``hemisphere_directions(M)`` (``1 + 2k``).
        length_scale: metres; positions and sizes are divided by it before the network.
        d_model: token width.
        num_heads: attention heads (must divide ``d_model``).
        num_layers: self-attention blocks across objects.
        ff_hidden: hidden width of each block's feed-forward MLP.
        embed_hidden: hidden widths of the token embedding MLP.
        head_hidden: hidden widths of the value head.
        loss: ``"l1"`` or ``"mse"``.
        min_retrieve_value: step 2 of the multi-step rule (module docstring).
        near_distance: metres, step 3 of the multi-step rule.
    """

    num_motions: int = 17
    length_scale: float = 0.1
    d_model: int = 128
    num_heads: int = 4
    num_layers: int = 3
    ff_hidden: int = 256
    embed_hidden: tuple[int, ...] = (128,)
    head_hidden: tuple[int, ...] = (128,)
    loss: str = "l1"
    min_retrieve_value: float = 0.9
    near_distance: float = 0.04

    def __post_init__(self) -> None:
        coerce_fields(self, [("embed_hidden", 1), ("head_hidden", 1)])
        if not isinstance(self.num_motions, int) or self.num_motions < 1 or (self.num_motions - 1) % 2:
            raise ValueError(f"num_motions must be 1 + 2k (up, k tilted, k horizontal), got {self.num_motions!r}")
        if not self.length_scale > 0:
            raise ValueError(f"length_scale must be positive (m), got {self.length_scale}")
        if self.d_model < 1 or self.num_heads < 1 or self.d_model % self.num_heads:
            raise ValueError(f"num_heads ({self.num_heads}) must be positive and divide d_model ({self.d_model})")
        if self.num_layers < 0 or self.ff_hidden < 1:
            raise ValueError(f"num_layers must be >= 0 and ff_hidden >= 1, got {self.num_layers}, {self.ff_hidden}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if not self.near_distance >= 0:
            raise ValueError(f"near_distance must be zero or positive (m), got {self.near_distance}")


class _SetAttentionBlock(nn.Module):
    """Pre-norm self-attention over objects (padded keys masked) followed by a feed-forward MLP."""

    def __init__(self, d_model: int, num_heads: int, ff_hidden: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.norm1 = nn.LayerNorm(d_model)
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.ff = nn.Sequential(nn.Linear(d_model, ff_hidden), nn.ReLU(inplace=True), nn.Linear(ff_hidden, d_model))

    def forward(self, x: Tensor, valid: Tensor) -> Tensor:
        b, n, d = x.shape
        h = self.num_heads
        q, k, v = self.qkv(self.norm1(x)).view(b, n, 3, h, d // h).permute(2, 0, 3, 1, 4)  # each (B, h, n, d/h)
        logits = q @ k.transpose(-1, -2) / math.sqrt(d // h)  # (B, h, n, n)
        logits = logits.masked_fill(~valid[:, None, None, :], float("-inf"))
        att = torch.softmax(logits, dim=-1) @ v  # (B, h, n, d/h)
        x = x + self.out(att.transpose(1, 2).reshape(b, n, d))
        return x + self.ff(self.norm2(x))


class SafePicking(nn.Module):
    """Object-level value of discrete extraction motions (architecture ``"safepicking"``).

    Attributes:
        config: the :class:`SafePickingConfig` it was built from.
    """

    arch: str = "safepicking"
    ROLE = "policy"
    CARD = {"intended_use": "SafePicking baseline adapted to multi-step retrieval: learned values of extracting each "
                            "object along each discrete motion; retrieve the target when its value clears min_retrieve_value, "
                            "else the best-valued neighbour of the target (module docstring).",
            "limits": "Object-level inputs (pose map from the observed points), no physics reasoning between objects "
                      "beyond attention; its motions are the dataset's probed directions. Simulated piles only, of the scenarios it was trained on (above)."}

    def __init__(self, config: SafePickingConfig | None = None) -> None:
        super().__init__()
        self.config = config = config if config is not None else SafePickingConfig()
        self.embed = mlp(_TOKEN_IN, config.embed_hidden, config.d_model)
        self.blocks = nn.ModuleList(
            _SetAttentionBlock(config.d_model, config.num_heads, config.ff_hidden) for _ in range(config.num_layers)
        )
        self.norm = nn.LayerNorm(config.d_model)
        self.head = mlp(2 * config.d_model, config.head_hidden, config.num_motions)

    def motion_directions(self) -> Tensor:
        """``(M, 3)`` float32 unit directions of the motions, ``hemisphere_directions(M)`` order."""
        # Imported lazily so that the models package does not depend on the data generator.
        from ..common.directions import hemisphere_directions

        return torch.as_tensor(hemisphere_directions(self.config.num_motions), dtype=torch.float32)

    def object_features(self, points: Tensor, labels: Tensor, n: int) -> Tensor:
        """The ``(B, n, NUM_FEATURES)`` pose map of a labelled scene; see :func:`object_pose_map`."""
        return object_pose_map(points, labels, n)

    def tokens(self, object_features: Tensor, valid: Tensor, target: Tensor) -> Tensor:
        """Network inputs ``(B, n, 21)``: target-relative, scaled features plus an is-target flag (0 where invalid)."""
        s = self.config.length_scale
        f = torch.where(valid.unsqueeze(-1), object_features, torch.zeros_like(object_features))
        rows = torch.arange(f.shape[0], device=f.device)
        centroid = f[..., 0:3]
        offset = (centroid - centroid[rows, target].unsqueeze(1)) / s
        is_target = torch.zeros_like(f[..., :1])
        is_target[rows, target] = 1.0
        x = torch.cat([offset, centroid[..., 2:3] / s, f[..., 3:6] / s, f[..., 6:15], f[..., 15:17] / s, f[..., 17:19],
                       is_target], dim=-1)
        return torch.where(valid.unsqueeze(-1), x, torch.zeros_like(x))

    def forward(self, object_features: Tensor, valid: Tensor, target: Tensor) -> Tensor:
        """Values of extracting each object along each motion.

        Args:
            object_features: ``(B, n, NUM_FEATURES)`` from :meth:`object_features`.
            valid: ``(B, n)`` bool, objects present (at least the target per item).
            target: ``(B,)`` long, the target's slot (must be valid).

        Returns:
            ``(B, n, M)`` in (0, 1); 0 for invalid objects.
        """
        if object_features.dim() != 3 or object_features.shape[-1] != NUM_FEATURES:
            raise ValueError(f"object_features must have shape (B, n, {NUM_FEATURES}), got {tuple(object_features.shape)}")
        b, n, _ = object_features.shape
        if valid.shape != (b, n):
            raise ValueError(f"valid must have shape ({b}, {n}), got {tuple(valid.shape)}")
        valid = valid.to(device=object_features.device, dtype=torch.bool)
        target = torch.as_tensor(target, device=object_features.device).long().reshape(-1)
        if target.shape != (b,):
            raise ValueError(f"target must have shape ({b},), got {tuple(target.shape)}")
        if ((target < 0) | (target >= n)).any():
            raise ValueError(f"target ids must lie in [0, {n}), got {target.tolist()}")
        rows = torch.arange(b, device=target.device)
        if not valid[rows, target].all():
            raise ValueError(f"every target must be a valid object; invalid in batch item(s) "
                             f"{(~valid[rows, target]).nonzero().flatten().tolist()}")
        x = self.embed(self.tokens(object_features, valid, target))
        for block in self.blocks:
            x = block(x, valid)
        x = self.norm(x)
        h = torch.cat([x, x[rows, target].unsqueeze(1).expand(-1, n, -1)], dim=-1)
        values = torch.sigmoid(self.head(h))
        return torch.where(valid.unsqueeze(-1), values, torch.zeros_like(values))

    def loss(self, values: Tensor, target_values: Tensor, valid: Tensor) -> Tensor:
        """Masked regression of the direction scores.

        Args:
            values: ``(B, n, M)`` from :meth:`forward`.
            target_values: ``(B, n, M)`` ground-truth direction scores in (0, 1]; NaN entries are ignored.
            valid: ``(B, n)`` bool, objects that count.

        Returns:
            Scalar mean L1 (or squared) error over valid objects' finite targets (0 if there are none).
        """
        if target_values.shape != values.shape or valid.shape != values.shape[:2]:
            raise ValueError(
                f"target_values must match values {tuple(values.shape)} and valid must be {tuple(values.shape[:2])}, "
                f"got {tuple(target_values.shape)}, {tuple(valid.shape)}"
            )
        target_values = target_values.to(values)
        keep = valid.to(device=values.device, dtype=torch.bool).unsqueeze(-1) & torch.isfinite(target_values)
        diff = values - torch.where(keep, target_values, values.detach())
        err = diff.abs() if self.config.loss == "l1" else diff.square()
        if not keep.any():
            return (err * 0.0).sum()
        return err[keep].mean()

    def act(self, points: Tensor, labels: Tensor, n: int, valid: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
        """One multi-step retrieval decision from a labelled scene: ``(object (B,), motion (B,))`` (no grad)."""
        with torch.no_grad():
            values = self(self.object_features(points, labels, n), valid, target)
            near = near_target(points, labels, target, n, self.config.near_distance)
            near = near & valid.to(near.device)
            return choose_action(values, valid, target, near, self.config.min_retrieve_value)


@register_model("safepicking", config_cls=SafePickingConfig)
def safepicking(**overrides) -> SafePicking:
    """Factory for ``"safepicking"``: ``SafePicking(SafePickingConfig(**overrides))``."""
    return SafePicking(SafePickingConfig(**overrides))
