"""Local Dynamics Predictor on an object-level representation (the paper's "Ours w/o PR" ablation).

Same question and contract as ``ldp-particle``: given the particles of ``O_i`` (retrieved along unit
direction ``d``) and of an adjacent ``O_j``, predict the logit of ``P(O_j moves | O_i retrieved along
d)``. The difference is the representation: instead of letting a PointNet++ look at the particles,
each object is first reduced to a fixed, *non-learned* object-level descriptor, so all particle detail
beyond position, box and second moments is thrown away (the object-level representation the paper
compares against, after Chen et al. 2023).

Descriptor of one object (particles ``X``, ``r x 3`` metres, centroid ``c``; ``s`` =
``config.length_scale`` metres), 15 numbers, all invariant to the order of the particles:

* ``(min(X) - c) / s`` and ``(max(X) - c) / s``: the axis-aligned bounding box around the centroid
  (6; extents and asymmetry);
* ``cov(X) / trace(cov(X))``, upper triangle ``[xx, yy, zz, xy, xz, yz]``: a dimensionless shape /
  orientation tensor (6; encodes the principal axes without their sign ambiguity);
* ``sqrt(eig(cov(X))) / s`` sorted descending: principal standard deviations (3; size).

Pair input of the MLP (42 numbers): ``[desc_i, desc_j, (c_j - c_i) / s, (lo_j - hi_i) / s,
(lo_i - hi_j) / s, d]`` where ``lo``/``hi`` are the absolute box corners, so the two box-gap terms
(3 each) say per axis whether and by how much the boxes overlap. Everything is relative, so the
prediction is invariant to a common translation of both objects. With ``table_height`` the input
also has both boxes' bottom and top heights above the table top, ``[lo_i.z, hi_i.z, lo_j.z, hi_j.z] / s``
(46 numbers): whether a neighbour stands on the table is what the relative features hide. With
``swept_features`` it also has ``O_j``'s place in the corridor ``O_i`` sweeps along ``d`` (7 numbers,
``swept_descriptor``): a box descriptor says where the neighbour is, not whether it is in the way.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .layers import mlp
from .ldp import DynamicsPredictor
from .registry import register_model

__all__ = ["DESCRIPTOR_DIM", "PAIR_DIM", "LDPObject", "LDPObjectConfig", "ldp_object", "object_descriptor",
           "swept_descriptor"]

DESCRIPTOR_DIM = 15
# desc_i, desc_j, centroid offset (3), two box gaps (3 + 3), direction (3)
PAIR_DIM = 2 * DESCRIPTOR_DIM + 3 + 6 + 3
# bottom and top heights of both boxes above the table top (the ``table_height`` option)
HEIGHT_DIM = 4
# O_j in the corridor O_i sweeps along d (the ``swept_features`` option, ``swept_descriptor``)
SWEPT_DIM = 7


@dataclass(frozen=True)
class LDPObjectConfig:
    """Hyper-parameters of :class:`LDPObject` (JSON-serialisable via ``dataclasses.asdict``).

    Attributes:
        num_particles: ``r``, particles per object the data pipeline / evaluator should sample
            (see :meth:`LDPObject.sample_particles`); the network accepts any ``r >= 1``.
        length_scale: metres; lengths are divided by it so that inputs are O(1) (objects are 3-20 cm).
        hidden: hidden widths of the MLP over the pair input.
        dropout: dropout probability after each hidden layer (0 disables it).
        normalize_direction: re-normalise ``direction`` to unit length in ``forward``.
        table_height: add the boxes' heights above the table top (world ``z``, table top at 0) to
            the input (issue 14; off in every checkpoint trained before it).
        swept_features: add where ``O_j`` lies in the corridor ``O_i`` sweeps along ``d``
            (:func:`swept_descriptor`; issue 14; off in every checkpoint trained before it).
    """

    num_particles: int = 256
    length_scale: float = 0.1
    hidden: tuple[int, ...] = (256, 256, 128)
    dropout: float = 0.0
    normalize_direction: bool = True
    table_height: bool = False
    swept_features: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.num_particles < 1:
            raise ValueError(f"num_particles must be positive, got {self.num_particles}")
        if not self.length_scale > 0:
            raise ValueError(f"length_scale must be positive (metres), got {self.length_scale}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must be a non-empty tuple of positive widths, got {self.hidden}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")


def object_descriptor(pts: Tensor, length_scale: float) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Object-level descriptor of each cloud (see the module docstring).

    Args:
        pts: ``(B, r, 3)`` particles, metres, ``r >= 1``.
        length_scale: metres.

    Returns:
        ``desc (B, 15)``, ``centroid (B, 3)``, ``lo (B, 3)`` and ``hi (B, 3)`` (absolute box
        corners, metres).
    """
    centroid = pts.mean(dim=1)
    lo, hi = pts.amin(dim=1), pts.amax(dim=1)
    dev = pts - centroid.unsqueeze(1)
    cov = dev.transpose(1, 2) @ dev / pts.shape[1]  # (B, 3, 3), m^2
    trace = cov.diagonal(dim1=-2, dim2=-1).sum(-1, keepdim=True).clamp_min(1e-12)
    rows, cols = (0, 1, 2, 0, 0, 1), (0, 1, 2, 1, 2, 2)
    shape = cov[:, rows, cols] / trace
    # eigvalsh is ascending; a symmetric 3x3 is always well posed (degenerate clouds give zeros).
    principal = torch.linalg.eigvalsh(cov).clamp_min(1e-12).sqrt().flip(-1)  # floor keeps sqrt differentiable
    desc = torch.cat([(lo - centroid) / length_scale, (hi - centroid) / length_scale, shape,
                      principal / length_scale], dim=-1)
    return desc, centroid, lo, hi


def swept_descriptor(pts_i: Tensor, pts_j: Tensor, direction: Tensor, length_scale: float) -> Tensor:
    """Where ``O_j`` lies in the corridor that ``O_i`` sweeps when pulled along ``direction``.

    With ``a(p) = (p - c_i) . d`` (along the pull, from ``O_i``'s centroid) and ``q(p)`` the distance
    of ``p`` from the pull's axis, the 7 numbers are: ``min, mean, max`` of ``a`` over ``O_j``,
    ``min`` of ``q`` over ``O_j``, ``O_i``'s corridor radius ``R = max q`` and front ``max a`` over
    ``O_i`` (lengths divided by ``length_scale``), and the share of ``O_j``'s points in the corridor
    ahead (``q < R`` and ``a > 0``).

    Args:
        pts_i, pts_j: ``(B, r, 3)`` particles, metres, same frame.
        direction: ``(B, 3)`` unit pull direction of ``O_i``.
        length_scale: metres.

    Returns:
        ``(B, 7)`` features.
    """
    c_i = pts_i.mean(dim=1, keepdim=True)
    d = direction.unsqueeze(1)

    def along_and_off_axis(pts: Tensor) -> tuple[Tensor, Tensor]:
        rel = pts - c_i
        along = (rel * d).sum(-1)
        return along, (rel - along.unsqueeze(-1) * d).norm(dim=-1)

    a_i, q_i = along_and_off_axis(pts_i)
    a_j, q_j = along_and_off_axis(pts_j)
    radius = q_i.amax(dim=1)
    ahead = ((q_j < radius.unsqueeze(1)) & (a_j > 0)).to(pts_i.dtype).mean(dim=1)
    lengths = torch.stack([a_j.amin(1), a_j.mean(1), a_j.amax(1), q_j.amin(1), radius, a_i.amax(1)], dim=-1)
    return torch.cat([lengths / length_scale, ahead.unsqueeze(-1)], dim=-1)


class LDPObject(DynamicsPredictor):
    """Object-level Local Dynamics Predictor (architecture ``"ldp-object"``, role ``dynamics``).

    Attributes:
        config: the :class:`LDPObjectConfig` it was built from.
        arch: registry name, ``"ldp-object"``.
    """

    arch: str = "ldp-object"
    CARD = {"intended_use": "The w/o PR ablation: the local dynamics predictor on object-level features (a box and "
                            "covariance descriptor per object, no particles); queried by the recursive solver exactly "
                            "like ldp-particle.",
            "limits": "Sees each object's extent and pose only, so shape details (rims, concavities, contact "
                      "patches) are invisible to it. Trained on adjacent pairs of simulated piles of the scenarios it was trained on (above)."}

    def __init__(self, config: LDPObjectConfig | None = None) -> None:
        super().__init__()
        self.config = config = config if config is not None else LDPObjectConfig()
        width = PAIR_DIM + HEIGHT_DIM * int(config.table_height) + SWEPT_DIM * int(config.swept_features)
        self.mlp = mlp(width, config.hidden, 1, config.dropout)

    def pair_features(self, pts_i: Tensor, pts_j: Tensor, direction: Tensor) -> Tensor:
        """The MLP input: descriptors of both objects, their relative placement and ``d``.

        Args:
            pts_i: ``(B, r_i, 3)`` particles of the retrieved object, metres.
            pts_j: ``(B, r_j, 3)`` particles of the neighbour, metres, same frame.
            direction: ``(B, 3)`` retrieval direction of ``O_i`` (unit vector).

        Returns:
            ``(B, 42)`` float features, 4 more with ``table_height`` and 7 more with ``swept_features``
            (layout in the module docstring).
        """
        pts_i, pts_j, direction = self.pair_inputs(pts_i, pts_j, direction)
        s = self.config.length_scale
        desc_i, c_i, lo_i, hi_i = object_descriptor(pts_i, s)
        desc_j, c_j, lo_j, hi_j = object_descriptor(pts_j, s)
        parts = [desc_i, desc_j, (c_j - c_i) / s, (lo_j - hi_i) / s, (lo_i - hi_j) / s, direction]
        if self.config.table_height:
            parts.append(torch.stack([lo_i[:, 2], hi_i[:, 2], lo_j[:, 2], hi_j[:, 2]], dim=-1) / s)
        if self.config.swept_features:
            parts.append(swept_descriptor(pts_i, pts_j, direction, s))
        return torch.cat(parts, dim=-1)

    def forward(self, pts_i: Tensor, pts_j: Tensor, direction: Tensor) -> Tensor:
        """Logit that ``O_j`` moves when ``O_i`` is retrieved along ``direction``.

        Args:
            pts_i: ``(B, r, 3)`` float particles of ``O_i``, metres.
            pts_j: ``(B, r, 3)`` float particles of ``O_j``, metres, same frame.
            direction: ``(B, 3)`` unit retrieval direction of ``O_i``.

        Returns:
            ``(B,)`` logits (apply ``sigmoid`` for probabilities).
        """
        return self.mlp(self.pair_features(pts_i, pts_j, direction)).squeeze(-1)



@register_model("ldp-object", config_cls=LDPObjectConfig)
def ldp_object(**overrides) -> LDPObject:
    """Factory for ``"ldp-object"``: ``LDPObject(LDPObjectConfig(**overrides))``."""
    return LDPObject(LDPObjectConfig(**overrides))
