"""RD-GNN baseline (Huang et al. 2023, "Planning for multi-object manipulation with graph neural
network relational classifiers"): a GNN over object nodes that classifies every ordered pair.

Role ``graph``: ``forward(points (B,N,3), labels (B,N) long, n_objects (B,) long) -> logits (B,n,n)``
with ``n = max(n_objects)``; ``logits[b, i, j]`` is the logit that retrieving object ``i`` moves
object ``j`` (``i`` supports ``j``).

Pipeline
--------
1. **Per-object points.** Object ``k`` of item ``b`` owns the points with ``labels[b] == k``
   (``0 <= k < n_objects[b]``; negative labels are padding and ignored). Each object's points are
   reduced to ``points_per_object`` points by *strided selection in index order* (the ``m``-th pick
   is the object's point of rank ``floor((m + 1/2) * count / P)``; points repeat when ``count < P``),
   which is deterministic and independent of the object's id.
2. **Node features.** A shared PointNet (``shared_mlp`` on ``(p - c) / length_scale``, max-pooled)
   plus 8 geometric numbers: centroid relative to the mean of the visible objects' centroids (3),
   centroid height above the lowest scene point (1), axis-aligned extents (3), share of the scene's
   points (1); all lengths divided by ``length_scale``. A node MLP maps them to ``hidden``. Objects
   with no points (fully occluded) get a learned "unseen" embedding instead, and still get a row and
   a column of the output.
3. **Graph.** Per scene a fully connected directed graph on its ``n_objects[b]`` nodes (no self
   loops), all scenes in one PyG :class:`~torch_geometric.data.Batch` (nodes laid out densely,
   ``b * n + k``; padded nodes are isolated). Edge features of ``i -> j`` (11): centroid offset
   ``c_j - c_i`` (3) and its norm (1), per-axis box gap ``max(lo_j - hi_i, lo_i - hi_j)`` (3,
   negative = overlap), vertical gaps ``lo_j,z - hi_i,z`` and ``lo_i,z - hi_j,z`` (2), all divided
   by ``length_scale`` and zero when an end is unseen, and the flags ``[i unseen, j unseen]`` (2).
4. **Message passing.** ``layers`` x (``TransformerConv`` or ``GATv2Conv`` with edge features,
   residual + LayerNorm, feed-forward residual + LayerNorm).
5. **Edge classifier.** An MLP on ``[h_i, h_j, e_ij]`` gives one logit per ordered pair.

The node encoder is shared and the edge MLP is applied pairwise, so relabelling the objects
permutes the output matrix accordingly (permutation equivariance). Entries with ``i == j`` or beyond
an item's ``n_objects`` are set to :data:`INVALID_LOGIT` and ignored by :meth:`RDGNN.loss`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch_geometric.data import Batch
from torch_geometric.nn import GATv2Conv, TransformerConv

from .layers import mlp
from .pointnet2 import shared_mlp
from .registry import register_model

__all__ = ["EDGE_DIM", "GEOM_DIM", "INVALID_LOGIT", "RDGNN", "RDGNNConfig", "rd_gnn", "relation_mask"]

GEOM_DIM = 8
EDGE_DIM = 11
INVALID_LOGIT = -100.0
CONVS = ("transformer", "gatv2")


@dataclass(frozen=True)
class RDGNNConfig:
    """Hyper-parameters of :class:`RDGNN` (JSON-serialisable via ``dataclasses.asdict``).

    Attributes:
        points_per_object: points kept per object (strided selection) for the node PointNet.
        point_mlp: widths of the shared per-point MLP of the node PointNet.
        hidden: node embedding width; must be divisible by ``heads``.
        layers: message-passing layers.
        heads: attention heads per layer (each ``hidden // heads`` wide, concatenated).
        conv: ``"transformer"`` (``TransformerConv``) or ``"gatv2"`` (``GATv2Conv``).
        edge_hidden: hidden widths of the edge classifier MLP.
        length_scale: metres; all lengths are divided by it (objects are 3-20 cm).
        dropout: dropout in the message-passing and edge MLPs (0 disables it).
    """

    points_per_object: int = 64
    point_mlp: tuple[int, ...] = (64, 128)
    hidden: int = 128
    layers: int = 3
    heads: int = 4
    conv: str = "transformer"
    edge_hidden: tuple[int, ...] = (128, 64)
    length_scale: float = 0.1
    dropout: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_mlp", tuple(int(c) for c in self.point_mlp))
        object.__setattr__(self, "edge_hidden", tuple(int(c) for c in self.edge_hidden))
        if self.points_per_object < 1:
            raise ValueError(f"points_per_object must be positive, got {self.points_per_object}")
        if not self.point_mlp or min(self.point_mlp) < 1:
            raise ValueError(f"point_mlp must be a non-empty tuple of positive widths, got {self.point_mlp}")
        if min(self.edge_hidden, default=1) < 1:
            raise ValueError(f"edge_hidden widths must be positive, got {self.edge_hidden}")
        if self.heads < 1 or self.hidden < 1 or self.hidden % self.heads:
            raise ValueError(f"hidden ({self.hidden}) must be a positive multiple of heads ({self.heads})")
        if self.layers < 0:
            raise ValueError(f"layers must be non-negative, got {self.layers}")
        if self.conv not in CONVS:
            raise ValueError(f"conv must be one of {CONVS}, got {self.conv!r}")
        if not self.length_scale > 0:
            raise ValueError(f"length_scale must be positive (metres), got {self.length_scale}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")


def relation_mask(n_objects: Tensor, n: int | None = None) -> Tensor:
    """``(B, n, n)`` bool, True where ``i != j`` and both ``i, j < n_objects[b]`` (the scored entries)."""
    n = int(n_objects.max()) if n is None else n
    ar = torch.arange(n, device=n_objects.device)
    valid = ar.unsqueeze(0) < n_objects.unsqueeze(1)  # (B, n)
    return valid.unsqueeze(2) & valid.unsqueeze(1) & ~torch.eye(n, dtype=torch.bool, device=n_objects.device)


class _MPLayer(nn.Module):
    """One message-passing block: attention conv with edge features, then a feed-forward, both residual + LayerNorm."""

    def __init__(self, config: RDGNNConfig) -> None:
        super().__init__()
        h, heads = config.hidden, config.heads
        if config.conv == "transformer":
            self.conv = TransformerConv(h, h // heads, heads=heads, edge_dim=EDGE_DIM, concat=True, root_weight=True)
        else:
            self.conv = GATv2Conv(h, h // heads, heads=heads, edge_dim=EDGE_DIM, concat=True, add_self_loops=False)
        self.norm1 = nn.LayerNorm(h)
        self.ffn = nn.Sequential(nn.Linear(h, 2 * h), nn.ReLU(inplace=True), nn.Dropout(config.dropout), nn.Linear(2 * h, h))
        self.norm2 = nn.LayerNorm(h)
        self.dropout = nn.Dropout(config.dropout)

    def forward(self, x: Tensor, edge_index: Tensor, edge_attr: Tensor) -> Tensor:
        x = self.norm1(x + self.dropout(self.conv(x, edge_index, edge_attr)))
        return self.norm2(x + self.dropout(self.ffn(x)))


class RDGNN(nn.Module):
    """Relational-classifier GNN baseline (architecture ``"rd-gnn"``, role ``graph``).

    Attributes:
        config: the :class:`RDGNNConfig` it was built from.
        arch: registry name, ``"rd-gnn"``.
    """

    arch: str = "rd-gnn"
    ROLE = "graph"
    CARD = {"intended_use": "RD-GNN baseline: predicts every pairwise support relation of an observed scene at once "
                            "(i supports j: retrieving i along its best direction moves j); the evaluator plans from the "
                            "predicted graph.",
            "limits": "Has no direction model (the evaluator retrieves straight up); trained on whole scenes, so a few "
                      "dozen clutters give few distinct graphs. Simulated piles only, of the scenarios it was trained on (above)."}

    def __init__(self, config: RDGNNConfig | None = None) -> None:
        super().__init__()
        self.config = config = config if config is not None else RDGNNConfig()
        self.point_net = shared_mlp([3, *config.point_mlp], norm="layer")
        self.node_mlp = nn.Sequential(
            nn.Linear(config.point_mlp[-1] + GEOM_DIM, config.hidden), nn.ReLU(inplace=True),
            nn.Linear(config.hidden, config.hidden), nn.LayerNorm(config.hidden),
        )
        self.unseen = nn.Parameter(torch.randn(config.hidden) * 0.1)
        self.layers = nn.ModuleList(_MPLayer(config) for _ in range(config.layers))
        self.edge_mlp = mlp(2 * config.hidden + EDGE_DIM, config.edge_hidden, 1, config.dropout)

    # ------------------------------------------------------------------ inputs

    @staticmethod
    def _check(points: Tensor, labels: Tensor, n_objects: Tensor | int) -> tuple[Tensor, Tensor, Tensor]:
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        batch, num = points.shape[:2]
        if labels.shape != (batch, num):
            raise ValueError(f"labels must be (B, N) = {(batch, num)} like points, got {tuple(labels.shape)}")
        if labels.is_floating_point() or labels.dtype == torch.bool:
            raise ValueError(f"labels must be an integer tensor, got dtype {labels.dtype}")
        n_objects = torch.as_tensor(n_objects, device=points.device).long().reshape(-1)
        if n_objects.numel() == 1 and batch != 1:
            n_objects = n_objects.expand(batch)
        if n_objects.shape != (batch,):
            raise ValueError(f"n_objects must be (B,) = ({batch},), got {tuple(n_objects.shape)}")
        if batch == 0 or num == 0:
            raise ValueError(f"need at least one scene and one point, got points of shape {tuple(points.shape)}")
        if (n_objects < 1).any():
            raise ValueError(f"n_objects must be >= 1, got {n_objects.tolist()}")
        labels = labels.long()
        too_big = labels >= n_objects.unsqueeze(1)
        if too_big.any():
            b = int(too_big.any(1).nonzero()[0])
            raise ValueError(f"labels of item {b} reach {int(labels[b].max())} but n_objects[{b}] = {int(n_objects[b])}; "
                             "object labels must lie in [0, n_objects) (negative = padding)")
        return points.float(), labels, n_objects

    def object_inputs(self, points: Tensor, labels: Tensor, n_objects: Tensor) -> dict[str, Tensor]:
        """Per-object point subsets and geometry of a validated batch (see the module docstring).

        Args:
            points: ``(B, N, 3)`` float, metres.
            labels: ``(B, N)`` long object ids, negative for padding.
            n_objects: ``(B,)`` long.

        Returns:
            dict with ``local (B, n, P, 3)`` subsampled points minus their centroid, metres;
            ``centroid``, ``lo``, ``hi`` ``(B, n, 3)`` metres (zeros for unseen objects);
            ``count (B, n)`` points per object; ``seen (B, n)`` bool; ``geom (B, n, 8)`` node geometry.
        """
        cfg = self.config
        batch, num = labels.shape
        n = int(n_objects.max())
        p = cfg.points_per_object
        # Padding points go to a dump slot n; everything below is O(B * N), never O(B * n * N).
        slot = torch.where(labels >= 0, labels, torch.full_like(labels, n))
        count = torch.zeros(batch, n + 1, dtype=torch.long, device=points.device)
        count.scatter_add_(1, slot, torch.ones_like(slot))
        count = count[:, :n]  # (B, n)
        seen = count > 0
        countf = count.to(points.dtype)

        # Strided selection: a stable sort by label puts each object's points in one run, in index
        # order; the m-th pick is the run's element of rank floor((m + 1/2) * count / P).
        order = torch.sort(slot, dim=1, stable=True).indices  # (B, N)
        start = count.cumsum(1) - count  # (B, n) run starts
        ranks = ((torch.arange(p, device=points.device, dtype=torch.float64) + 0.5) / p).view(1, 1, p) * count.unsqueeze(-1)
        pos = (start.unsqueeze(-1) + ranks.floor().long()).clamp_max(num - 1)  # (B, n, P)
        pick = order.gather(1, pos.reshape(batch, -1))
        sub = points.gather(1, pick.unsqueeze(-1).expand(-1, -1, 3)).reshape(batch, n, p, 3)

        index3 = slot.unsqueeze(-1).expand(-1, -1, 3)
        sums = points.new_zeros(batch, n + 1, 3).scatter_add_(1, index3, points)[:, :n]
        centroid = sums / countf.clamp_min(1.0).unsqueeze(-1)  # zeros for unseen objects
        # include_self=False: slots that receive no point keep their initial 0 (unseen objects).
        lo = points.new_zeros(batch, n + 1, 3).scatter_reduce_(1, index3, points, "amin", include_self=False)[:, :n]
        hi = points.new_zeros(batch, n + 1, 3).scatter_reduce_(1, index3, points, "amax", include_self=False)[:, :n]
        local = (sub - centroid.unsqueeze(2)) * seen.view(batch, n, 1, 1)

        s = cfg.length_scale
        n_seen = seen.sum(1, keepdim=True).clamp_min(1).to(points.dtype)  # (B, 1)
        scene_center = centroid.sum(1) / n_seen  # (B, 3) mean of the visible objects' centroids
        valid_pts = (labels >= 0).unsqueeze(-1)
        inf = torch.tensor(float("inf"), dtype=points.dtype, device=points.device)
        z_min = torch.where(valid_pts[..., 0], points[..., 2], inf).amin(dim=1)  # (B,)
        z_min = torch.where(torch.isfinite(z_min), z_min, torch.zeros_like(z_min))
        share = countf / valid_pts.sum(1).clamp_min(1).to(points.dtype)  # (B, n)
        geom = torch.cat([
            (centroid - scene_center.unsqueeze(1)) / s,
            (centroid[..., 2:] - z_min.view(-1, 1, 1)) / s,
            (hi - lo) / s,
            share.unsqueeze(-1),
        ], dim=-1) * seen.unsqueeze(-1)
        return {"local": local, "centroid": centroid, "lo": lo, "hi": hi, "count": count, "seen": seen, "geom": geom}

    def edge_features(self, obj: dict[str, Tensor]) -> Tensor:
        """``(B, n, n, 11)`` features of every ordered pair ``i -> j`` (layout in the module docstring)."""
        s = self.config.length_scale
        c, lo, hi, seen = obj["centroid"], obj["lo"], obj["hi"], obj["seen"]
        dc = (c.unsqueeze(1) - c.unsqueeze(2)) / s  # [b, i, j] = c_j - c_i
        gap = torch.maximum(lo.unsqueeze(1) - hi.unsqueeze(2), lo.unsqueeze(2) - hi.unsqueeze(1)) / s
        above = (lo[..., 2].unsqueeze(1) - hi[..., 2].unsqueeze(2)) / s  # lo_j,z - hi_i,z
        below = (lo[..., 2].unsqueeze(2) - hi[..., 2].unsqueeze(1)) / s  # lo_i,z - hi_j,z
        both = (seen.unsqueeze(2) & seen.unsqueeze(1)).unsqueeze(-1).to(c.dtype)
        geo = torch.cat([dc, dc.norm(dim=-1, keepdim=True), gap, above.unsqueeze(-1), below.unsqueeze(-1)], -1) * both
        n = c.shape[1]
        unseen = (~seen).to(c.dtype)
        flags = torch.stack([unseen.unsqueeze(2).expand(-1, -1, n), unseen.unsqueeze(1).expand(-1, n, -1)], dim=-1)
        return torch.cat([geo, flags], dim=-1)

    def build_graph(self, x: Tensor, edge_attr: Tensor, n_objects: Tensor) -> Batch:
        """The fully connected directed graphs of all scenes as one PyG ``Batch``.

        Args:
            x: ``(B, n, H)`` node embeddings (padded nodes included, they stay isolated).
            edge_attr: ``(B, n, n, E)`` features of every ordered pair.
            n_objects: ``(B,)``.

        Returns:
            ``Batch`` with ``x (B*n, H)``, ``edge_index (2, M)`` (source ``b*n+i`` -> target ``b*n+j``
            for every valid ``i != j``), ``edge_attr (M, E)``, ``batch`` and ``ptr``.
        """
        batch, n = x.shape[:2]
        b, i, j = relation_mask(n_objects, n).nonzero(as_tuple=True)
        edge_index = torch.stack([b * n + i, b * n + j])
        graph_of = torch.arange(batch, device=x.device).repeat_interleave(n)
        ptr = torch.arange(batch + 1, device=x.device) * n
        return Batch(x=x.reshape(batch * n, -1), edge_index=edge_index, edge_attr=edge_attr[b, i, j], batch=graph_of, ptr=ptr)

    # ------------------------------------------------------------------ model

    def forward(self, points: Tensor, labels: Tensor, n_objects: Tensor) -> Tensor:
        """Support-relation logits of every ordered object pair.

        Args:
            points: ``(B, N, 3)`` float scene points, metres, world frame (z up).
            labels: ``(B, N)`` integer object id per point in ``[0, n_objects[b])``; negative = padding.
            n_objects: ``(B,)`` integer objects per scene (``>= 1``), including occluded ones.

        Returns:
            ``(B, n, n)`` logits, ``n = max(n_objects)``; ``[b, i, j]`` = retrieving ``i`` moves ``j``.
            Entries with ``i == j`` or ``i, j >= n_objects[b]`` are :data:`INVALID_LOGIT`.
        """
        points, labels, n_objects = self._check(points, labels, n_objects)
        obj = self.object_inputs(points, labels, n_objects)
        batch, n = obj["seen"].shape
        s = self.config.length_scale
        feat = self.point_net(obj["local"] / s).amax(dim=2)  # (B, n, C)
        h = self.node_mlp(torch.cat([feat, obj["geom"]], dim=-1))
        h = torch.where(obj["seen"].unsqueeze(-1), h, self.unseen.to(h.dtype).expand_as(h))
        edge_attr = self.edge_features(obj)
        graph = self.build_graph(h, edge_attr, n_objects)
        x = graph.x
        for layer in self.layers:
            x = layer(x, graph.edge_index, graph.edge_attr)
        h = x.reshape(batch, n, -1)
        pair = torch.cat([h.unsqueeze(2).expand(-1, -1, n, -1), h.unsqueeze(1).expand(-1, n, -1, -1), edge_attr], dim=-1)
        logits = self.edge_mlp(pair).squeeze(-1)
        return logits.masked_fill(~relation_mask(n_objects, n), INVALID_LOGIT)

    def predict_proba(self, points: Tensor, labels: Tensor, n_objects: Tensor) -> Tensor:
        """``(B, n, n)`` probabilities (0 on ignored entries); eval mode, no grad, training flag restored."""
        was_training = self.training
        self.eval()
        try:
            with torch.no_grad():
                return torch.sigmoid(self(points, labels, n_objects))
        finally:
            self.train(was_training)

    @staticmethod
    def loss(logits: Tensor, target: Tensor, n_objects: Tensor, pos_weight: float | Tensor | None = None) -> Tensor:
        """Mean BCE-with-logits over the scored entries (``i != j``, both ``< n_objects[b]``).

        Args:
            logits: ``(B, n, n)`` from :meth:`forward`.
            target: ``(B, n, n)`` float/bool/int in ``{0, 1}``; ignored entries may hold anything finite.
            n_objects: ``(B,)`` objects per scene, ``max(n_objects) <= n``.
            pos_weight: optional weight of the positive entries (e.g. ``#neg / #pos``).

        Returns:
            Scalar loss (0, still differentiable, when no entry is scored).
        """
        if logits.dim() != 3 or logits.shape[1] != logits.shape[2]:
            raise ValueError(f"logits must be (B, n, n), got {tuple(logits.shape)}")
        if target.shape != logits.shape:
            raise ValueError(f"target shape {tuple(target.shape)} does not match logits {tuple(logits.shape)}")
        n_objects = torch.as_tensor(n_objects, device=logits.device).long().reshape(-1)
        if n_objects.shape != (logits.shape[0],):
            raise ValueError(f"n_objects must be (B,) = ({logits.shape[0]},), got {tuple(n_objects.shape)}")
        if int(n_objects.max()) > logits.shape[1]:
            raise ValueError(f"n_objects reaches {int(n_objects.max())} but logits are only {logits.shape[1]} wide")
        mask = relation_mask(n_objects, logits.shape[1])
        target = target.to(dtype=logits.dtype, device=logits.device)
        if pos_weight is not None:
            pos_weight = torch.as_tensor(pos_weight, dtype=logits.dtype, device=logits.device)
        per = F.binary_cross_entropy_with_logits(logits, torch.where(mask, target, torch.zeros_like(target)),
                                                 pos_weight=pos_weight, reduction="none")
        per = torch.where(mask, per, torch.zeros_like(per))
        return per.sum() / mask.sum().clamp_min(1)


@register_model("rd-gnn", config_cls=RDGNNConfig)
def rd_gnn(**overrides) -> RDGNN:
    """Factory for ``"rd-gnn"``: ``RDGNN(RDGNNConfig(**overrides))``."""
    return RDGNN(RDGNNConfig(**overrides))
