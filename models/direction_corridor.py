"""Corridor direction scorer (architecture ``"direction-corridor"``, role ``direction``).

A scorer over the probe grid, conditioned on the local geometry in front of the object along each
direction (issue 14: a direction model "conditioned on the local geometry above and around the
object"). Where the paper's predictor (``direction-cvae``) learns what lies in the way from a
scene-wide PointNet++ feature, this one measures it and learns how much each measurement matters.

For an object (the ``mask``'s points, centroid ``c``) and a unit direction ``d``, with the object's
own extent ``e = max (p - c).d`` in front and its radius ``r = max |(p - c) x d|`` across ``d``:

* **corridor counts**: the other objects' points ``q`` with ``e/2 < (q - c).d < e + L`` and
  ``|(q - c) x d| < r + m``, for every length ``L`` in ``lengths`` and margin ``m`` in ``margins``
  (what a retrieval along ``d`` would push first), as ``log(1 + count)``;
* **behind**: the same count for ``-d`` at the largest length and margin (what leans on the object
  from behind and would follow it);
* the object's ``e`` and ``r``, its centroid height and top above the table, and ``d`` itself.

A shared MLP maps these ``F`` numbers to one logit per direction. Trained with the listwise loss
of ``direction-cvae`` (a softmax over an object's probed directions against its scores normalised
to sum to 1); :meth:`select` scores the ``grid`` probe directions (the datasets' own; ``extra``
adds more) and, with ``up_margin`` set, prefers straight up unless another direction's logit beats
it by the margin (:class:`~clutterbench.models.direction.DirectionCVAEConfig`). No randomness: the
``generator`` and ``k`` arguments of the role contract are accepted and unused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .direction import check_scene, choose_direction, listwise_loss, masked_centroid
from .layers import coerce_fields, mlp
from .registry import register_model

__all__ = ["DirectionCorridor", "DirectionCorridorConfig", "corridor_features", "direction_corridor"]

SCORE_LOSSES = ("listwise", "log_l1")


@dataclass(frozen=True)
class DirectionCorridorConfig:
    """Hyper-parameters of :class:`DirectionCorridor` (JSON-serialisable via ``dataclasses.asdict``).

    Attributes:
        grid: probe directions :meth:`DirectionCorridor.select` scores (1 + 2k: up, k at 45 deg, k
            horizontal; the datasets probe 17).
        lengths: corridor lengths ``L`` beyond the object's front, metres.
        margins: corridor margins ``m`` added to the object's radius, metres.
        hidden: hidden widths of the scoring MLP.
        score_loss: ``"listwise"`` (default) or ``"log_l1"`` (``|log sigmoid(s) - log score|``).
        up_margin: as in ``DirectionCVAEConfig``: None, the best-scored direction; a number, straight up
            unless another direction's logit beats up's by it (the trainer fits it on validation leaves).
    """

    grid: int = 17
    lengths: tuple[float, ...] = (0.05, 0.1, 0.2)
    margins: tuple[float, ...] = (0.0, 0.01, 0.02)
    hidden: tuple[int, ...] = (64, 64)
    score_loss: str = "listwise"
    up_margin: float | None = None

    def __post_init__(self) -> None:
        coerce_fields(self, [("lengths", 1), ("margins", 1), ("hidden", 1)])
        if self.grid < 1 or (self.grid - 1) % 2:
            raise ValueError(f"grid must be 1 + 2k (up, k tilted, k horizontal), got {self.grid}")
        if not self.lengths or min(self.lengths) <= 0:
            raise ValueError(f"lengths must be positive metres, got {self.lengths}")
        if not self.margins or min(self.margins) < 0:
            raise ValueError(f"margins must be zero or positive metres, got {self.margins}")
        if self.score_loss not in SCORE_LOSSES:
            raise ValueError(f"score_loss must be one of {SCORE_LOSSES}, got {self.score_loss!r}")
        if self.up_margin is not None and not math.isfinite(self.up_margin):
            raise ValueError(f"up_margin must be a finite number or None, got {self.up_margin!r}")

    @property
    def features(self) -> int:
        return len(self.lengths) * len(self.margins) + 1 + 2 + 2 + 3


def corridor_features(points: Tensor, mask: Tensor, directions: Tensor, lengths, margins) -> Tensor:
    """The per-direction geometry of the module docstring: ``(B, q, F)`` for ``points (B, N, 3)``,
    ``mask (B, N)`` bool (the object's points) and unit ``directions (B, q, 3)``."""
    d = F.normalize(directions.to(points.dtype), dim=-1)
    c = masked_centroid(points, mask)  # (B, 3)
    rel = points - c.unsqueeze(1)  # (B, N, 3)
    along = torch.einsum("bnc,bqc->bqn", rel, d)  # (B, q, N)
    across = (rel.square().sum(-1).unsqueeze(1) - along.square()).clamp_min(0.0).sqrt()
    own = mask.unsqueeze(1)  # (B, 1, N)
    ext = torch.where(own, along, torch.full_like(along, -1e9)).amax(-1).clamp_min(0.0)  # (B, q)
    radius = torch.where(own, across, torch.zeros_like(across)).amax(-1)
    other = ~own
    feats = []
    for length in lengths:
        ahead = (along > ext.unsqueeze(-1) / 2) & (along < (ext + length).unsqueeze(-1)) & other
        for m in margins:
            feats.append((ahead & (across < (radius + m).unsqueeze(-1))).sum(-1))
    back = (along < -ext.unsqueeze(-1) / 2) & (along > -(ext + max(lengths)).unsqueeze(-1)) & other
    feats.append((back & (across < (radius + max(margins)).unsqueeze(-1))).sum(-1))
    counts = torch.log1p(torch.stack(feats, -1).to(points.dtype))
    z = points[..., 2]
    top = torch.where(mask, z, torch.full_like(z, -1e9)).amax(-1)
    height = torch.stack([c[:, 2], top], -1).unsqueeze(1).expand(-1, d.shape[1], -1)
    return torch.cat([counts, torch.stack([ext, radius], -1), height, d], -1)


class DirectionCorridor(nn.Module):
    """Per-direction corridor geometry -> a logit per direction (architecture ``"direction-corridor"``)."""

    arch: str = "direction-corridor"
    ROLE = "direction"
    CARD = {"intended_use": "The retrieval direction predictor's geometric form: scores the probe directions of an object "
                            "from how many observed points of other objects lie in the corridor it would sweep, and picks "
                            "the best (or straight up, unless another direction beats it by the calibrated up margin).",
            "limits": "Sees only the single-view cloud: what is hidden behind or under the object does not count. "
                      "Trained on the 17 probed directions of simulated piles of the scenarios it was trained on (above)."}

    def __init__(self, config: DirectionCorridorConfig | None = None) -> None:
        super().__init__()
        self.config = config = config if config is not None else DirectionCorridorConfig()
        self.norm = nn.LayerNorm(config.features)
        self.scorer = mlp(config.features, config.hidden, 1)

    def score_logits(self, points: Tensor, mask: Tensor, directions: Tensor) -> Tensor:
        """Logits ``(B, q)`` of ``directions (B, q, 3)``."""
        if directions.dim() != 3 or directions.shape[0] != points.shape[0] or directions.shape[-1] != 3:
            raise ValueError(f"directions must have shape ({points.shape[0]}, q, 3), got {tuple(directions.shape)}")
        f = corridor_features(points, mask, directions, self.config.lengths, self.config.margins)
        return self.scorer(self.norm(f)).squeeze(-1)

    def grid_directions(self, like: Tensor) -> Tensor:
        from ..common.directions import hemisphere_directions

        return torch.from_numpy(hemisphere_directions(self.config.grid)).to(device=like.device, dtype=like.dtype)

    # ------------------------------------------------------------------ role contract

    def propose(self, points: Tensor, mask: Tensor, k: int, generator: torch.Generator | None = None) -> Tensor:
        """The grid's directions ordered by score, best first, repeated to ``k`` if needed: ``(B, k, 3)``."""
        points, mask = check_scene(points, mask)
        grid = self.grid_directions(points).expand(points.shape[0], -1, -1)
        order = self.score_logits(points, mask, grid).argsort(dim=1, descending=True)
        order = order.repeat(1, -(-k // order.shape[1]))[:, :k]
        return torch.gather(grid, 1, order.unsqueeze(-1).expand(-1, -1, 3))

    def score(self, points: Tensor, mask: Tensor, directions: Tensor) -> Tensor:
        """Predicted direction scores ``(B, q)`` in (0, 1) (with the listwise loss, a ranking)."""
        points, mask = check_scene(points, mask)
        return torch.sigmoid(self.score_logits(points, mask, directions))

    def forward(self, points: Tensor, mask: Tensor, k: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        directions = self.propose(points, mask, k)
        return directions, self.score(points, mask, directions)

    @torch.no_grad()
    def candidate_logits(self, points: Tensor, mask: Tensor, k: int = 0, extra: Tensor | None = None,
                         generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """The grid (then ``extra``, then straight up when ``up_margin`` is set) and their logits."""
        points, mask = check_scene(points, mask)
        cands = self.grid_directions(points).expand(points.shape[0], -1, -1)
        if extra is not None:
            extra = extra.to(device=points.device, dtype=points.dtype)
            extra = extra.unsqueeze(0).expand(points.shape[0], -1, -1) if extra.dim() == 2 else extra
            cands = torch.cat([cands, extra], dim=1)
        if self.config.up_margin is not None:
            cands = torch.cat([cands, cands.new_tensor([0.0, 0.0, 1.0]).expand(points.shape[0], 1, 3)], dim=1)
        return cands, self.score_logits(points, mask, cands)

    @torch.no_grad()
    def select(self, points: Tensor, mask: Tensor, k: int = 0, extra: Tensor | None = None,
               generator: torch.Generator | None = None) -> Tensor:
        """The best-scored grid direction ``(B, 3)`` (first on ties; with ``up_margin``, up unless beaten by it)."""
        return choose_direction(*self.candidate_logits(points, mask, k, extra), self.config.up_margin)

    def loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        """Listwise (or log-L1) score loss on a batch of ``directions`` records: ``points (B, N, 3)``,
        ``mask (B, N)``, ``directions (B, q, 3)``, ``scores (B, q)`` in (0, 1]."""
        for key in ("points", "mask", "directions", "scores"):
            if key not in batch:
                raise ValueError(f"batch is missing {key!r}; expected points, mask, directions and scores")
        points, mask = check_scene(batch["points"], batch["mask"])
        scores = batch["scores"].to(points.dtype)
        logits = self.score_logits(points, mask, batch["directions"])
        if self.config.score_loss == "listwise":
            term = listwise_loss(logits, scores)
        else:
            term = (F.logsigmoid(logits) - torch.log(scores.clamp_min(1e-6))).abs().mean()
        score_l1 = (torch.sigmoid(logits) - scores).abs().mean()
        return term, {"score_loss": term.detach(), "score_l1": score_l1.detach()}


@register_model("direction-corridor", config_cls=DirectionCorridorConfig)
def direction_corridor(**overrides) -> DirectionCorridor:
    """Factory for ``"direction-corridor"``: ``DirectionCorridor(DirectionCorridorConfig(**overrides))``."""
    return DirectionCorridor(DirectionCorridorConfig(**overrides))
