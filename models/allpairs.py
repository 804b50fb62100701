"""All-pairs dynamics predictor (the paper's "Ours w/o RB" ablation).

Without Recursive Broadcasting, one model must answer for *any* pair of visible objects, adjacent or
not, whether retrieving ``O_i`` along unit direction ``d`` moves ``O_j`` -- directly or through the
objects in between. Contract as ``ldp-particle``: ``forward(pts_i (B,r,3), pts_j (B,r,3), direction
(B,3)) -> logits (B,)``. It is trained on every visible pair (``pairs_view(adjacent_only=False)``).

Input encoding
--------------
Both particle sets (metres, world frame) are merged into one ``(B, r_i + r_j, 3)`` cloud centred at
the centroid ``c_i`` of ``O_i`` (translation invariance, as in ``ldp-particle``). For a far-apart
pair the two objects lie beyond the reach of the small set-abstraction balls, so each point also
carries the pair's relative placement explicitly; its 12 feature channels are

* ``d`` (3) on ``O_i``'s points, zeros on ``O_j``'s;
* the source flags ``[is O_i, is O_j]`` (2);
* ``(c_other - c_self) / offset_scale`` (3): the offset from the point's own object centroid to the
  other object's centroid (``c_j - c_i`` on ``O_i``, ``c_i - c_j`` on ``O_j``);
* ``|c_j - c_i| / offset_scale`` (1): the centroid distance;
* ``(p - c_self) / length_scale`` (3): the point in its own object's centroid frame, so each
  object's local shape is seen at the same scale whatever the distance between the two.

The default backbone has a third, wider SA level (radius 0.4 m) than ``ldp-particle`` so that its
balls can join objects across a scene; the global level scales coordinates by the widest radius.
Per-point features are mean-pooled and an MLP gives the logit.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .layers import coerce_fields
from .ldp import PAIR_TUPLE_FIELDS, PairCloudPredictor
from .pointnet2 import check_pair_config
from .registry import register_model

__all__ = ["IN_CHANNELS", "AllPairs", "AllPairsConfig", "allpairs"]

# direction (3) + source flags (2) + centroid offset (3) + distance (1) + point in own frame (3)
IN_CHANNELS = 12


@dataclass(frozen=True)
class AllPairsConfig:
    """Hyper-parameters of :class:`AllPairs` (JSON-serialisable via ``dataclasses.asdict``).

    Attributes:
        num_particles: ``r``, particles per object the data pipeline / evaluator should sample; the
            network accepts any ``r`` (SA levels clip their center counts to the cloud size).
        sa_centers: FPS centers per set-abstraction level (on the ``2r`` cloud).
        sa_radii: ball radius per level, metres.
        sa_neighbors: ball-query ``k`` per level.
        sa_mlps: shared-MLP widths per level.
        global_mlp: shared-MLP widths of the global (group-all) level.
        fp_mlps: shared-MLP widths per feature-propagation level, coarsest first
            (``len(sa_centers) + 1`` entries).
        head_hidden: hidden widths of the MLP mapping the mean feature to the logit.
        offset_scale: metres; divides the centroid offset / distance channels (scene scale).
        length_scale: metres; divides the point-in-own-frame channels (object scale).
        dropout: dropout probability in the head (0 disables it).
        norm: ``"layer"`` (LayerNorm) or ``"none"`` in the PointNet++ MLPs.
        grouping: how a ball of the PointNet++ levels picks its points: ``"nearest"``
            (the default) or ``"index"`` (first by index, which on the concatenated pair starves
            the second object near the contact; checkpoints from before issue 14 were trained so,
            and load so).
        normalize_direction: re-normalise ``direction`` to unit length in ``forward``.
    """

    num_particles: int = 256
    sa_centers: tuple[int, ...] = (128, 32, 8)
    sa_radii: tuple[float, ...] = (0.05, 0.15, 0.4)
    sa_neighbors: tuple[int, ...] = (32, 32, 16)
    sa_mlps: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128), (128, 128, 256))
    global_mlp: tuple[int, ...] = (256, 256)
    fp_mlps: tuple[tuple[int, ...], ...] = ((256, 128), (128, 128), (128, 128), (128, 128))
    head_hidden: tuple[int, ...] = (128, 64)
    offset_scale: float = 0.3
    length_scale: float = 0.1
    dropout: float = 0.0
    norm: str = "layer"
    normalize_direction: bool = True
    grouping: str = "nearest"

    def __post_init__(self) -> None:
        coerce_fields(self, PAIR_TUPLE_FIELDS)
        check_pair_config(self)
        if not (self.offset_scale > 0 and self.length_scale > 0):
            raise ValueError(f"offset_scale and length_scale must be positive (metres), got {self.offset_scale}, {self.length_scale}")


class AllPairs(PairCloudPredictor):
    """Any-pair dynamics predictor (architecture ``"allpairs"``, role ``dynamics``).

    Attributes:
        config: the :class:`AllPairsConfig` it was built from.
        arch: registry name, ``"allpairs"``.
    """

    arch: str = "allpairs"
    CARD = {"intended_use": "The w/o RB ablation: for any ordered pair of visible objects, P(j moves when i is retrieved "
                            "along d), directly or through other objects; the evaluator asks it for every pair on every "
                            "observation instead of broadcasting from the target.",
            "limits": "Far-apart pairs are mostly negatives, so its positives are rarer than the LDP's; indirect "
                      "motion through a chain of objects must be read from two partial point sets. Simulated piles "
                      "only, of the scenarios it was trained on (above)."}
    CONFIG = AllPairsConfig
    IN_CHANNELS = IN_CHANNELS

    def build_cloud(self, pts_i: Tensor, pts_j: Tensor, direction: Tensor) -> tuple[Tensor, Tensor]:
        """Merge the two objects into the network's input cloud (encoding in the module docstring).

        Args:
            pts_i: ``(B, r_i, 3)`` particles of the retrieved object, metres.
            pts_j: ``(B, r_j, 3)`` particles of the other object, metres, same frame.
            direction: ``(B, 3)`` retrieval direction of ``O_i`` (unit vector).

        Returns:
            ``xyz (B, r_i + r_j, 3)`` metres, centred at the centroid of ``pts_i``, and
            ``feats (B, r_i + r_j, 12)``.
        """
        pts_i, pts_j, direction = self.pair_inputs(pts_i, pts_j, direction)
        r_i, r_j = pts_i.shape[1], pts_j.shape[1]
        cfg = self.config
        c_i = pts_i.mean(dim=1, keepdim=True)  # (B, 1, 3)
        c_j = pts_j.mean(dim=1, keepdim=True)
        xyz = torch.cat([pts_i - c_i, pts_j - c_i], dim=1)

        offset = (c_j - c_i) / cfg.offset_scale  # (B, 1, 3)
        dist = offset.norm(dim=-1, keepdim=True)
        one, zero = torch.ones_like(dist), torch.zeros_like(dist)
        per_i = torch.cat([direction.unsqueeze(1), one, zero, offset, dist], dim=-1)  # (B, 1, 9)
        per_j = torch.cat([torch.zeros_like(direction).unsqueeze(1), zero, one, -offset, dist], dim=-1)
        local = torch.cat([pts_i - c_i, pts_j - c_j], dim=1) / cfg.length_scale
        per_object = torch.cat([per_i.expand(-1, r_i, -1), per_j.expand(-1, r_j, -1)], dim=1)
        return xyz, torch.cat([per_object, local], dim=-1)



@register_model("allpairs", config_cls=AllPairsConfig)
def allpairs(**overrides) -> AllPairs:
    """Factory for ``"allpairs"``: ``AllPairs(AllPairsConfig(**overrides))``."""
    return AllPairs(AllPairsConfig(**overrides))
