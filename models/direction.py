"""Retrieval Direction Predictor (architecture ``"direction-cvae"``, role ``direction``).

The paper's *Direction Proposal Module* (a cVAE over good retrieval directions) and *Direction
Scoring Module* (an MLP predicting the direction score), both conditioned on the target object
``O_i`` and the scene ``S``.

Conditioning feature ``c = [f_O, f_S]``:

* ``f_S``: :class:`PointNet2Cls` over the whole scene, with the target mask as one extra input
  channel (1 on the target's points, 0 elsewhere). Coordinates are shifted so that the target's
  centroid is at ``x = y = 0``; ``z`` is kept (the table is at ``z = 0``, world frame, z up), so the
  feature is invariant to horizontal translations but still knows how high the target sits.
* ``f_O``: a second :class:`PointNet2Cls` over ``object_points`` farthest-point-sampled points of
  the target alone, centred at its centroid (``object_points = 0`` drops it and ``c = f_S``).

cVAE over unit directions ``d`` (upper hemisphere, ``d_z >= 0``):

* encoder ``q(z | d, c)``: MLP on ``[d, c]`` -> mean and log-variance of a ``latent_dim`` Gaussian;
* decoder ``p(d | z, c)``: MLP on ``[z, c]`` -> ``v`` (3), then ``d = normalize(v)`` with
  ``d_z := |d_z|`` (the lower half is mirrored onto the upper one, so horizontal directions,
  which the dataset contains, are reachable exactly);
* prior ``N(0, I)``.

Scorer ``s(d, c)``: MLP on ``[d, c]`` -> logit, ``sigmoid`` gives the predicted direction score in
(0, 1) (the dataset's ``scores.npy``, ``exp(-disturbance)``, in (0, 1]).

Training (:meth:`DirectionCVAE.loss`): the cVAE reconstructs the *good* directions of each item,
those with ``score >= min(min_good_score, best score of the item)`` (the paper's ``th_m``; the
item's best direction is always included), with the reconstruction loss averaged over an item's
good directions and then over the batch, plus ``kl_weight`` times the KL to the prior averaged the
same way; the scorer is trained with L1 against the scores of all ``q`` directions.

No layer depends on ``train()``/``eval()`` (LayerNorm, no dropout); the only randomness is the
latent noise, drawn from torch's global RNG unless a ``generator`` is passed, so every method is
deterministic given ``torch.manual_seed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .layers import coerce_fields, mlp
from .pointnet2 import NORMS, PointNet2Cls, check_set_abstraction, farthest_point_sample, index_points
from .registry import register_model

__all__ = [
    "DirectionCVAE",
    "DirectionCVAEConfig",
    "direction_cvae",
    "to_upper_hemisphere",
]

RECON_LOSSES = ("cosine", "l1")
SCORE_LOSSES = ("log_l1", "l1", "listwise")
SCORERS = ("mlp", "swept")
SWEPT_FEATURES = 9  # offset (3), along d, across d, on-target flag, d (3)
SCORE_FLOOR = 1e-6  # scores below count as equally bad in the log_l1 score loss (disturbance 13.8)


# ----------------------------------------------------------------------- helpers shared with affordance.py
# and direction_corridor.py


def choose_direction(cands: Tensor, logits: Tensor, up_margin: float | None) -> Tensor:
    """``(B, 3)``: the best-scored of ``cands (B, M, 3)`` (first on ties); with ``up_margin`` set
    (straight up is then the last candidate), up unless the best logit beats up's by the margin."""
    rows = torch.arange(cands.shape[0], device=cands.device)
    best = logits.argmax(dim=1)
    if up_margin is not None:
        up = cands.shape[1] - 1
        best = torch.where(logits[rows, best] - logits[:, up] >= up_margin, best, torch.full_like(best, up))
    return cands[rows, best]


def listwise_loss(logits: Tensor, scores: Tensor) -> Tensor:
    """Cross-entropy between the softmax of each item's ``logits (B, q)`` and its ``scores (B, q)``
    normalised to sum to 1: which directions of an object are best, not how bad the poor ones are."""
    target = scores.clamp_min(0.0) / scores.clamp_min(0.0).sum(1, keepdim=True).clamp_min(1e-12)
    return -(target * F.log_softmax(logits, dim=1)).sum(1).mean()


def check_scene(points: Tensor, mask: Tensor, *, require_target: bool = True) -> tuple[Tensor, Tensor]:
    """Validate ``points (B, N, 3)`` float and ``mask (B, N)``; returns them with ``mask`` as bool.

    Raises:
        ValueError: bad shapes, or (with ``require_target``) an item whose mask selects no point.
    """
    if points.dim() != 3 or points.shape[-1] != 3 or points.shape[1] < 1:
        raise ValueError(f"points must have shape (B, N, 3) with N >= 1, got {tuple(points.shape)}")
    if mask.shape != points.shape[:2]:
        raise ValueError(f"mask must have shape {tuple(points.shape[:2])} to match points, got {tuple(mask.shape)}")
    if not points.is_floating_point():
        raise ValueError(f"points must be a floating-point tensor, got dtype {points.dtype}")
    mask = mask.to(device=points.device, dtype=torch.bool)
    if require_target:
        empty = (~mask.any(dim=1)).nonzero().flatten().tolist()
        if empty:
            raise ValueError(f"mask selects no target point in batch item(s) {empty}")
    return points, mask


def masked_centroid(points: Tensor, mask: Tensor) -> Tensor:
    """``(B, 3)`` mean of the points where ``mask`` (``(B, N, 3)``, ``(B, N)`` bool); 0 for an empty mask."""
    w = mask.to(points.dtype).unsqueeze(-1)
    return (points * w).sum(1) / w.sum(1).clamp_min(1.0)


def centre_on_target(points: Tensor, mask: Tensor) -> Tensor:
    """Shift the scene so the target's centroid is at ``x = y = 0``; ``z`` (height above the table) is kept."""
    shift = masked_centroid(points, mask)
    shift = torch.cat([shift[:, :2], torch.zeros_like(shift[:, 2:])], dim=-1)
    return points - shift.unsqueeze(1)


def sample_target(points: Tensor, mask: Tensor, r: int) -> Tensor:
    """``(B, min(r, N), 3)`` farthest-point samples of each item's target points, centred at their centroid.

    Non-target points are replaced by the item's first target point before FPS, so every sample
    is a target point (when the target has fewer than ``r`` points some are repeated).
    """
    first = mask.to(torch.uint8).argmax(dim=1)  # first target index per item
    anchor = index_points(points, first.unsqueeze(1))  # (B, 1, 3)
    obj = torch.where(mask.unsqueeze(-1), points, anchor)
    obj = index_points(obj, farthest_point_sample(obj, min(r, obj.shape[1])))
    return obj - masked_centroid(points, mask).unsqueeze(1)


def kl_standard_normal(mu: Tensor, logvar: Tensor) -> Tensor:
    """``KL(N(mu, exp(logvar)) || N(0, I))`` summed over the last dimension, nats."""
    return 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar).sum(-1)


def masked_mean(values: Tensor, weights: Tensor) -> Tensor:
    """``sum(values * weights) / sum(weights)``, or a graph-connected 0 when all weights are 0."""
    total = weights.sum()
    if total.item() == 0:
        return (values * 0.0).sum()
    return (values * weights).sum() / total


def to_upper_hemisphere(v: Tensor) -> Tensor:
    """Unit vectors in the upper hemisphere: ``normalize(v)`` with its z component replaced by ``|z|``.

    Args:
        v: ``(..., 3)`` raw decoder outputs.

    Returns:
        ``(..., 3)`` unit vectors with ``z >= 0``.
    """
    d = F.normalize(v, dim=-1, eps=1e-8)
    return torch.cat([d[..., :2], d[..., 2:].abs()], dim=-1)


# ----------------------------------------------------------------------- config


@dataclass(frozen=True)
class DirectionCVAEConfig:
    """Hyper-parameters of :class:`DirectionCVAE` (JSON-serialisable via ``dataclasses.asdict``).

    Attributes:
        sa_centers, sa_radii, sa_neighbors, sa_mlps, global_mlp: the scene encoder
            (:class:`PointNet2Cls`, radii in metres; input channel: the target mask).
        object_points: points sampled from the target for the object encoder; 0 disables it.
        object_sa_centers, object_sa_radii, object_sa_neighbors, object_sa_mlps, object_global_mlp:
            the object encoder (radii in metres; objects are 3-20 cm).
        latent_dim: cVAE latent size.
        encoder_hidden: hidden widths of ``q(z | d, c)``.
        decoder_hidden: hidden widths of ``p(d | z, c)``.
        score_hidden: hidden widths of the scorer ``s(d, c)``.
        min_good_score: ``th_m``: directions with a score at or above it (or the item's best) are
            the cVAE's training targets.
        recon_loss: ``"cosine"`` (``1 - d'.d``, in [0, 2]) or ``"l1"`` (the paper's ``|d - d'|``
            summed over the 3 components).
        recon_weight, kl_weight, score_weight: weights of the three loss terms.
        score_loss: ``"log_l1"`` (default): ``|log sigmoid(s) - log max(score, 1e-6)|``, the error in
            the disturbance ``-log score`` that direction success is measured in; ``"l1"``:
            ``|sigmoid(s) - score|``, which saturates (most probed directions of a pile score near 0,
            the scorer's logits run to -20 and its gradient vanishes: measured on desk, score L1 stuck
            at 0.192 from the first epoch); ``"listwise"``: cross-entropy between the softmax of an
            item's ``q`` logits and the item's scores normalised to sum to 1 (``exp(-disturbance)``,
            a Boltzmann distribution over its probed directions), so the scorer learns which
            directions of an object are best rather than how bad the many poor ones are; its
            ``sigmoid`` is then a ranking, not a calibrated score.
        grid_candidates: when positive, :meth:`select` also scores that many fixed hemisphere
            directions (the generator's probe directions: up, a 45-degree ring, a horizontal ring)
            next to the cVAE's proposals, so a proposer that collapsed onto one direction still
            leaves the scorer a choice; 0 (default) scores the proposals only, as in the paper.
        scorer: ``"mlp"`` (the paper's: an MLP on ``[d, c]``) or ``"swept"``: the ``swept_points``
            scene points nearest the target's centroid, each described relative to the candidate
            direction (offset from the centroid, distance along ``d``, distance from the line
            through the centroid along ``d``, on-target flag), through a shared MLP
            (``swept_hidden``), max-pooled, then an MLP on ``[pooled, d]``. It sees directly which
            points lie in the path of a retrieval along ``d``; the cVAE still uses ``c``.
        norm: ``"layer"`` or ``"none"`` in the PointNet++ MLPs.
        up_margin: ``None`` (default, the paper's rule): :meth:`select` takes the best-scored
            candidate. A number: straight up is scored as one more candidate, and another
            candidate wins only if its logit beats up's by at least ``up_margin``. The trainer
            calibrates it on the validation leaves (:func:`~clutterbench.zoo.tasks.calibrate_up_margin`),
            so a scorer without skill falls back to up, which is safe for most leaves.
    """

    sa_centers: tuple[int, ...] = (256, 64)
    sa_radii: tuple[float, ...] = (0.05, 0.15)
    sa_neighbors: tuple[int, ...] = (32, 32)
    sa_mlps: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128))
    global_mlp: tuple[int, ...] = (128, 256)
    object_points: int = 256
    object_sa_centers: tuple[int, ...] = (64, 16)
    object_sa_radii: tuple[float, ...] = (0.02, 0.06)
    object_sa_neighbors: tuple[int, ...] = (16, 16)
    object_sa_mlps: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128))
    object_global_mlp: tuple[int, ...] = (128, 128)
    latent_dim: int = 8
    encoder_hidden: tuple[int, ...] = (128, 128)
    decoder_hidden: tuple[int, ...] = (128, 128)
    score_hidden: tuple[int, ...] = (128, 64)
    min_good_score: float = 0.9
    recon_loss: str = "cosine"
    recon_weight: float = 1.0
    kl_weight: float = 0.1
    score_weight: float = 1.0
    score_loss: str = "log_l1"
    grid_candidates: int = 0
    scorer: str = "mlp"
    swept_points: int = 768
    swept_hidden: tuple[int, ...] = (64, 128)
    norm: str = "layer"
    up_margin: float | None = None

    def __post_init__(self) -> None:
        coerce_fields(self, [
            ("sa_centers", 1), ("sa_radii", 1), ("sa_neighbors", 1), ("sa_mlps", 2), ("global_mlp", 1),
            ("object_sa_centers", 1), ("object_sa_radii", 1), ("object_sa_neighbors", 1), ("object_sa_mlps", 2),
            ("object_global_mlp", 1), ("encoder_hidden", 1), ("decoder_hidden", 1), ("score_hidden", 1),
            ("swept_hidden", 1),
        ])
        check_set_abstraction("", self.sa_centers, self.sa_radii, self.sa_neighbors, self.sa_mlps, self.global_mlp)
        if self.object_points < 0:
            raise ValueError(f"object_points must be zero or positive, got {self.object_points}")
        if self.object_points:
            check_set_abstraction("object_", self.object_sa_centers, self.object_sa_radii, self.object_sa_neighbors,
                      self.object_sa_mlps, self.object_global_mlp)
        if self.latent_dim < 1:
            raise ValueError(f"latent_dim must be positive, got {self.latent_dim}")
        if not 0.0 < self.min_good_score <= 1.0:
            raise ValueError(f"min_good_score must be in (0, 1], got {self.min_good_score}")
        if self.recon_loss not in RECON_LOSSES:
            raise ValueError(f"recon_loss must be one of {RECON_LOSSES}, got {self.recon_loss!r}")
        for name in ("recon_weight", "kl_weight", "score_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be zero or positive, got {getattr(self, name)}")
        if self.score_loss not in SCORE_LOSSES:
            raise ValueError(f"score_loss must be one of {SCORE_LOSSES}, got {self.score_loss!r}")
        if self.grid_candidates < 0 or (self.grid_candidates and (self.grid_candidates - 1) % 2):
            raise ValueError(f"grid_candidates must be 0 or 1 + 2k (up, k tilted, k horizontal), got {self.grid_candidates}")
        if self.scorer not in SCORERS:
            raise ValueError(f"scorer must be one of {SCORERS}, got {self.scorer!r}")
        if self.swept_points < 1 or not self.swept_hidden:
            raise ValueError(f"swept_points must be positive and swept_hidden non-empty, got {self.swept_points}, {self.swept_hidden}")
        if self.norm not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, got {self.norm!r}")
        if self.up_margin is not None and not math.isfinite(self.up_margin):
            raise ValueError(f"up_margin must be a finite number or None, got {self.up_margin!r}")


# ----------------------------------------------------------------------- model


class DirectionCVAE(nn.Module):
    """Retrieval direction proposer (cVAE) and scorer (architecture ``"direction-cvae"``).

    Attributes:
        config: the :class:`DirectionCVAEConfig` it was built from.
        cond_dim: size of the conditioning feature ``c``.
    """

    arch: str = "direction-cvae"
    ROLE = "direction"
    CARD = {"intended_use": "The retrieval direction predictor: proposes K directions in the upper hemisphere for an object "
                            "in the observed scene and picks the best-scored one; the recursive solver asks it once per "
                            "graph node.",
            "limits": "Trained on the 9 or 17 probed directions of simulated piles of the scenarios it was trained on (above); the score is the "
                      "probes' disturbance of the other objects, not grasp feasibility. Compare its direction success "
                      "with `up_direction_success` (always straight up) in the metrics: on piles where up is usually "
                      "safe the two are close."}

    def __init__(self, config: DirectionCVAEConfig | None = None) -> None:
        super().__init__()
        self.config = config = config if config is not None else DirectionCVAEConfig()
        self.scene_encoder = PointNet2Cls.from_config(config, 1)
        self.cond_dim = self.scene_encoder.out_channels
        self.object_encoder: PointNet2Cls | None = None
        if config.object_points:
            self.object_encoder = PointNet2Cls.from_config(config, 0, prefix="object_")
            self.cond_dim += self.object_encoder.out_channels
        self.encoder = mlp(3 + self.cond_dim, config.encoder_hidden, 2 * config.latent_dim)
        self.decoder = mlp(config.latent_dim + self.cond_dim, config.decoder_hidden, 3)
        if config.scorer == "mlp":
            self.scorer = mlp(3 + self.cond_dim, config.score_hidden, 1)
        else:
            *hidden, width = config.swept_hidden
            self.swept_mlp = mlp(SWEPT_FEATURES, hidden, width)
            self.scorer = mlp(width + 3, config.score_hidden, 1)

    # ------------------------------------------------------------------ pieces

    def condition(self, points: Tensor, mask: Tensor) -> Tensor:
        """Conditioning feature ``c = [f_O, f_S]``.

        Args:
            points: ``(B, N, 3)`` scene points, metres, world frame.
            mask: ``(B, N)`` bool, the target object's points (at least one per item).

        Returns:
            ``(B, cond_dim)``.
        """
        points, mask = check_scene(points, mask)
        f_s = self.scene_encoder(centre_on_target(points, mask), mask.to(points.dtype).unsqueeze(-1))
        if self.object_encoder is None:
            return f_s
        f_o = self.object_encoder(sample_target(points, mask, self.config.object_points))
        return torch.cat([f_o, f_s], dim=-1)

    def encode(self, directions: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """``q(z | d, c)``: ``directions (B, k, 3)``, ``cond (B, C)`` -> ``(mu, logvar)``, each ``(B, k, latent_dim)``."""
        c = cond.unsqueeze(1).expand(-1, directions.shape[1], -1)
        mu, logvar = self.encoder(torch.cat([directions.to(cond.dtype), c], -1)).chunk(2, dim=-1)
        return mu, logvar.clamp(-10.0, 10.0)

    def decode(self, z: Tensor, cond: Tensor) -> Tensor:
        """``p(d | z, c)``: ``z (B, k, latent_dim)``, ``cond (B, C)`` -> unit directions ``(B, k, 3)`` with ``z >= 0``."""
        c = cond.unsqueeze(1).expand(-1, z.shape[1], -1)
        return to_upper_hemisphere(self.decoder(torch.cat([z, c], -1)))

    def score_logits(self, directions: Tensor, cond: Tensor, scene: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """Scorer logits ``(B, k)`` for ``directions (B, k, 3)`` under ``cond (B, C)``; the
        ``"swept"`` scorer also needs ``scene = (points, mask)``."""
        if directions.dim() != 3 or directions.shape[0] != cond.shape[0] or directions.shape[-1] != 3:
            raise ValueError(f"directions must have shape ({cond.shape[0]}, k, 3), got {tuple(directions.shape)}")
        directions = directions.to(cond.dtype)
        if self.config.scorer == "mlp":
            c = cond.unsqueeze(1).expand(-1, directions.shape[1], -1)
            return self.scorer(torch.cat([directions, c], -1)).squeeze(-1)
        if scene is None:
            raise ValueError("the swept scorer needs the scene: score_logits(directions, cond, (points, mask))")
        return self._swept_logits(directions, *scene)

    def _swept_logits(self, directions: Tensor, points: Tensor, mask: Tensor) -> Tensor:
        b, k = directions.shape[:2]
        m = min(self.config.swept_points, points.shape[1])
        rel = points - masked_centroid(points, mask).unsqueeze(1)  # (B, N, 3)
        near = rel.norm(dim=-1).topk(m, dim=1, largest=False).indices  # (B, m), deterministic
        rel = index_points(rel, near)
        flag = torch.gather(mask.to(points.dtype), 1, near).unsqueeze(-1)  # (B, m, 1)
        d = F.normalize(directions, dim=-1)  # (B, k, 3)
        along = torch.einsum("bmc,bkc->bkm", rel, d).unsqueeze(-1)  # (B, k, m, 1)
        across = (rel.unsqueeze(1) - along * d.unsqueeze(2)).norm(dim=-1, keepdim=True)
        feats = torch.cat([rel.unsqueeze(1).expand(-1, k, -1, -1), along, across, flag.unsqueeze(1).expand(-1, k, -1, -1),
                           d.unsqueeze(2).expand(-1, -1, m, -1)], dim=-1)  # (B, k, m, SWEPT_FEATURES)
        pooled = self.swept_mlp(feats).amax(dim=2)  # (B, k, width)
        return self.scorer(torch.cat([pooled, d], -1)).squeeze(-1)

    def sample_latent(self, batch: int, k: int, like: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``(batch, k, latent_dim)`` draws from ``N(0, I)`` (torch's global RNG unless ``generator``)."""
        if not isinstance(k, int) or k < 1:
            raise ValueError(f"k (number of proposals) must be a positive integer, got {k!r}")
        return torch.randn((batch, k, self.config.latent_dim), generator=generator, device=like.device, dtype=like.dtype)

    # ------------------------------------------------------------------ role contract

    def propose(self, points: Tensor, mask: Tensor, k: int, generator: torch.Generator | None = None) -> Tensor:
        """Sample ``k`` candidate retrieval directions from the cVAE prior.

        ``z ~ N(0, I)`` is drawn with ``torch.randn`` from torch's global RNG (or ``generator``):
        the result is deterministic given ``torch.manual_seed`` (or the generator's state).

        Args:
            points: ``(B, N, 3)`` scene points, metres.
            mask: ``(B, N)`` bool, the target's points.
            k: proposals per item.
            generator: optional RNG for ``z``.

        Returns:
            ``(B, k, 3)`` unit vectors with ``z >= 0``.
        """
        cond = self.condition(points, mask)
        return self.decode(self.sample_latent(cond.shape[0], k, cond, generator), cond)

    def score(self, points: Tensor, mask: Tensor, directions: Tensor) -> Tensor:
        """Predicted direction scores ``(B, k)`` in (0, 1) for ``directions (B, k, 3)`` (unit vectors)."""
        points, mask = check_scene(points, mask)
        return torch.sigmoid(self.score_logits(directions, self.condition(points, mask), (points, mask)))

    def forward(self, points: Tensor, mask: Tensor, k: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Propose ``k`` directions and score them (the scene is encoded once).

        Returns:
            ``directions (B, k, 3)`` (as :meth:`propose`) and ``scores (B, k)`` in (0, 1).
        """
        points, mask = check_scene(points, mask)
        cond = self.condition(points, mask)
        directions = self.decode(self.sample_latent(cond.shape[0], k, cond, generator), cond)
        return directions, torch.sigmoid(self.score_logits(directions, cond, (points, mask)))

    @torch.no_grad()
    def candidate_logits(
        self,
        points: Tensor,
        mask: Tensor,
        k: int = 64,
        extra: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """The candidates :meth:`select` chooses from and their scorer logits, without gradients.

        Candidates: ``k`` cVAE proposals, then ``extra`` (default: the config's ``grid_candidates``
        hemisphere directions, if any), then straight up when ``up_margin`` is set.

        Returns:
            ``candidates (B, M, 3)`` unit vectors and ``logits (B, M)``.
        """
        points, mask = check_scene(points, mask)
        cond = self.condition(points, mask)
        cands = self.decode(self.sample_latent(cond.shape[0], k, cond, generator), cond)
        if extra is None and self.config.grid_candidates:
            from ..common.directions import hemisphere_directions

            extra = torch.from_numpy(hemisphere_directions(self.config.grid_candidates))
        if extra is not None:
            extra = extra.to(device=cands.device, dtype=cands.dtype)
            if extra.dim() == 2:
                extra = extra.unsqueeze(0).expand(cands.shape[0], -1, -1)
            if extra.dim() != 3 or extra.shape[0] != cands.shape[0] or extra.shape[-1] != 3:
                raise ValueError(f"extra must have shape (M, 3) or ({cands.shape[0]}, M, 3), got {tuple(extra.shape)}")
            cands = torch.cat([cands, extra], dim=1)
        if self.config.up_margin is not None:
            up = cands.new_tensor([0.0, 0.0, 1.0]).expand(cands.shape[0], 1, 3)
            cands = torch.cat([cands, up], dim=1)
        return cands, self.score_logits(cands, cond, (points, mask))

    @torch.no_grad()
    def select(
        self,
        points: Tensor,
        mask: Tensor,
        k: int = 64,
        extra: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """The best-scoring of ``k`` proposals (and of ``extra`` candidates, if given), without gradients.

        Args:
            points: ``(B, N, 3)`` scene points, metres.
            mask: ``(B, N)`` bool, the target's points.
            k: proposals per item.
            extra: optional fixed candidates scored alongside the proposals, ``(M, 3)`` or
                ``(B, M, 3)`` unit vectors (e.g. the dataset's hemisphere directions); default:
                the config's ``grid_candidates`` hemisphere directions, if any.
            generator: optional RNG for the proposals (else torch's global RNG).

        Returns:
            ``(B, 3)`` unit direction with the highest predicted score (first one on ties); with
            ``up_margin`` set, straight up unless the best logit beats up's by ``up_margin``.
        """
        return choose_direction(*self.candidate_logits(points, mask, k, extra, generator), self.config.up_margin)

    def loss(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        """Training loss on a batch of ``directions`` records joined with their scene.

        Args:
            batch: ``points (B, N, 3)``, ``mask (B, N)`` bool, ``directions (B, q, 3)`` unit vectors,
                ``scores (B, q)`` in (0, 1].

        Returns:
            ``(total, {"recon", "kl", "score_l1", "score_loss"})``: ``total = recon_weight * recon + kl_weight * kl
            + score_weight * score_loss`` (see ``DirectionCVAEConfig.score_loss``); ``recon`` and ``kl`` (nats) are averaged over each item's good
            directions (``score >= min(min_good_score, item's best)``) then over items; ``score_l1`` is
            the mean ``|sigmoid(s(d, c)) - score|`` over all ``B * q`` directions. Parts are detached.
        """
        for key in ("points", "mask", "directions", "scores"):
            if key not in batch:
                raise ValueError(f"batch is missing {key!r}; expected points, mask, directions and scores")
        points, mask = check_scene(batch["points"], batch["mask"])
        cond = self.condition(points, mask)
        directions = batch["directions"].to(device=cond.device, dtype=cond.dtype)
        scores = batch["scores"].to(device=cond.device, dtype=cond.dtype)
        b = cond.shape[0]
        if directions.dim() != 3 or directions.shape[0] != b or directions.shape[-1] != 3:
            raise ValueError(f"directions must have shape ({b}, q, 3), got {tuple(directions.shape)}")
        if scores.shape != directions.shape[:2]:
            raise ValueError(f"scores must have shape {tuple(directions.shape[:2])}, got {tuple(scores.shape)}")
        cfg = self.config

        # cVAE on the good directions of each item.
        good_from = torch.minimum(scores.amax(dim=1, keepdim=True), scores.new_tensor(cfg.min_good_score))
        good = (scores >= good_from).to(cond.dtype)  # (B, q), >= 1 per item
        mu, logvar = self.encode(directions, cond)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        recon_d = self.decode(z, cond)
        if cfg.recon_loss == "cosine":
            per = 1.0 - (recon_d * F.normalize(directions, dim=-1)).sum(-1)
        else:
            per = (recon_d - directions).abs().sum(-1)
        per_item = good / good.sum(dim=1, keepdim=True)
        recon = (per * per_item).sum(1).mean()
        kl = (kl_standard_normal(mu, logvar) * per_item).sum(1).mean()

        logits = self.score_logits(directions, cond, (points, mask))
        score_l1 = (torch.sigmoid(logits) - scores).abs().mean()
        if cfg.score_loss == "log_l1":
            score_term = (F.logsigmoid(logits) - torch.log(scores.clamp_min(SCORE_FLOOR))).abs().mean()
        elif cfg.score_loss == "listwise":
            score_term = listwise_loss(logits, scores)
        else:
            score_term = score_l1
        total = cfg.recon_weight * recon + cfg.kl_weight * kl + cfg.score_weight * score_term
        return total, {"recon": recon.detach(), "kl": kl.detach(), "score_l1": score_l1.detach(),
                       "score_loss": score_term.detach()}


@register_model("direction-cvae", config_cls=DirectionCVAEConfig)
def direction_cvae(**overrides) -> DirectionCVAE:
    """Factory for ``"direction-cvae"``: ``DirectionCVAE(DirectionCVAEConfig(**overrides))``."""
    return DirectionCVAE(DirectionCVAEConfig(**overrides))
