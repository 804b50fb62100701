"""Manipulation Affordance Predictor (architecture ``"affordance"``, role ``affordance``).

Backbone: :class:`PointNet2Seg` over the whole scene with the target mask as one extra input
channel, coordinates shifted so that the target's centroid is at ``x = y = 0`` (``z`` kept), giving
a feature ``f_p`` for every point.

Affordance Scoring Module (per point):

* ``M1(f_p)``: MLP -> ``sigmoid`` -> preliminary graspability in (0, 1), meaningful on the target;
* ``M2(f_q)``: MLP -> ``sigmoid`` -> in (0, 1), evaluated on the points ``q`` of *other* objects (not in
  the mask): how likely grasping next to ``q`` disturbs ``q``'s object. The paper writes
  ``M2(f_p, p_q)``; here the pair enters through ``f_q`` (the backbone sees the target mask, so
  ``f_q`` knows where ``q`` is relative to the target), which makes the maximum a cheap batched op.
* final score :func:`combine_affordance`:
  ``s(p) = M1(p) - max {M2(q) : q not in mask, |p - q| < radius}`` (an empty set counts as 0), for
  ``p`` in the mask; ``-inf`` elsewhere.

Grasp Pose Predictor Module, conditioned on ``c = [f_p, (point - x_p) / radius]`` where ``x_p`` is
the target point nearest to the grasp point ``point`` (in the cloud's coordinates):

* a cVAE over rotations ``R`` (columns ``x, y, z``; ``z`` = approach, ``y`` = finger opening): the
  encoder ``q(z | R, c)`` reads the 9 entries of ``R``; the decoder outputs a 6-D vector
  ``(a, b)`` turned into a proper rotation by Gram-Schmidt (:func:`rotation_from_6d`: ``z = a/|a|``,
  ``y`` = ``b`` orthogonalised against ``z``, ``x = y x z``, so ``det R = +1``);
* a scorer MLP on ``[c, R]`` -> logit of P(safe success), i.e. held through the lift and nothing
  else moved (the record's ``safe``).

Supervision (:meth:`Affordance.loss`, one record = one executed grasp at ``point`` with ``rotation``):

* ``m1``: BCE of ``M1`` at the nearest target point ``x_p`` with the record's ``success``;
* ``m2``: ``disturbed = disturbance > disturbance_threshold or (success and not safe)`` (something
  else moved); BCE of ``max M2`` over other-object points within ``radius`` of ``x_p`` (the same
  maximum as in the score, a multiple-instance target: a disturbed grasp raises the strongest
  neighbour, an undisturbed one lowers all of them) with ``disturbed``; records with no
  other-object point within ``radius`` carry no ``m2`` term;
* ``recon``, ``kl``: the cVAE on the records whose ``cvae_on`` flag (``"success"`` or ``"safe"``)
  is set; ``recon = |R' - R|_F^2 / 8 = (1 - cos angle) / 2`` in [0, 1], with ``gripper_symmetric``
  the smaller of the distances to ``R`` and ``R`` turned 180 deg about the approach axis (the two
  fingers are interchangeable);
* ``score``: BCE of the scorer with ``safe`` on all records (the trainer weighs the safe ones by
  negatives/positives, ``pos_weight``).

No layer depends on ``train()``/``eval()``; sampling draws from torch's global RNG unless a
``generator`` is passed, so every method is deterministic given ``torch.manual_seed``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .direction import centre_on_target, check_scene, kl_standard_normal, masked_mean
from .layers import coerce_fields, mlp
from .pointnet2 import NORMS, PointNet2Seg, check_set_abstraction
from .registry import register_model

__all__ = [
    "Affordance",
    "AffordanceConfig",
    "affordance",
    "combine_affordance",
    "rotation_from_6d",
    "rotation_to_6d",
]

CVAE_ON = ("success", "safe")
# Turning a grasp 180 deg about its approach axis z swaps the fingers: x -> -x, y -> -y.
_FLIP = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))


def rotation_from_6d(x: Tensor) -> Tensor:
    """Gram-Schmidt a 6-D vector into a proper rotation.

    Args:
        x: ``(..., 6)``: ``a = x[..., :3]`` (approach, the ``z`` column) and ``b = x[..., 3:]``
            (opening, the ``y`` column before orthogonalisation).

    Returns:
        ``(..., 3, 3)`` rotation matrices ``[x | y | z]`` (columns) with ``det = +1``.
    """
    if x.shape[-1] != 6:
        raise ValueError(f"6-D rotations need a last dimension of 6, got shape {tuple(x.shape)}")
    z = F.normalize(x[..., :3], dim=-1, eps=1e-8)
    b = x[..., 3:]
    y = F.normalize(b - (z * b).sum(-1, keepdim=True) * z, dim=-1, eps=1e-8)
    return torch.stack([torch.linalg.cross(y, z, dim=-1), y, z], dim=-1)


def rotation_to_6d(r: Tensor) -> Tensor:
    """Inverse of :func:`rotation_from_6d` for rotations: ``(..., 3, 3) -> (..., 6)`` = ``[z column, y column]``."""
    return torch.cat([r[..., :, 2], r[..., :, 1]], dim=-1)


def combine_affordance(
    m1: Tensor, m2: Tensor, points: Tensor, mask: Tensor, radius: float, chunk: int = 1024
) -> Tensor:
    """Final affordance ``M1(p) - max_{q not in mask, |p - q| < radius} M2(q)`` per point.

    Batched: pairwise distances (``torch.cdist``, exact mode) in chunks of ``chunk`` query points,
    masked to other-object points within ``radius``; an empty neighbourhood contributes 0.

    Args:
        m1: ``(B, N)`` preliminary graspability per point.
        m2: ``(B, N)`` disturbance score per point (only read where ``~mask``).
        points: ``(B, N, 3)`` coordinates, metres.
        mask: ``(B, N)`` bool, the target's points.
        radius: neighbourhood radius ``epsilon_x``, metres (strict ``<``).
        chunk: query points per distance block (bounds memory at ``B * chunk * N``).

    Returns:
        ``(B, N)``: the score on target points, ``-inf`` on the others.
    """
    if m1.shape != mask.shape or m2.shape != mask.shape or points.shape != (*mask.shape, 3):
        raise ValueError(
            f"m1, m2 must be (B, N) and points (B, N, 3) matching mask {tuple(mask.shape)}, got "
            f"{tuple(m1.shape)}, {tuple(m2.shape)}, {tuple(points.shape)}"
        )
    if not radius > 0:
        raise ValueError(f"radius must be positive (m), got {radius}")
    mask = mask.to(torch.bool)
    other = ~mask
    neg_inf = torch.tensor(float("-inf"), dtype=m2.dtype, device=m2.device)
    parts = []
    for start in range(0, points.shape[1], max(1, int(chunk))):
        rows = points[:, start:start + chunk]
        d = torch.cdist(rows, points, compute_mode="donot_use_mm_for_euclid_dist")  # (B, c, N)
        near = (d < radius) & other.unsqueeze(1)
        worst = torch.where(near, m2.unsqueeze(1), neg_inf).amax(dim=-1)
        parts.append(torch.where(near.any(-1), worst, torch.zeros_like(worst)))
    influence = torch.cat(parts, dim=1)
    return torch.where(mask, m1 - influence, neg_inf.expand_as(m1))


@dataclass(frozen=True)
class AffordanceConfig:
    """Hyper-parameters of :class:`Affordance` (JSON-serialisable via ``dataclasses.asdict``).

    Attributes:
        sa_centers, sa_radii, sa_neighbors, sa_mlps, global_mlp, fp_mlps: the
            :class:`PointNet2Seg` backbone (radii in metres; input channel: the target mask).
        m1_hidden, m2_hidden: hidden widths of the per-point heads ``M1`` and ``M2``.
        radius: ``epsilon_x``, metres: other-object points closer than this to a grasp point count
            in its ``max M2``.
        latent_dim: grasp-pose cVAE latent size.
        encoder_hidden, decoder_hidden: hidden widths of the cVAE encoder and decoder.
        score_hidden: hidden widths of the grasp scorer.
        cvae_on: which records train the cVAE: ``"success"`` or ``"safe"``.
        gripper_symmetric: the reconstruction loss ignores a 180 deg turn about the approach axis.
        disturbance_threshold: metres; a grasp with ``disturbance`` above it is "disturbed" (the
            dataset's disturbance is already net of the noise floor, hence 0).
        m1_weight, m2_weight, recon_weight, kl_weight, score_weight: loss weights.
        score_chunk: query points per distance block in :meth:`Affordance.point_scores`.
        norm: ``"layer"`` or ``"none"`` in the PointNet++ MLPs.
    """

    sa_centers: tuple[int, ...] = (512, 128)
    sa_radii: tuple[float, ...] = (0.03, 0.1)
    sa_neighbors: tuple[int, ...] = (32, 32)
    sa_mlps: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128))
    global_mlp: tuple[int, ...] = (128, 256)
    fp_mlps: tuple[tuple[int, ...], ...] = ((128, 128), (128, 128), (128, 128))
    m1_hidden: tuple[int, ...] = (64,)
    m2_hidden: tuple[int, ...] = (64,)
    radius: float = 0.03
    latent_dim: int = 8
    encoder_hidden: tuple[int, ...] = (128, 128)
    decoder_hidden: tuple[int, ...] = (128, 128)
    score_hidden: tuple[int, ...] = (128, 64)
    cvae_on: str = "success"
    gripper_symmetric: bool = True
    disturbance_threshold: float = 0.0
    m1_weight: float = 1.0
    m2_weight: float = 1.0
    recon_weight: float = 1.0
    kl_weight: float = 0.1
    score_weight: float = 1.0
    score_chunk: int = 1024
    norm: str = "layer"

    def __post_init__(self) -> None:
        coerce_fields(self, [
            ("sa_centers", 1), ("sa_radii", 1), ("sa_neighbors", 1), ("sa_mlps", 2), ("global_mlp", 1),
            ("fp_mlps", 2), ("m1_hidden", 1), ("m2_hidden", 1), ("encoder_hidden", 1), ("decoder_hidden", 1),
            ("score_hidden", 1),
        ])
        check_set_abstraction("", self.sa_centers, self.sa_radii, self.sa_neighbors, self.sa_mlps, self.global_mlp)
        if len(self.fp_mlps) != len(self.sa_centers) + 1 or any(len(m) == 0 for m in self.fp_mlps):
            raise ValueError(
                f"fp_mlps needs len(sa_centers) + 1 = {len(self.sa_centers) + 1} non-empty entries, got {self.fp_mlps}"
            )
        if not self.radius > 0:
            raise ValueError(f"radius must be positive (m), got {self.radius}")
        if self.latent_dim < 1:
            raise ValueError(f"latent_dim must be positive, got {self.latent_dim}")
        if self.cvae_on not in CVAE_ON:
            raise ValueError(f"cvae_on must be one of {CVAE_ON}, got {self.cvae_on!r}")
        if not self.disturbance_threshold >= 0:
            raise ValueError(f"disturbance_threshold must be zero or positive (m), got {self.disturbance_threshold}")
        for name in ("m1_weight", "m2_weight", "recon_weight", "kl_weight", "score_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be zero or positive, got {getattr(self, name)}")
        if self.score_chunk < 1:
            raise ValueError(f"score_chunk must be positive, got {self.score_chunk}")
        if self.norm not in NORMS:
            raise ValueError(f"norm must be one of {NORMS}, got {self.norm!r}")


class Affordance(nn.Module):
    """Grasp-point affordance (M1 - max M2) and grasp-pose cVAE + scorer (architecture ``"affordance"``).

    Attributes:
        config: the :class:`AffordanceConfig` it was built from.
        cond_dim: size of the grasp condition ``c = [f_p, offset]``.
    """

    arch: str = "affordance"
    ROLE = "affordance"
    CARD = {"intended_use": "Where and how to grasp an object the solver chose: per-point scores M1 (graspable) minus the "
                            "largest predicted influence M2 on nearby points of other objects, then a grasp pose from the "
                            "cVAE ranked by the scorer. The evaluator's gripper execution uses it to plan every method's grasps.",
            "limits": "Trained on floating-gripper rollouts in piles of the scenarios named above, with the hand its grasps "
                      "dataset names (the manifest's `gripper`: 1 opens 9 cm, 2 opens 14 cm, 3 opens 20 cm, 4 and 5 are 3's stroke with another approach and palm), so objects wider "
                      "than that stroke are out of its reach whatever the score says; the share of safe grasps differs by "
                      "grasps dataset (this checkpoint's, per split, is `safe_positive_rate` in the metrics above). "
                      "Sees one partial view: hidden neighbours are not scored."}

    def __init__(self, config: AffordanceConfig | None = None) -> None:
        super().__init__()
        self.config = config = config if config is not None else AffordanceConfig()
        self.backbone = PointNet2Seg.from_config(config, 1)
        width = self.backbone.out_channels
        self.m1 = mlp(width, config.m1_hidden, 1)
        self.m2 = mlp(width, config.m2_hidden, 1)
        self.cond_dim = width + 3
        self.encoder = mlp(9 + self.cond_dim, config.encoder_hidden, 2 * config.latent_dim)
        self.decoder = mlp(config.latent_dim + self.cond_dim, config.decoder_hidden, 6)
        self.scorer = mlp(self.cond_dim + 9, config.score_hidden, 1)

    # ------------------------------------------------------------------ pieces

    def point_features(self, points: Tensor, mask: Tensor, group: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Per-point backbone features.

        Args:
            points: ``(B, N, 3)`` scene points, metres, world frame.
            mask: ``(B, N)`` bool, the target's points (at least one per item).
            group: optional ``(B,)`` long: items with the same value share their scene and target
                (several grasps of one object), so the backbone runs once per group, on its first item.

        Returns:
            ``features (B, N, C)`` and ``mask`` as bool.
        """
        points, mask = check_scene(points, mask)
        if group is None:
            return self.backbone(centre_on_target(points, mask), mask.to(points.dtype).unsqueeze(-1)), mask
        group = group.to(device=points.device, dtype=torch.long).reshape(-1)
        if group.shape != (points.shape[0],):
            raise ValueError(f"group must have shape ({points.shape[0]},), got {tuple(group.shape)}")
        _, inverse = torch.unique(group, return_inverse=True)
        first = torch.full((int(inverse.max()) + 1,), points.shape[0], dtype=torch.long, device=points.device)
        first = first.scatter_reduce(0, inverse, torch.arange(points.shape[0], device=points.device), "amin")
        p, m = points[first], mask[first]
        return self.backbone(centre_on_target(p, m), m.to(points.dtype).unsqueeze(-1))[inverse], mask

    def grasp_condition(self, points: Tensor, mask: Tensor, feats: Tensor, point: Tensor) -> tuple[Tensor, Tensor]:
        """Condition at a grasp point: ``(c (B, cond_dim), index (B,) of the nearest target point)``."""
        if point.shape != (points.shape[0], 3):
            raise ValueError(f"point must have shape ({points.shape[0]}, 3), got {tuple(point.shape)}")
        point = point.to(device=points.device, dtype=points.dtype)
        d2 = (points - point.unsqueeze(1)).square().sum(-1)
        idx = torch.where(mask, d2, torch.full_like(d2, float("inf"))).argmin(dim=1)
        rows = torch.arange(points.shape[0], device=points.device)
        offset = (point - points[rows, idx]) / self.config.radius
        return torch.cat([feats[rows, idx], offset], dim=-1), idx

    def encode(self, rotations: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """``q(z | R, c)``: ``rotations (B, k, 3, 3)``, ``cond (B, C)`` -> ``(mu, logvar)`` each ``(B, k, latent_dim)``."""
        c = cond.unsqueeze(1).expand(-1, rotations.shape[1], -1)
        mu, logvar = self.encoder(torch.cat([rotations.flatten(-2).to(cond.dtype), c], -1)).chunk(2, dim=-1)
        return mu, logvar.clamp(-10.0, 10.0)

    def decode(self, z: Tensor, cond: Tensor) -> Tensor:
        """``p(R | z, c)``: ``z (B, k, latent_dim)`` -> proper rotations ``(B, k, 3, 3)``."""
        c = cond.unsqueeze(1).expand(-1, z.shape[1], -1)
        return rotation_from_6d(self.decoder(torch.cat([z, c], -1)))

    def grasp_logits(self, rotations: Tensor, cond: Tensor) -> Tensor:
        """Scorer logits ``(B, k)`` of P(safe success) for ``rotations (B, k, 3, 3)``."""
        if rotations.dim() != 4 or rotations.shape[0] != cond.shape[0] or rotations.shape[-2:] != (3, 3):
            raise ValueError(f"rotations must have shape ({cond.shape[0]}, k, 3, 3), got {tuple(rotations.shape)}")
        c = cond.unsqueeze(1).expand(-1, rotations.shape[1], -1)
        return self.scorer(torch.cat([c, rotations.flatten(-2).to(cond.dtype)], -1)).squeeze(-1)

    def sample_latent(self, batch: int, k: int, like: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``(batch, k, latent_dim)`` draws from ``N(0, I)`` (torch's global RNG unless ``generator``)."""
        if not isinstance(k, int) or k < 1:
            raise ValueError(f"k (number of proposals) must be a positive integer, got {k!r}")
        return torch.randn((batch, k, self.config.latent_dim), generator=generator, device=like.device, dtype=like.dtype)

    def head_scores(self, feats: Tensor) -> tuple[Tensor, Tensor]:
        """``(M1, M2)`` probabilities, each ``(B, N)``, from per-point features ``(B, N, C)``."""
        return torch.sigmoid(self.m1(feats).squeeze(-1)), torch.sigmoid(self.m2(feats).squeeze(-1))

    # ------------------------------------------------------------------ role contract

    def point_scores(self, points: Tensor, mask: Tensor) -> Tensor:
        """Affordance of every target point: ``M1 - max M2`` over other-object points within ``radius``.

        Args:
            points: ``(B, N, 3)`` scene points, metres.
            mask: ``(B, N)`` bool, the target's points.

        Returns:
            ``(B, N)`` in (-1, 1) on the target's points, ``-inf`` elsewhere (so ``argmax`` picks a
            target point).
        """
        feats, mask = self.point_features(points, mask)
        m1, m2 = self.head_scores(feats)
        return combine_affordance(m1, m2, points, mask, self.config.radius, self.config.score_chunk)

    def propose(self, points: Tensor, mask: Tensor, point: Tensor, k: int,
                generator: torch.Generator | None = None) -> Tensor:
        """``k`` grasp rotations at ``point (B, 3)`` from the cVAE prior: ``(B, k, 3, 3)``, ``det = +1``.

        ``z ~ N(0, I)`` comes from torch's global RNG (or ``generator``): deterministic given
        ``torch.manual_seed``.
        """
        feats, mask = self.point_features(points, mask)
        cond, _ = self.grasp_condition(points, mask, feats, point)
        return self.decode(self.sample_latent(cond.shape[0], k, cond, generator), cond)

    def score_grasps(self, points: Tensor, mask: Tensor, point: Tensor, rotations: Tensor, group: Tensor | None = None) -> Tensor:
        """Predicted P(safe success) ``(B, k)`` of grasping at ``point (B, 3)`` with ``rotations (B, k, 3, 3)``
        (``group``: as in :meth:`point_features`)."""
        feats, mask = self.point_features(points, mask, group)
        cond, _ = self.grasp_condition(points, mask, feats, point)
        return torch.sigmoid(self.grasp_logits(rotations, cond))

    @torch.no_grad()
    def select(self, points: Tensor, mask: Tensor, k: int = 64,
               generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Best grasp: the target point with the highest affordance, then the best-scored of ``k`` rotations.

        Args:
            points: ``(B, N, 3)`` scene points, metres.
            mask: ``(B, N)`` bool, the target's points.
            k: rotation proposals.
            generator: optional RNG for the proposals (else torch's global RNG).

        Returns:
            ``point (B, 3)`` (a cloud point of the target, metres) and ``rotation (B, 3, 3)``.
        """
        feats, mask = self.point_features(points, mask)
        m1, m2 = self.head_scores(feats)
        scores = combine_affordance(m1, m2, points, mask, self.config.radius, self.config.score_chunk)
        rows = torch.arange(points.shape[0], device=points.device)
        point = points[rows, scores.argmax(dim=1)]
        cond, _ = self.grasp_condition(points, mask, feats, point)
        rotations = self.decode(self.sample_latent(cond.shape[0], k, cond, generator), cond)
        best = self.grasp_logits(rotations, cond).argmax(dim=1)
        return point, rotations[rows, best]

    def loss(self, batch: dict[str, Tensor], pos_weight: Tensor | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """Training loss on a batch of ``grasps`` records joined with their scene.

        Args:
            batch: ``points (B, N, 3)``, ``mask (B, N)`` bool, ``point (B, 3)``, ``rotation (B, 3, 3)``,
                ``success (B,)``, ``safe (B,)`` in {0, 1}, ``disturbance (B,)`` metres; optionally
                ``group (B,)``, records that share scene and target (:meth:`point_features`).
            pos_weight: the scorer's BCE weight of safe records (the trainer's class balance:
                negatives/positives of ``safe``); None weighs them as the others.

        Returns:
            ``(total, {"m1", "m2", "recon", "kl", "score"})``: the weighted sum and its detached parts
            (see the module docstring for each term; an empty term is 0).
        """
        for key in ("points", "mask", "point", "rotation", "success", "safe", "disturbance"):
            if key not in batch:
                raise ValueError(f"batch is missing {key!r}; expected points, mask, point, rotation, success, safe, disturbance")
        cfg = self.config
        points = batch["points"]
        feats, mask = self.point_features(points, batch["mask"], batch.get("group"))
        b = points.shape[0]
        rotation = batch["rotation"].to(device=points.device, dtype=points.dtype)
        if rotation.shape != (b, 3, 3):
            raise ValueError(f"rotation must have shape ({b}, 3, 3), got {tuple(rotation.shape)}")
        flags = {}
        for key in ("success", "safe", "disturbance"):
            flags[key] = batch[key].to(device=points.device, dtype=points.dtype).reshape(-1)
            if flags[key].shape != (b,):
                raise ValueError(f"{key} must have shape ({b},), got {tuple(batch[key].shape)}")
        success, safe = flags["success"], flags["safe"]
        disturbed = ((flags["disturbance"] > cfg.disturbance_threshold) | ((success > 0.5) & (safe < 0.5))).to(points.dtype)

        cond, idx = self.grasp_condition(points, mask, feats, batch["point"])
        rows = torch.arange(b, device=points.device)
        m1_logit = self.m1(cond[:, : feats.shape[-1]]).squeeze(-1)
        m1_loss = F.binary_cross_entropy_with_logits(m1_logit, success)

        contact = points[rows, idx]
        near = ((points - contact.unsqueeze(1)).norm(dim=-1) < cfg.radius) & ~mask  # (B, N)
        has = near.any(dim=1)
        m2_logits = self.m2(feats).squeeze(-1)
        worst = torch.where(near, m2_logits, torch.full_like(m2_logits, -1e4)).amax(dim=1)
        m2_each = F.binary_cross_entropy_with_logits(worst, disturbed, reduction="none")
        m2_loss = masked_mean(m2_each, has.to(points.dtype))

        positive = (flags[cfg.cvae_on] > 0.5).to(points.dtype)
        mu, logvar = self.encode(rotation.unsqueeze(1), cond)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        recon_r = self.decode(z, cond).squeeze(1)  # (B, 3, 3)
        dist = (recon_r - rotation).square().sum((-2, -1)) / 8.0
        if cfg.gripper_symmetric:
            flipped = rotation @ _FLIP.to(rotation)
            dist = torch.minimum(dist, (recon_r - flipped).square().sum((-2, -1)) / 8.0)
        recon = masked_mean(dist, positive)
        kl = masked_mean(kl_standard_normal(mu, logvar).squeeze(1), positive)

        score_logit = self.grasp_logits(rotation.unsqueeze(1), cond).squeeze(1)
        score = F.binary_cross_entropy_with_logits(
            score_logit, safe, pos_weight=None if pos_weight is None else pos_weight.to(score_logit))

        total = (cfg.m1_weight * m1_loss + cfg.m2_weight * m2_loss + cfg.recon_weight * recon
                 + cfg.kl_weight * kl + cfg.score_weight * score)
        parts = {"m1": m1_loss, "m2": m2_loss, "recon": recon, "kl": kl, "score": score}
        return total, {k: v.detach() for k, v in parts.items()}


@register_model("affordance", config_cls=AffordanceConfig)
def affordance(**overrides) -> Affordance:
    """Factory for ``"affordance"``: ``Affordance(AffordanceConfig(**overrides))``."""
    return Affordance(AffordanceConfig(**overrides))
