"""PointNet++ (Qi et al., 2017) in batched pure PyTorch.

No compiled extensions (torch_cluster, pyg-lib) and no Python loops over the
batch: every op works on dense ``(B, N, ...)`` tensors, so all clouds in a
batch must have the same number of points. The only Python loop is the
sequential one inside farthest point sampling (over samples, not batch items).

Conventions
-----------
* ``xyz``: ``(B, N, 3)`` float point coordinates, in metres (object-centred).
* ``feats``: ``(B, N, C)`` per-point features, channels last (like PyG), or
  ``None`` when the points carry no features beyond their coordinates.
* Index tensors are ``torch.long`` and index the point dimension ``N``.

Normalisation uses LayerNorm over channels (or none) rather than BatchNorm, so
outputs do not depend on batch composition and ``train()``/``eval()`` behave
identically (batch size 1 works).

Layout follows PyG's ``pointnet2_segmentation`` example: a stack of
:class:`SetAbstraction` levels, one :class:`GlobalSetAbstraction`, then
:class:`FeaturePropagation` levels back up to the input points.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

__all__ = [
    "GROUPINGS",
    "FeaturePropagation",
    "GlobalSetAbstraction",
    "PointNet2Cls",
    "PointNet2Encoder",
    "PointNet2Seg",
    "SetAbstraction",
    "ball_query",
    "farthest_point_sample",
    "index_points",
    "interpolate",
    "shared_mlp",
    "square_distance",
]

NORMS = ("layer", "none")


# --------------------------------------------------------------------------- ops


def square_distance(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise squared Euclidean distances.

    Args:
        a: ``(B, M, 3)``.
        b: ``(B, N, 3)``.

    Returns:
        ``(B, M, N)`` with ``out[b, m, n] = |a[b, m] - b[b, n]|^2`` (units of ``a`` squared).
    """
    # The explicit difference (rather than |a|^2 + |b|^2 - 2ab) is exact, never
    # negative, and keeps ball-query membership tests reliable at the radius. Summed one
    # coordinate at a time ((dx^2 + dy^2) + dz^2, the order of .sum(-1) over the last axis, so
    # the same bits) without the (B, M, N, 3) intermediate, which is 2-3x the memory traffic.
    out = (a[..., 0].unsqueeze(2) - b[..., 0].unsqueeze(1)).square()
    for c in range(1, a.shape[-1]):
        out = out + (a[..., c].unsqueeze(2) - b[..., c].unsqueeze(1)).square()
    return out


def index_points(points: Tensor, idx: Tensor) -> Tensor:
    """Gather points (or features) along the point dimension.

    Args:
        points: ``(B, N, C)``.
        idx: ``(B, *S)`` long indices into ``N`` (any trailing shape ``S``).

    Returns:
        ``(B, *S, C)`` with ``out[b, s] = points[b, idx[b, s]]``.
    """
    batch, channels = points.shape[0], points.shape[-1]
    flat = idx.reshape(batch, -1, 1).expand(-1, -1, channels)
    return points.gather(1, flat).reshape(*idx.shape, channels)


DENSE_INTERPOLATION_MAX = 256  # coarse points up to which :func:`interpolate` uses a dense weight matrix


def interpolate(feats: Tensor, idx: Tensor, weight: Tensor) -> Tensor:
    """Weighted sum of gathered features: ``out[b, n] = sum_j weight[b, n, j] * feats[b, idx[b, n, j]]``.

    With at most :data:`DENSE_INTERPOLATION_MAX` coarse points the weights go into a dense
    ``(B, N, M)`` matrix (zeros off the neighbours) and one batched matmul does the sum, forwards and
    backwards, instead of a gather of ``(B, N, k, C)`` and its scatter-add gradient (the same values
    up to float rounding; ``bench/models.py`` times both). ``idx`` and ``weight`` carry no gradient.

    Args:
        feats: ``(B, M, C)`` coarse features.
        idx: ``(B, N, k)`` long indices into ``M``.
        weight: ``(B, N, k)``.

    Returns:
        ``(B, N, C)``.
    """
    m = feats.shape[1]
    if m > DENSE_INTERPOLATION_MAX:
        return (index_points(feats, idx) * weight.unsqueeze(-1)).sum(2)
    dense = weight.new_zeros(*idx.shape[:2], m).scatter_add_(2, idx, weight.detach())
    return torch.bmm(dense.to(feats.dtype), feats)


@torch.no_grad()
def farthest_point_sample(xyz: Tensor, m: int) -> Tensor:
    """Iterative farthest point sampling, deterministic (starts from index 0).

    Each step adds the point with the largest distance to the already-chosen
    set; ties go to the lowest index. Chosen points are excluded explicitly, so
    indices are distinct even when the cloud contains duplicate points.

    Args:
        xyz: ``(B, N, 3)`` coordinates.
        m: number of samples, ``1 <= m <= N``.

    Returns:
        ``(B, m)`` long indices into ``N``; ``idx[:, 0] == 0``.
    """
    batch, n, _ = xyz.shape
    if not 1 <= m <= n:
        raise ValueError(f"farthest_point_sample: need 1 <= m <= N, got m={m}, N={n}")
    rows = torch.arange(batch, device=xyz.device)
    idx = torch.empty(batch, m, dtype=torch.long, device=xyz.device)
    min_dist = torch.full((batch, n), float("inf"), dtype=xyz.dtype, device=xyz.device)
    farthest = torch.zeros(batch, dtype=torch.long, device=xyz.device)
    for s in range(m):
        idx[:, s] = farthest
        chosen = xyz[rows, farthest].unsqueeze(1)  # (B, 1, 3)
        min_dist = torch.minimum(min_dist, square_distance(chosen, xyz)[:, 0])
        # -1 (< any distance) so a chosen point can never win again, even if
        # all remaining points coincide with chosen ones.
        min_dist[rows, farthest] = -1.0
        farthest = min_dist.argmax(-1)
    return idx


GROUPINGS = ("nearest", "index")


@torch.no_grad()
def ball_query(radius: float, k: int, xyz: Tensor, centers: Tensor, grouping: str = "index") -> Tensor:
    """Up to ``k`` neighbours of each center within ``radius``.

    ``grouping="nearest"``: the ``k`` in-ball points closest to the center, nearest first.
    ``grouping="index"`` (the original PointNet++ CUDA op, and this project's checkpoints before
    issue 14): the first ``k`` in-ball points by index order. On a cloud that is two objects
    concatenated (the LDP's input), "index" fills a ball that straddles the contact with the first
    object's points and drops the second's, right where the contact is.

    Balls with fewer than ``k`` points are padded by repeating the first neighbour, which leaves a
    subsequent max-pool unchanged. A ball with no point at all (impossible when ``centers`` is a
    subset of ``xyz``) falls back to the nearest point.

    Args:
        radius: ball radius, same unit as the coordinates (metres).
        k: neighbours per center.
        xyz: ``(B, N, 3)`` candidate points.
        centers: ``(B, M, 3)`` query centers.
        grouping: ``"nearest"`` or ``"index"``.

    Returns:
        ``(B, M, k)`` long indices into ``N``.
    """
    if grouping not in GROUPINGS:
        raise ValueError(f"grouping must be one of {', '.join(GROUPINGS)}, got {grouping!r}")
    n = xyz.shape[1]
    d2 = square_distance(centers, xyz)  # (B, M, N)
    inside = d2 <= radius * radius
    if grouping == "nearest":
        key = torch.where(inside, d2, torch.full_like(d2, float("inf")))
        if k > n:
            key = torch.nn.functional.pad(key, (0, k - n), value=float("inf"))
        vals, idx = key.topk(k, dim=-1, largest=False, sorted=True)
        valid = torch.isfinite(vals)
    else:
        order = torch.arange(n, device=xyz.device).expand_as(d2)
        # Out-of-ball points get key N, which sorts after every valid index.
        key = torch.where(inside, order, torch.full_like(order, n))
        if k > n:
            key = torch.nn.functional.pad(key, (0, k - n), value=n)
        idx = key.topk(k, dim=-1, largest=False, sorted=True).values
        valid = idx < n
    first = idx[..., :1]
    if not bool(valid[..., 0].all()):  # only then is the nearest point needed (never when centers are in xyz)
        first = torch.where(valid[..., :1], first, d2.argmin(-1, keepdim=True))
    return torch.where(valid, idx, first.expand_as(idx))


# ------------------------------------------------------------------------ layers


def check_set_abstraction(prefix: str, centers, radii, neighbors, mlps, global_mlp) -> None:
    """Validate one PointNet++ set-abstraction spec (``prefix`` names the config fields)."""
    n = len(centers)
    if n == 0 or not (n == len(radii) == len(neighbors) == len(mlps)):
        raise ValueError(
            f"{prefix}sa_centers, {prefix}sa_radii, {prefix}sa_neighbors and {prefix}sa_mlps must have the same "
            f"non-zero length, got {len(centers)}, {len(radii)}, {len(neighbors)}, {len(mlps)}"
        )
    if any(c < 1 for c in centers) or any(k < 1 for k in neighbors) or any(r <= 0 for r in radii):
        raise ValueError(
            f"{prefix}sa_centers and {prefix}sa_neighbors must be positive and {prefix}sa_radii > 0, got "
            f"{centers}, {neighbors}, {radii}"
        )
    if any(len(m) == 0 for m in mlps) or len(global_mlp) == 0:
        raise ValueError(f"{prefix}sa_mlps entries and {prefix}global_mlp must be non-empty, got {mlps}, {global_mlp}")


def check_pair_config(config) -> None:
    """Validate what the pair models' configs (``ldp-particle``, ``allpairs``) share: the segmentation
    backbone's levels, the head's dropout and the particle count."""
    check_set_abstraction("", config.sa_centers, config.sa_radii, config.sa_neighbors, config.sa_mlps, config.global_mlp)
    n = len(config.sa_centers)
    if len(config.fp_mlps) != n + 1:
        raise ValueError(f"fp_mlps needs len(sa_centers) + 1 = {n + 1} entries, got {len(config.fp_mlps)}")
    if config.num_particles < 1:
        raise ValueError(f"num_particles must be positive, got {config.num_particles}")
    if not 0.0 <= config.dropout < 1.0:
        raise ValueError(f"dropout must be in [0, 1), got {config.dropout}")
    if config.grouping not in GROUPINGS:
        raise ValueError(f"grouping must be one of {', '.join(GROUPINGS)}, got {config.grouping!r}")
    if config.norm not in NORMS:
        raise ValueError(f"norm must be one of {NORMS}, got {config.norm!r}")


def shared_mlp(channels: Sequence[int], norm: str = "layer") -> nn.Sequential:
    """Per-point MLP applied on the last (channel) dimension.

    Each layer is ``Linear -> [LayerNorm] -> ReLU``, including the last one, as
    in PointNet++ (its outputs feed a max-pool or the next level).

    Args:
        channels: ``(c_in, c_1, ..., c_out)``, at least two entries.
        norm: ``"layer"`` (LayerNorm over channels) or ``"none"``.
    """
    if len(channels) < 2:
        raise ValueError(f"shared_mlp needs at least input and output sizes, got {tuple(channels)}")
    if norm not in NORMS:
        raise ValueError(f"norm must be one of {NORMS}, got {norm!r}")
    layers: list[nn.Module] = []
    for c_in, c_out in zip(channels[:-1], channels[1:]):
        layers.append(nn.Linear(c_in, c_out, bias=norm == "none"))
        if norm == "layer":
            layers.append(nn.LayerNorm(c_out))
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """Sample centers (FPS), group neighbours (ball query), PointNet each group.

    The input to the shared MLP for each neighbour is its offset from the center
    divided by ``radius`` (so it lies in the unit ball whatever the scale of the
    level), concatenated with the neighbour's features. Groups are max-pooled.

    Args:
        num_centers: centers to sample; clipped to the number of input points.
        radius: ball radius in metres.
        k: neighbours per ball.
        in_ch: feature channels per input point, excluding the 3 coordinates
            (0 if the points carry no features).
        mlp_channels: output sizes of the shared MLP layers.
        norm: ``"layer"`` or ``"none"``.
        grouping: how a ball picks its ``k`` points (:func:`ball_query`): ``"index"`` or ``"nearest"``.

    Shapes:
        ``forward(xyz (B, N, 3), feats (B, N, in_ch) | None)
        -> (new_xyz (B, M, 3), new_feats (B, M, mlp_channels[-1]))``
        with ``M = min(num_centers, N)``.
    """

    def __init__(
        self,
        num_centers: int,
        radius: float,
        k: int,
        in_ch: int,
        mlp_channels: Sequence[int],
        norm: str = "layer",
        grouping: str = "index",
    ) -> None:
        super().__init__()
        if grouping not in GROUPINGS:
            raise ValueError(f"grouping must be one of {', '.join(GROUPINGS)}, got {grouping!r}")
        self.grouping = grouping
        if num_centers < 1 or k < 1 or radius <= 0:
            raise ValueError(f"SetAbstraction: bad num_centers={num_centers}, k={k}, radius={radius}")
        self.num_centers = int(num_centers)
        self.radius = float(radius)
        self.k = int(k)
        self.in_ch = int(in_ch)
        self.out_channels = int(mlp_channels[-1])
        self.mlp = shared_mlp([self.in_ch + 3, *mlp_channels], norm)

    def forward(self, xyz: Tensor, feats: Tensor | None = None) -> tuple[Tensor, Tensor]:
        m = min(self.num_centers, xyz.shape[1])
        new_xyz = index_points(xyz, farthest_point_sample(xyz, m))  # (B, M, 3)
        nbr = ball_query(self.radius, self.k, xyz, new_xyz, self.grouping)  # (B, M, k)
        h = (index_points(xyz, nbr) - new_xyz.unsqueeze(2)) / self.radius  # (B, M, k, 3)
        if feats is not None:
            h = torch.cat([h, index_points(feats, nbr)], dim=-1)
        return new_xyz, self.mlp(h).amax(dim=2)

    def extra_repr(self) -> str:
        return f"num_centers={self.num_centers}, radius={self.radius}, k={self.k}, in_ch={self.in_ch}, grouping={self.grouping}"


class GlobalSetAbstraction(nn.Module):
    """Group all points around the origin into one global feature.

    The coordinates are divided by ``scale`` (metres) before the MLP so that
    they are O(1) in magnitude.

    Shapes:
        ``forward(xyz (B, N, 3), feats (B, N, in_ch) | None)
        -> (new_xyz (B, 1, 3) zeros, new_feats (B, 1, mlp_channels[-1]))``.
    """

    def __init__(self, in_ch: int, mlp_channels: Sequence[int], scale: float = 1.0, norm: str = "layer") -> None:
        super().__init__()
        if scale <= 0:
            raise ValueError(f"GlobalSetAbstraction: scale must be positive, got {scale}")
        self.in_ch = int(in_ch)
        self.scale = float(scale)
        self.out_channels = int(mlp_channels[-1])
        self.mlp = shared_mlp([self.in_ch + 3, *mlp_channels], norm)

    def forward(self, xyz: Tensor, feats: Tensor | None = None) -> tuple[Tensor, Tensor]:
        h = xyz / self.scale
        if feats is not None:
            h = torch.cat([h, feats], dim=-1)
        return xyz.new_zeros(xyz.shape[0], 1, 3), self.mlp(h).amax(dim=1, keepdim=True)

    def extra_repr(self) -> str:
        return f"in_ch={self.in_ch}, scale={self.scale}"


class FeaturePropagation(nn.Module):
    """Interpolate coarse features onto fine points, concat skip features, shared MLP.

    Interpolation uses the ``k`` (default 3) nearest coarse points with weights
    proportional to inverse squared distance, as in the PointNet++ reference
    code and PyG's ``knn_interpolate``. A single coarse point (global level) is
    broadcast to all fine points.

    Args:
        in_ch: coarse feature channels + skip (fine) feature channels.
        mlp_channels: output sizes of the shared MLP layers.
        k: neighbours for interpolation.
        norm: ``"layer"`` or ``"none"``.

    Shapes:
        ``forward(xyz (B, N, 3), xyz_coarse (B, M, 3), feats (B, N, C1) | None,
        feats_coarse (B, M, C2)) -> (B, N, mlp_channels[-1])`` where
        ``in_ch == C1 + C2``.
    """

    def __init__(self, in_ch: int, mlp_channels: Sequence[int], k: int = 3, norm: str = "layer") -> None:
        super().__init__()
        self.in_ch = int(in_ch)
        self.k = int(k)
        self.out_channels = int(mlp_channels[-1])
        self.mlp = shared_mlp([self.in_ch, *mlp_channels], norm)

    def forward(self, xyz: Tensor, xyz_coarse: Tensor, feats: Tensor | None, feats_coarse: Tensor) -> Tensor:
        batch, n, _ = xyz.shape
        m = xyz_coarse.shape[1]
        if m == 1:
            h = feats_coarse.expand(batch, n, feats_coarse.shape[-1])
        else:
            d2, nn_idx = square_distance(xyz, xyz_coarse).topk(min(self.k, m), dim=-1, largest=False)
            # The clamp turns an exact hit (a fine point that is a coarse center)
            # into a dominant but finite weight.
            w = 1.0 / d2.clamp_min(1e-10)
            w = w / w.sum(-1, keepdim=True)  # (B, N, k)
            h = interpolate(feats_coarse, nn_idx, w)
        if feats is not None:
            h = torch.cat([h, feats], dim=-1)
        return self.mlp(h)

    def extra_repr(self) -> str:
        return f"in_ch={self.in_ch}, k={self.k}"


# ------------------------------------------------------------------------ networks


class PointNet2Encoder(nn.Module):
    """SA levels followed by one global SA level.

    Args:
        in_channels: per-point input feature channels (0 for xyz only).
        sa_centers: centers per SA level, e.g. ``(128, 32)``.
        sa_radii: ball radius per SA level in metres, e.g. ``(0.05, 0.15)``.
        sa_neighbors: ball-query ``k`` per SA level.
        sa_mlps: shared-MLP output sizes per SA level.
        global_mlp: shared-MLP output sizes of the global level.
        norm: ``"layer"`` or ``"none"``.

    Shapes:
        ``forward(xyz (B, N, 3), feats (B, N, in_channels) | None)`` returns the
        list of ``(xyz, feats)`` per level, from the input (level 0, possibly
        ``feats=None``) down to the global level ``((B, 1, 3), (B, 1, global_mlp[-1]))``.
    """

    def __init__(
        self,
        in_channels: int,
        sa_centers: Sequence[int] = (128, 32),
        sa_radii: Sequence[float] = (0.05, 0.15),
        sa_neighbors: Sequence[int] = (32, 32),
        sa_mlps: Sequence[Sequence[int]] = ((32, 32, 64), (64, 64, 128)),
        global_mlp: Sequence[int] = (128, 256),
        norm: str = "layer",
        grouping: str = "index",
    ) -> None:
        super().__init__()
        lengths = {len(sa_centers), len(sa_radii), len(sa_neighbors), len(sa_mlps)}
        if len(lengths) != 1 or not sa_centers:
            raise ValueError(
                "sa_centers, sa_radii, sa_neighbors and sa_mlps must have the same non-zero length, got "
                f"{len(sa_centers)}, {len(sa_radii)}, {len(sa_neighbors)}, {len(sa_mlps)}"
            )
        self.in_channels = int(in_channels)
        self.level_channels = [self.in_channels]
        self.sa = nn.ModuleList()
        for centers, radius, k, mlp in zip(sa_centers, sa_radii, sa_neighbors, sa_mlps):
            self.sa.append(SetAbstraction(centers, radius, k, self.level_channels[-1], mlp, norm, grouping))
            self.level_channels.append(self.sa[-1].out_channels)
        # Scale global coordinates like the widest ball so they stay O(1).
        self.global_sa = GlobalSetAbstraction(self.level_channels[-1], global_mlp, scale=max(sa_radii), norm=norm)
        self.level_channels.append(self.global_sa.out_channels)
        self.out_channels = self.global_sa.out_channels

    def forward(self, xyz: Tensor, feats: Tensor | None = None) -> list[tuple[Tensor, Tensor | None]]:
        _check_input(xyz, feats, self.in_channels)
        levels: list[tuple[Tensor, Tensor | None]] = [(xyz, feats)]
        for sa in self.sa:
            levels.append(sa(*levels[-1]))
        levels.append(self.global_sa(*levels[-1]))
        return levels


def _spec(config, prefix: str, fp: bool) -> dict:
    """The backbone arguments a model config holds, as ``{prefix}sa_centers`` ... (``grouping`` and the
    FP levels only where the config has them)."""
    out = {k: getattr(config, prefix + k) for k in ("sa_centers", "sa_radii", "sa_neighbors", "sa_mlps", "global_mlp")}
    out["norm"] = config.norm
    if hasattr(config, "grouping"):
        out["grouping"] = config.grouping
    if fp:
        out["fp_mlps"] = getattr(config, prefix + "fp_mlps")
    return out


class PointNet2Seg(nn.Module):
    """Segmentation-style PointNet++: per-point features for every input point.

    Encoder as in :class:`PointNet2Encoder`; the decoder has one
    :class:`FeaturePropagation` per encoder level, coarsest first (global ->
    last SA level -> ... -> input points). The last FP level uses the input
    features as its skip connection.

    Args:
        in_channels, sa_centers, sa_radii, sa_neighbors, sa_mlps, global_mlp, norm:
            see :class:`PointNet2Encoder`.
        fp_mlps: shared-MLP output sizes per FP level, coarsest first;
            ``len(fp_mlps) == len(sa_centers) + 1``.

    Shapes:
        ``forward(xyz (B, N, 3), feats (B, N, in_channels) | None) -> (B, N, fp_mlps[-1][-1])``.
    """

    def __init__(
        self,
        in_channels: int,
        sa_centers: Sequence[int] = (128, 32),
        sa_radii: Sequence[float] = (0.05, 0.15),
        sa_neighbors: Sequence[int] = (32, 32),
        sa_mlps: Sequence[Sequence[int]] = ((32, 32, 64), (64, 64, 128)),
        global_mlp: Sequence[int] = (128, 256),
        fp_mlps: Sequence[Sequence[int]] = ((128, 128), (128, 128), (128, 128)),
        norm: str = "layer",
        grouping: str = "index",
    ) -> None:
        super().__init__()
        self.encoder = PointNet2Encoder(in_channels, sa_centers, sa_radii, sa_neighbors, sa_mlps, global_mlp, norm, grouping)
        if len(fp_mlps) != len(sa_centers) + 1:
            raise ValueError(f"need len(fp_mlps) == len(sa_centers) + 1 = {len(sa_centers) + 1}, got {len(fp_mlps)}")
        self.fp = nn.ModuleList()
        coarse_ch = self.encoder.level_channels[-1]
        for skip_ch, mlp in zip(reversed(self.encoder.level_channels[:-1]), fp_mlps):
            self.fp.append(FeaturePropagation(coarse_ch + skip_ch, mlp, norm=norm))
            coarse_ch = self.fp[-1].out_channels
        self.in_channels = self.encoder.in_channels
        self.out_channels = coarse_ch

    @classmethod
    def from_config(cls, config, in_channels: int, prefix: str = "") -> "PointNet2Seg":
        """The backbone a model config describes (its ``{prefix}sa_*``, ``global_mlp``, ``fp_mlps`` fields)."""
        return cls(in_channels, **_spec(config, prefix, fp=True))

    def forward(self, xyz: Tensor, feats: Tensor | None = None) -> Tensor:
        levels = self.encoder(xyz, feats)
        coarse_xyz, h = levels[-1]
        for fp, (fine_xyz, skip) in zip(self.fp, reversed(levels[:-1])):
            h = fp(fine_xyz, coarse_xyz, skip, h)
            coarse_xyz = fine_xyz
        return h


class PointNet2Cls(nn.Module):
    """Classification-style PointNet++: one global feature per cloud.

    Args: see :class:`PointNet2Encoder`.

    Shapes:
        ``forward(xyz (B, N, 3), feats (B, N, in_channels) | None) -> (B, global_mlp[-1])``.
    """

    def __init__(
        self,
        in_channels: int,
        sa_centers: Sequence[int] = (128, 32),
        sa_radii: Sequence[float] = (0.05, 0.15),
        sa_neighbors: Sequence[int] = (32, 32),
        sa_mlps: Sequence[Sequence[int]] = ((32, 32, 64), (64, 64, 128)),
        global_mlp: Sequence[int] = (128, 256),
        norm: str = "layer",
        grouping: str = "index",
    ) -> None:
        super().__init__()
        self.encoder = PointNet2Encoder(in_channels, sa_centers, sa_radii, sa_neighbors, sa_mlps, global_mlp, norm, grouping)
        self.in_channels = self.encoder.in_channels
        self.out_channels = self.encoder.out_channels

    @classmethod
    def from_config(cls, config, in_channels: int, prefix: str = "") -> "PointNet2Cls":
        """The encoder a model config describes (its ``{prefix}sa_*`` and ``{prefix}global_mlp`` fields)."""
        return cls(in_channels, **_spec(config, prefix, fp=False))

    def forward(self, xyz: Tensor, feats: Tensor | None = None) -> Tensor:
        return self.encoder(xyz, feats)[-1][1].squeeze(1)


def _check_input(xyz: Tensor, feats: Tensor | None, in_channels: int) -> None:
    if xyz.dim() != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"xyz must have shape (B, N, 3), got {tuple(xyz.shape)}")
    if in_channels == 0:
        if feats is not None and feats.shape[-1] != 0:
            raise ValueError(f"network built with in_channels=0 but got feats of shape {tuple(feats.shape)}")
    elif feats is None or feats.shape != (*xyz.shape[:2], in_channels):
        got = None if feats is None else tuple(feats.shape)
        raise ValueError(f"feats must have shape {(*xyz.shape[:2], in_channels)}, got {got}")
