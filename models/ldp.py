"""Local Dynamics Predictor (LDP), particle version.

Given object ``O_i`` (being retrieved along unit direction ``d``) and a
neighbour ``O_j``, each represented by ``r`` particles (farthest-point-sampled
surface points, metres, world frame), the LDP predicts the logit of
``P(O_j moves | O_i is retrieved along d)``.

Pipeline: centre both clouds at the centroid of ``O_i`` -> merge into one
``(B, 2r, 3)`` cloud whose per-point features are ``[d, 1, 0]`` on ``O_i``'s
points and ``[0, 0, 0, 0, 1]`` on ``O_j``'s -> :class:`PointNet2Seg` per-point
features -> mean over points -> MLP -> one logit.

With ``table_height`` each point also carries its height above the table top (world ``z``, the
table top is ``z = 0``, divided by 0.1 m): the centring makes the pair translation invariant, which
also hides whether a neighbour stands on the table or rests on something.

With ``context_points`` (k > 0) the cloud also holds the pair's surroundings: ``k`` points of the
other visible objects around the pair and a grid of the table top under it
(:func:`~clutterbench.models.context.context_cloud`, given to ``forward`` as ``context``), flagged ``[0, 0, 0, 0, 0, 1, 0]`` (another object) or
``[0, 0, 0, 0, 0, 0, 1]`` (the table), so the network can see what else touches the neighbour.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .context import CONTEXT_CHANNELS, context_size
from .layers import coerce_fields, mlp
from .pointnet2 import PointNet2Seg, check_pair_config, farthest_point_sample, index_points
from .registry import register_model

__all__ = ["DynamicsPredictor", "LDPParticle", "LDPParticleConfig", "ldp_loss", "ldp_particle"]

# direction (3) + one-hot source flag (is O_i, is O_j)
IN_CHANNELS = 5
# the context points' flags (another object, the table), after the pair's IN_CHANNELS
CONTEXT_FLAGS = 2
# metres: the table-height channel is z / HEIGHT_SCALE (objects are 3-20 cm)
HEIGHT_SCALE = 0.1
# the list-valued fields of the pair models' configs, with their nesting depth (JSON gives lists back)
PAIR_TUPLE_FIELDS = (("sa_centers", 1), ("sa_radii", 1), ("sa_neighbors", 1), ("sa_mlps", 2), ("global_mlp", 1),
                     ("fp_mlps", 2), ("head_hidden", 1))


@dataclass(frozen=True)
class LDPParticleConfig:
    """Hyper-parameters of :class:`LDPParticle` (JSON-serialisable via ``dataclasses.asdict``).

    Attributes:
        num_particles: ``r``, particles per object the data pipeline should
            sample (see :meth:`LDPParticle.sample_particles`). The network itself
            accepts any ``r``; SA levels clip their center counts to the cloud size.
        sa_centers: FPS centers per set-abstraction level (on the ``2r`` cloud).
        sa_radii: ball radius per level, metres (objects are 3-20 cm).
        sa_neighbors: ball-query ``k`` per level.
        sa_mlps: shared-MLP widths per level.
        global_mlp: shared-MLP widths of the global (group-all) level.
        fp_mlps: shared-MLP widths per feature-propagation level, coarsest first
            (``len(sa_centers) + 1`` entries).
        head_hidden: hidden widths of the MLP mapping the mean feature to the logit.
        dropout: dropout probability in the head (0 disables it).
        norm: ``"layer"`` (LayerNorm) or ``"none"`` in the PointNet++ MLPs.
        grouping: how a ball of the PointNet++ levels picks its points: ``"nearest"``
            (the default) or ``"index"`` (first by index, which on the concatenated pair starves
            the second object near the contact; checkpoints from before issue 14 were trained so,
            and load so).
        normalize_direction: re-normalise ``direction`` to unit length in
            ``forward`` (guards against slightly non-unit inputs).
        table_height: add each point's height above the table top (world ``z`` / 0.1 m) as one
            more input channel (issue 14; off in every checkpoint trained before it).
        context_points: ``k``, points of the pair's surroundings added to the cloud
            (:mod:`~clutterbench.models.context`; 0, the default and every checkpoint before it: none).
        context_margin: metres the pair's box grows to take in its surroundings.
    """

    num_particles: int = 256
    sa_centers: tuple[int, ...] = (128, 32)
    sa_radii: tuple[float, ...] = (0.05, 0.15)
    sa_neighbors: tuple[int, ...] = (32, 32)
    sa_mlps: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128))
    global_mlp: tuple[int, ...] = (128, 256)
    fp_mlps: tuple[tuple[int, ...], ...] = ((128, 128), (128, 128), (128, 128))
    head_hidden: tuple[int, ...] = (128, 64)
    dropout: float = 0.0
    norm: str = "layer"
    normalize_direction: bool = True
    grouping: str = "nearest"
    table_height: bool = False
    context_points: int = 0
    context_margin: float = 0.03

    def __post_init__(self) -> None:
        # frozen=True forbids normal assignment; coercion happens once, here.
        coerce_fields(self, PAIR_TUPLE_FIELDS)
        check_pair_config(self)
        if self.context_points < 0 or self.context_margin < 0:
            raise ValueError(f"context_points and context_margin must be >= 0, got {self.context_points}, "
                             f"{self.context_margin}")


def ldp_loss(logits: Tensor, labels: Tensor, pos_weight: float | Tensor | None = None) -> Tensor:
    """Mean binary cross-entropy on logits.

    Args:
        logits: ``(B,)`` raw scores from :meth:`LDPParticle.forward`.
        labels: ``(B,)`` 1 if ``O_j`` moved, else 0 (bool, int or float).
        pos_weight: optional weight of positive samples (e.g. ``#neg / #pos``)
            to counter class imbalance.

    Returns:
        Scalar loss.
    """
    labels = labels.to(dtype=logits.dtype, device=logits.device)
    if pos_weight is not None:
        pos_weight = torch.as_tensor(pos_weight, dtype=logits.dtype, device=logits.device)
    return F.binary_cross_entropy_with_logits(logits, labels, pos_weight=pos_weight)


class DynamicsPredictor(nn.Module):
    """What every ``dynamics`` model shares: ``forward(pts_i, pts_j, direction) -> logits`` is the
    subclass's; probabilities, the BCE loss and particle sampling are here."""

    ROLE = "dynamics"

    def predict_proba(self, pts_i: Tensor, pts_j: Tensor, direction: Tensor, context: Tensor | None = None) -> Tensor:
        """``(B,)`` probabilities that ``O_j`` moves; eval mode, no grad, training flag restored.
        ``context`` (a model with ``context_points`` only): ``(B, k, 4)`` context clouds."""
        was_training = self.training
        self.eval()
        try:
            with torch.no_grad():
                return torch.sigmoid(self(pts_i, pts_j, direction) if context is None else self(pts_i, pts_j, direction, context))
        finally:
            self.train(was_training)

    def pair_inputs(self, pts_i: Tensor, pts_j: Tensor, direction: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """A pair's inputs checked (``(B, r_i, 3)``, ``(B, r_j, 3)``, ``(B, 3)``, at least one particle
        each), in one floating dtype (``pts_i``'s, float32 for integer points), the direction normalised
        when the config's ``normalize_direction`` says so."""
        if pts_i.dim() != 3 or pts_i.shape[-1] != 3 or pts_j.dim() != 3 or pts_j.shape[-1] != 3:
            raise ValueError(f"pts_i, pts_j must be (B, r, 3), got {tuple(pts_i.shape)}, {tuple(pts_j.shape)}")
        batch = pts_i.shape[0]
        if pts_j.shape[0] != batch or direction.shape != (batch, 3):
            raise ValueError(
                f"batch mismatch: pts_i {tuple(pts_i.shape)}, pts_j {tuple(pts_j.shape)}, "
                f"direction {tuple(direction.shape)} (expected ({batch}, 3))"
            )
        if pts_i.shape[1] < 1 or pts_j.shape[1] < 1:
            raise ValueError(f"each object needs at least one particle, got r_i={pts_i.shape[1]}, r_j={pts_j.shape[1]}")
        dtype = pts_i.dtype if pts_i.is_floating_point() else torch.float32
        pts_i, pts_j, direction = pts_i.to(dtype), pts_j.to(dtype), direction.to(dtype)
        if self.config.normalize_direction:
            direction = F.normalize(direction, dim=-1)
        return pts_i, pts_j, direction

    @staticmethod
    def loss(logits: Tensor, labels: Tensor, pos_weight: float | Tensor | None = None) -> Tensor:
        """BCE-with-logits loss; see :func:`ldp_loss`."""
        return ldp_loss(logits, labels, pos_weight)

    def sample_particles(self, points: Tensor) -> Tensor:
        """Farthest-point-sample ``config.num_particles`` particles from each object cloud.

        Args:
            points: ``(B, N, 3)`` or ``(N, 3)`` surface points, ``N >= num_particles``.

        Returns:
            ``(B, r, 3)`` or ``(r, 3)`` particles (deterministic: FPS starts at index 0).
        """
        squeeze = points.dim() == 2
        pts = points.unsqueeze(0) if squeeze else points
        out = index_points(pts, farthest_point_sample(pts, self.config.num_particles))
        return out.squeeze(0) if squeeze else out


class PairCloudPredictor(DynamicsPredictor):
    """What the two point-cloud pair models share (``ldp-particle`` and ``allpairs``): the pair merged into
    one cloud by ``build_cloud`` (each model's own encoding, ``IN_CHANNELS`` per point), a PointNet++
    segmentation backbone, and an MLP head on the mean point feature. A subclass sets ``CONFIG`` and
    ``IN_CHANNELS`` and defines ``build_cloud(pts_i, pts_j, direction) -> (xyz, feats)``; a config with
    ``table_height`` set appends each point's height above the table top as one more channel, and one
    with ``context_points`` appends the context cloud's points, flagged."""

    CONFIG: type = None  # the model's config dataclass
    IN_CHANNELS: int = 0

    def __init__(self, config=None) -> None:
        super().__init__()
        self.config = config = config if config is not None else self.CONFIG()
        self.table_height = bool(getattr(config, "table_height", False))
        self.context_points = int(getattr(config, "context_points", 0))
        channels = self.IN_CHANNELS + int(self.table_height) + (CONTEXT_FLAGS if self.context_points else 0)
        self.backbone = PointNet2Seg.from_config(config, channels)
        self.head = mlp(self.backbone.out_channels, config.head_hidden, 1, config.dropout)

    def forward(self, pts_i: Tensor, pts_j: Tensor, direction: Tensor, context: Tensor | None = None) -> Tensor:
        """Logit that ``O_j`` moves when ``O_i`` is retrieved along ``direction``.

        Args:
            pts_i: ``(B, r, 3)`` float32 particles of ``O_i``, metres.
            pts_j: ``(B, r, 3)`` float32 particles of ``O_j``, metres, same frame.
            direction: ``(B, 3)`` unit retrieval direction of ``O_i``.
            context: ``(B, k, 4)`` context clouds (``[x, y, z, is_table]``, same frame,
                :func:`~clutterbench.models.context.context_cloud`); required exactly when the
                config has ``context_points = k``.

        Returns:
            ``(B,)`` logits (apply ``sigmoid`` for probabilities).
        """
        xyz, feats = self.build_cloud(pts_i, pts_j, direction)
        heights = [pts_i[..., 2:3], pts_j[..., 2:3]]
        if self.context_points:
            want = (xyz.shape[0], context_size(self.context_points), CONTEXT_CHANNELS)
            if context is None or tuple(context.shape) != want:
                raise ValueError(f"{self.arch} with context_points={self.context_points} needs context of shape "
                                 f"{want}, got {None if context is None else tuple(context.shape)}")
            context = context.to(xyz.dtype)
            centroid = pts_i.to(xyz.dtype).mean(dim=1, keepdim=True)
            table = context[..., 3:4]
            flags = F.pad(torch.cat([1.0 - table, table], dim=-1), (self.IN_CHANNELS, 0))  # zeros where the pair's channels are
            feats = torch.cat([F.pad(feats, (0, CONTEXT_FLAGS)), flags.to(feats.dtype)], dim=1)
            xyz = torch.cat([xyz, context[..., :3] - centroid], dim=1)
            heights.append(context[..., 2:3])
        elif context is not None:
            raise ValueError(f"{self.arch} was built without context_points; it takes no context")
        if self.table_height:  # the clouds are world-frame, the table top at z = 0
            height = torch.cat([h.to(feats.dtype) for h in heights], dim=1) / HEIGHT_SCALE
            feats = torch.cat([feats, height], dim=-1)
        per_point = self.backbone(xyz, feats)  # (B, r_i + r_j [+ k], C)
        # the pair's points only: the context informs them through the backbone's neighbourhoods
        return self.head(per_point[:, :pts_i.shape[1] + pts_j.shape[1]].mean(dim=1)).squeeze(-1)


class LDPParticle(PairCloudPredictor):
    """Particle-based Local Dynamics Predictor (architecture ``"ldp-particle"``).

    Attributes:
        config: the :class:`LDPParticleConfig` it was built from.
        arch: registry name, ``"ldp-particle"``.
    """

    arch: str = "ldp-particle"
    # At 3e-3 (the demo's rate for its compact width) Adam collapses the default width to the class
    # prior in every seed tried (dead channels from the second SA level on); 1e-3 sits near that edge
    # and 3e-4 trained best in the sweep (README.md, Training stability).
    DEFAULT_LR = 3e-4
    CARD = {"intended_use": "The paper's local dynamics predictor: for a pair of objects adjacent in the observation, "
                            "P(j moves | i is retrieved along d). The recursive broadcaster queries it level by level "
                            "from the target outwards to build the support graph.",
            "limits": "Trained on adjacent pairs only (observed points within 4 cm); its answers for far-apart pairs are "
                      "not meaningful. Particles come from a single partial view: hidden contacts are invisible to it. "
                      "Simulated piles only, of the scenarios it was trained on (above)."}
    CONFIG = LDPParticleConfig
    IN_CHANNELS = IN_CHANNELS

    def build_cloud(self, pts_i: Tensor, pts_j: Tensor, direction: Tensor) -> tuple[Tensor, Tensor]:
        """Merge the two objects into the network's input cloud.

        Args:
            pts_i: ``(B, r_i, 3)`` particles of the retrieved object, metres.
            pts_j: ``(B, r_j, 3)`` particles of the neighbour, metres (same frame).
            direction: ``(B, 3)`` retrieval direction of ``O_i`` (unit vector).

        Returns:
            ``xyz (B, r_i + r_j, 3)`` centred at the centroid of ``pts_i``, and
            ``feats (B, r_i + r_j, 5)`` = ``[d, 1, 0]`` for ``O_i``, ``[0, 0, 0, 0, 1]`` for ``O_j``.
        """
        pts_i, pts_j, direction = self.pair_inputs(pts_i, pts_j, direction)
        r_i, r_j = pts_i.shape[1], pts_j.shape[1]
        # Centring on O_i makes the prediction invariant to a common translation.
        centroid = pts_i.mean(dim=1, keepdim=True)
        xyz = torch.cat([pts_i - centroid, pts_j - centroid], dim=1)
        feat_i = torch.cat([direction, torch.ones_like(direction[:, :1]), torch.zeros_like(direction[:, :1])], -1)
        feat_j = torch.zeros_like(feat_i)
        feat_j[:, 4] = 1.0
        feats = torch.cat([feat_i.unsqueeze(1).expand(-1, r_i, -1), feat_j.unsqueeze(1).expand(-1, r_j, -1)], dim=1)
        return xyz, feats



@register_model("ldp-particle", config_cls=LDPParticleConfig)
def ldp_particle(**overrides) -> LDPParticle:
    """Factory for ``"ldp-particle"``: ``LDPParticle(LDPParticleConfig(**overrides))``."""
    return LDPParticle(LDPParticleConfig(**overrides))
