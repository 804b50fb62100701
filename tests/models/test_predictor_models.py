"""Tests for the direction cVAE, the grasp affordance predictor and the SafePicking baseline."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from clutterbench.models import create_model
from clutterbench.models.affordance import (
    Affordance,
    combine_affordance,
    rotation_from_6d,
    rotation_to_6d,
)
from clutterbench.models.direction import (
    DirectionCVAE,
    DirectionCVAEConfig,
    to_upper_hemisphere,
)
from clutterbench.models.roles import role_of
from clutterbench.models.safepicking import (
    NUM_FEATURES,
    SafePicking,
    choose_action,
    near_target,
    object_pose_map,
)
from clutterbench.zoo.checkpoint import load_checkpoint, save_checkpoint

# Tiny networks: the suite shares 2 CPU cores with other jobs.
DIR_TINY = dict(
    sa_centers=(16,), sa_radii=(0.1,), sa_neighbors=(8,), sa_mlps=((16,),), global_mlp=(32,),
    object_points=16, object_sa_centers=(8,), object_sa_radii=(0.05,), object_sa_neighbors=(8,),
    object_sa_mlps=((16,),), object_global_mlp=(16,),
    latent_dim=4, encoder_hidden=(32,), decoder_hidden=(32,), score_hidden=(32,),
)
AFF_TINY = dict(
    sa_centers=(16,), sa_radii=(0.05,), sa_neighbors=(8,), sa_mlps=((16,),), global_mlp=(32,),
    fp_mlps=((32,), (32,)), m1_hidden=(16,), m2_hidden=(16,),
    latent_dim=4, encoder_hidden=(32,), decoder_hidden=(32,), score_hidden=(32,),
)
SP_TINY = dict(num_motions=5, d_model=16, num_heads=2, num_layers=1, ff_hidden=32, embed_hidden=(16,), head_hidden=(16,))

# Golden outputs of the tiny models with torch.manual_seed(0) (see the *_golden_outputs tests). A change
# here means initialisation, sampling or the forward pass changed: old checkpoints may behave differently.
GOLDEN_DIRECTION_SCORES = [0.365603, 0.366605, 0.369016]
GOLDEN_DIRECTION_PROPOSAL = [-0.402912, -0.558882, 0.724785]
GOLDEN_AFFORDANCE_SCORES = [0.043774, 0.563215, 0.557845]
GOLDEN_AFFORDANCE_APPROACH = [-0.254635, -0.256848, -0.932304]
GOLDEN_POLICY_VALUES = [0.480732, 0.491049, 0.471782]


@pytest.fixture(autouse=True, scope="module")
def _few_threads():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def make_scene(b: int = 2, n_points: int = 64, n_objects: int = 4, seed: int = 0):
    """``b`` piles of ``n_objects`` 4-6 cm boxes on a 5 cm grid; object 0 is the target.

    Returns points (b, N, 3) m, labels (b, N) long, mask (b, N) bool.
    """
    g = torch.Generator().manual_seed(seed)
    labels = torch.arange(n_points) % n_objects
    labels = labels[torch.randperm(n_points, generator=g)].repeat(b, 1)
    centres = torch.stack([torch.tensor([0.05 * (i % 2), 0.05 * (i // 2), 0.03 + 0.04 * (i % 3)]) for i in range(n_objects)])
    centres = centres + 0.01 * torch.rand(b, n_objects, 3, generator=g)
    size = 0.04 + 0.02 * torch.rand(b, n_objects, 3, generator=g)
    local = torch.rand(b, n_points, 3, generator=g) - 0.5
    rows = torch.arange(b).unsqueeze(1)
    points = centres[rows, labels] + local * size[rows, labels]
    return points, labels, labels == 0


def hemisphere(q: int) -> torch.Tensor:
    from clutterbench.common.directions import hemisphere_directions

    return torch.as_tensor(hemisphere_directions(q), dtype=torch.float32)


def is_rotation(r: torch.Tensor, atol: float = 1e-5) -> bool:
    eye = torch.eye(3).expand_as(r)
    return torch.allclose(r.transpose(-1, -2) @ r, eye, atol=atol) and torch.allclose(
        torch.linalg.det(r), torch.ones(r.shape[:-2]), atol=atol
    )


def direction_batch(b: int = 4, n_points: int = 64, q: int = 5, seed: int = 0):
    points, _, mask = make_scene(b, n_points, seed=seed)
    directions = hemisphere(q).expand(b, -1, -1).clone()
    # smooth scores peaking (1.0) at a different direction per item
    best = directions[torch.arange(b), torch.arange(b) % q]
    scores = 0.05 + 0.95 * ((1 + (directions * best[:, None]).sum(-1)) / 2) ** 4
    return {"points": points, "mask": mask, "directions": directions, "scores": scores}


def grasp_batch(b: int = 4, n_points: int = 64, seed: int = 0):
    points, _, mask = make_scene(b, n_points, seed=seed)
    g = torch.Generator().manual_seed(seed + 2)
    first = mask.float().argmax(1)
    point = points[torch.arange(b), first] + 0.002
    rotation = rotation_from_6d(torch.randn(b, 6, generator=g))
    success = torch.tensor([1.0, 0.0, 1.0, 1.0])[:b]
    safe = torch.tensor([1.0, 0.0, 0.0, 1.0])[:b]
    disturbance = torch.tensor([0.0, 0.0, 0.03, 0.0])[:b]
    return {"points": points, "mask": mask, "point": point, "rotation": rotation, "success": success, "safe": safe,
            "disturbance": disturbance}


def overfit(model, batch, loss_fn, steps: int, lr: float):
    torch.manual_seed(0)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    history = []
    for _ in range(steps):
        loss, parts = loss_fn(model, batch)
        history.append((loss.item(), {k: float(v) for k, v in parts.items()}))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return history


# ============================================================== direction-cvae


def test_direction_role_shapes_and_hemisphere():
    torch.manual_seed(0)
    model = create_model("direction-cvae", **DIR_TINY)
    assert isinstance(model, DirectionCVAE) and role_of(model) == "direction" and model.arch == "direction-cvae"
    for b, n, k in [(1, 40, 1), (3, 70, 7)]:
        points, _, mask = make_scene(b, n, seed=b)
        d = model.propose(points, mask, k)
        assert d.shape == (b, k, 3)
        assert torch.allclose(d.norm(dim=-1), torch.ones(b, k), atol=1e-5) and (d[..., 2] >= 0).all()
        s = model.score(points, mask, d)
        assert s.shape == (b, k) and ((s > 0) & (s <= 1)).all()
        d2, s2 = model(points, mask, k)
        assert d2.shape == (b, k, 3) and s2.shape == (b, k)
        best = model.select(points, mask, k)
        assert best.shape == (b, 3) and not best.requires_grad
        with_extra = model.select(points, mask, k, extra=hemisphere(5))
        assert with_extra.shape == (b, 3) and torch.allclose(with_extra.norm(dim=-1), torch.ones(b), atol=1e-5)
    # also without the object encoder
    small = create_model("direction-cvae", **{**DIR_TINY, "object_points": 0})
    assert small.object_encoder is None and small.propose(points, mask, 2).shape == (3, 2, 3)


def test_direction_select_picks_best_scored_candidate():
    torch.manual_seed(0)
    model = create_model("direction-cvae", **DIR_TINY)
    points, _, mask = make_scene(2, 48)
    torch.manual_seed(7)
    d, s = model(points, mask, 6)
    torch.manual_seed(7)
    best = model.select(points, mask, 6)
    assert torch.allclose(best, d[torch.arange(2), s.argmax(1)])


def test_direction_up_margin_prefers_up_unless_a_candidate_beats_it_by_the_margin():
    """up_margin None is the paper's rule (best proposal); a number adds up as a candidate, which
    wins unless the best other logit beats up's by the margin."""
    torch.manual_seed(0)
    model = create_model("direction-cvae", **DIR_TINY)
    points, _, mask = make_scene(3, 48)
    torch.manual_seed(7)
    plain = model.select(points, mask, 6)
    model.config = dataclasses.replace(model.config, up_margin=0.0)
    torch.manual_seed(7)
    cands, logits = model.candidate_logits(points, mask, 6)
    assert cands.shape == (3, 7, 3) and torch.equal(cands[:, -1], torch.tensor([0.0, 0.0, 1.0]).expand(3, 3))
    torch.manual_seed(7)
    assert torch.allclose(model.select(points, mask, 6), cands[torch.arange(3), logits.argmax(1)])
    gap = logits[:, :-1].max(1).values - logits[:, -1]
    assert torch.allclose(cands[:, :-1][torch.arange(3), logits[:, :-1].argmax(1)], plain)  # same proposals as without up
    model.config = dataclasses.replace(model.config, up_margin=float(gap.max()) + 1.0)
    torch.manual_seed(7)
    assert torch.equal(model.select(points, mask, 6), torch.tensor([0.0, 0.0, 1.0]).expand(3, 3))
    with pytest.raises(ValueError, match="up_margin"):
        create_model("direction-cvae", **{**DIR_TINY, "up_margin": float("inf")})


def test_calibrate_up_margin_picks_the_most_successful_cut_and_ties_to_up():
    from clutterbench.zoo.tasks import calibrate_up_margin

    # items 0-1: the model's direction succeeds where up fails, with large gaps; item 2: the model is
    # wrong and up right, with a small gap; item 3: both succeed. Best: a margin between 0.5 and 2.
    best_ok = np.array([True, True, False, True])
    up_ok = np.array([False, False, True, True])
    gap = np.array([3.0, 2.0, 0.5, 0.1])
    c = calibrate_up_margin(best_ok, up_ok, gap)
    assert 0.5 < c["up_margin"] < 2.0 and c["direction_success"] == 1.0
    assert c["direction_success_no_margin"] == 0.75 and c["up_direction_success"] == 0.5 and c["samples"] == 4
    # a model no better than up: always-up (the largest margin) wins the tie
    c = calibrate_up_margin(np.array([True, False]), np.array([True, False]), np.array([1.0, 2.0]))
    assert c["up_margin"] > 2.0 and c["direction_success"] == 0.5
    # no positive gap: margin 0 (up wins wherever it scores at least as high)
    assert calibrate_up_margin(np.array([False]), np.array([True]), np.array([-1.0]))["up_margin"] == 0.0


def test_direction_corridor_counts_what_lies_in_the_way():
    """A box with a neighbour beside it along +x: the corridor along +x holds the neighbour's points,
    the one along -x and the one up hold none; what leans from behind counts for -x."""
    from clutterbench.models.direction_corridor import corridor_features

    g = torch.Generator().manual_seed(0)
    own = (torch.rand(200, 3, generator=g) - 0.5) * 0.04 + torch.tensor([0.0, 0.0, 0.02])
    nb = (torch.rand(200, 3, generator=g) - 0.5) * 0.04 + torch.tensor([0.06, 0.0, 0.02])
    points = torch.cat([own, nb]).unsqueeze(0)
    mask = torch.arange(400).unsqueeze(0) < 200
    d = torch.tensor([[[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0]]])
    f = corridor_features(points, mask, d, (0.05, 0.1), (0.0, 0.01))
    counts = torch.expm1(f[0, :, :5])  # 4 corridors, then behind
    assert (counts[0, :4] > 0).all() and (counts[1, :4] == 0).all() and (counts[2, :4] == 0).all()
    assert counts[1, 4] > 0 and counts[0, 4] == 0  # for -x the neighbour is behind
    assert f.shape == (1, 3, 4 + 1 + 2 + 2 + 3)


def test_direction_corridor_learns_to_avoid_the_neighbour_and_keeps_the_role_contract():
    import dataclasses

    torch.manual_seed(0)
    model = create_model("direction-corridor", grid=9, hidden=(16,))
    g = torch.Generator().manual_seed(1)
    scenes = []
    for k in range(16):  # a neighbour on a random side; the directions towards it score badly
        side = 1.0 if k % 2 else -1.0
        own = (torch.rand(100, 3, generator=g) - 0.5) * 0.04 + torch.tensor([0.0, 0.0, 0.02])
        nb = (torch.rand(100, 3, generator=g) - 0.5) * 0.04 + torch.tensor([0.06 * side, 0.0, 0.02])
        scenes.append(torch.cat([own, nb]))
    points, mask = torch.stack(scenes), (torch.arange(200) < 100).expand(16, -1)
    dirs = model.grid_directions(points).expand(16, -1, -1)
    side = torch.tensor([1.0 if k % 2 else -1.0 for k in range(16)])
    scores = torch.where(dirs[..., 0] * side[:, None] > 0.5, 0.1, 1.0)
    opt = torch.optim.Adam(model.parameters(), 1e-2)
    for _ in range(150):
        loss, parts = model.loss({"points": points, "mask": mask, "directions": dirs, "scores": scores})
        opt.zero_grad()
        loss.backward()
        opt.step()
    chosen = model.select(points, mask)
    assert (chosen[:, 0] * side < 0.5).all(), "never towards the neighbour"
    assert model.propose(points, mask, 12).shape == (16, 12, 3) and model.score(points, mask, dirs).shape == (16, 9)
    model.config = dataclasses.replace(model.config, up_margin=1e6)
    assert torch.equal(model.select(points, mask), torch.tensor([0.0, 0.0, 1.0]).expand(16, 3))
    with pytest.raises(ValueError, match="grid must be 1 \\+ 2k"):
        create_model("direction-corridor", grid=4)


def test_direction_sampling_is_seed_deterministic_and_generator():
    model = create_model("direction-cvae", **DIR_TINY)
    points, _, mask = make_scene(2, 48)
    torch.manual_seed(3)
    a = model.propose(points, mask, 5)
    torch.manual_seed(3)
    b = model.propose(points, mask, 5)
    assert torch.equal(a, b)
    c = model.propose(points, mask, 5, generator=torch.Generator().manual_seed(3))
    d = model.propose(points, mask, 5, generator=torch.Generator().manual_seed(3))
    assert torch.equal(c, d)
    assert not torch.equal(model.propose(points, mask, 5), model.propose(points, mask, 5))


def test_direction_invalid_inputs_raise():
    model = create_model("direction-cvae", **DIR_TINY)
    points, _, mask = make_scene(2, 48)
    with pytest.raises(ValueError, match="no target point"):
        model.propose(points, torch.zeros_like(mask), 3)
    with pytest.raises(ValueError, match="positive integer"):
        model.propose(points, mask, 0)
    with pytest.raises(ValueError, match="mask must have shape"):
        model.propose(points, mask[:, :10], 3)
    with pytest.raises(ValueError, match="recon_loss"):
        DirectionCVAEConfig(recon_loss="l2")
    with pytest.raises(ValueError, match="min_good_score"):
        DirectionCVAEConfig(min_good_score=0.0)


def test_to_upper_hemisphere():
    v = torch.tensor([[0.0, 0.0, -2.0], [3.0, 4.0, 0.0], [1.0, -1.0, -1.0]])
    d = to_upper_hemisphere(v)
    assert torch.allclose(d[0], torch.tensor([0.0, 0.0, 1.0]))
    assert torch.allclose(d[1], torch.tensor([0.6, 0.8, 0.0]))
    assert torch.allclose(d[2], torch.tensor([1.0, -1.0, 1.0]) / math.sqrt(3))


def test_direction_loss_parts_and_overfit():
    torch.manual_seed(0)
    model = create_model("direction-cvae", **{**DIR_TINY, "score_hidden": (64, 64)})
    batch = direction_batch()
    loss, parts = model.loss(batch)
    assert loss.dim() == 0 and set(parts) == {"recon", "kl", "score_l1", "score_loss"}
    cfg = model.config
    # total = weighted parts; parts are computed with fresh noise, so re-seed for an exact check
    torch.manual_seed(1)
    loss, parts = model.loss(batch)
    expected = cfg.recon_weight * parts["recon"] + cfg.kl_weight * parts["kl"] + cfg.score_weight * parts["score_loss"]
    assert torch.allclose(loss.detach(), expected, atol=1e-6)
    # the score term is the error in -log(score) (it does not saturate when most scores are ~0)
    with torch.no_grad():
        logits = model.score_logits(batch["directions"], model.condition(batch["points"], batch["mask"]))
    log_err = (torch.nn.functional.logsigmoid(logits) - torch.log(batch["scores"].clamp_min(1e-6))).abs().mean()
    assert torch.allclose(parts["score_loss"], log_err, atol=1e-5)
    hist = overfit(model, batch, lambda m, b: m.loss(b), steps=300, lr=1e-2)
    first, last = hist[0][1], hist[-1][1]
    assert last["score_l1"] < 0.25 * first["score_l1"], (first, last)
    assert last["recon"] < 0.05 * first["recon"], (first, last)
    assert hist[-1][0] < 0.2 * hist[0][0]
    # the scorer ranks each item's best direction first
    with torch.no_grad():
        pred = model.score(batch["points"], batch["mask"], batch["directions"])
    assert torch.equal(pred.argmax(1), batch["scores"].argmax(1))
    # with one good direction per item, prior samples decode to it, and select() returns it
    best = batch["directions"][torch.arange(4), batch["scores"].argmax(1)]
    torch.manual_seed(0)
    proposals = model.propose(batch["points"], batch["mask"], 8)
    assert ((proposals * best[:, None]).sum(-1) > 0.95).all()
    assert ((model.select(batch["points"], batch["mask"], 8) * best).sum(-1) > 0.95).all()


def test_direction_listwise_score_loss_ranks_and_grid_candidates_are_scored():
    """score_loss="listwise" is the cross-entropy to the item's normalised scores and learns the
    ranking; grid_candidates puts the probe hemisphere among the candidates select() scores."""
    torch.manual_seed(0)
    model = create_model("direction-cvae", **{**DIR_TINY, "score_hidden": (64, 64), "score_loss": "listwise",
                                              "grid_candidates": 9})
    batch = direction_batch()
    with torch.no_grad():
        logits = model.score_logits(batch["directions"], model.condition(batch["points"], batch["mask"]))
    target = batch["scores"] / batch["scores"].sum(1, keepdim=True)
    expected = -(target * torch.log_softmax(logits, 1)).sum(1).mean()
    torch.manual_seed(1)
    _, parts = model.loss(batch)
    assert torch.allclose(parts["score_loss"], expected, atol=1e-5)
    hist = overfit(model, batch, lambda m, b: m.loss(b), steps=300, lr=1e-2)
    assert hist[-1][1]["score_loss"] < hist[0][1]["score_loss"]
    with torch.no_grad():
        pred = model.score(batch["points"], batch["mask"], batch["directions"])
    assert torch.equal(pred.argmax(1), batch["scores"].argmax(1))
    # the choice is among the proposals and the 9 grid directions, as if they were passed as extra
    from clutterbench.common.directions import hemisphere_directions

    grid = torch.from_numpy(hemisphere_directions(9)).float()
    torch.manual_seed(0)
    a = model.select(batch["points"], batch["mask"], 1)
    torch.manual_seed(0)
    b = model.select(batch["points"], batch["mask"], 1, extra=grid)
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="grid_candidates must be 0 or 1 \\+ 2k"):
        DirectionCVAEConfig(grid_candidates=4)
    with pytest.raises(ValueError, match="score_loss must be one of"):
        DirectionCVAEConfig(score_loss="l2")


def _blocked_scenes(b: int, g: torch.Generator):
    """A target blob at the origin and a blocker blob 6 cm away at a random azimuth; of 9 hemisphere
    directions those pointing at the blocker score low, the rest high."""
    from clutterbench.common.directions import hemisphere_directions

    dirs = torch.from_numpy(hemisphere_directions(9)).float()
    az = torch.rand(b, generator=g) * 2 * math.pi
    toward = torch.stack([az.cos(), az.sin(), torch.zeros(b)], -1)
    target = torch.randn(b, 32, 3, generator=g) * 0.01 + torch.tensor([0.0, 0.0, 0.03])
    blocker = torch.randn(b, 32, 3, generator=g) * 0.01 + torch.tensor([0.0, 0.0, 0.03]) + 0.06 * toward[:, None]
    points = torch.cat([target, blocker], 1)
    mask = torch.cat([torch.ones(b, 32, dtype=torch.bool), torch.zeros(b, 32, dtype=torch.bool)], 1)
    scores = torch.exp(-4.0 * (dirs[None] @ toward[..., None]).squeeze(-1).clamp_min(0.0))
    return {"points": points, "mask": mask, "directions": dirs.expand(b, -1, -1).clone(), "scores": scores}, toward


def test_direction_swept_scorer_learns_to_avoid_a_blocker_in_new_scenes():
    """The swept scorer, trained on random scenes, ranks the direction away from a blocker above the
    one toward it in scenes it never saw; select() follows it."""
    torch.manual_seed(0)
    model = create_model("direction-cvae", **{**DIR_TINY, "scorer": "swept", "swept_points": 64, "swept_hidden": (32, 32),
                                              "score_loss": "listwise", "grid_candidates": 9})
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(150):
        batch, _ = _blocked_scenes(16, g)
        loss, _ = model.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    test, toward = _blocked_scenes(32, torch.Generator().manual_seed(99))
    with torch.no_grad():
        s = model.score(test["points"], test["mask"], torch.stack([toward, -toward], 1))
        chosen = model.select(test["points"], test["mask"], 4)
    assert (s[:, 1] > s[:, 0]).float().mean() >= 0.9, s
    assert ((chosen * toward).sum(-1) < 0.5).float().mean() >= 0.9
    with pytest.raises(ValueError, match="scorer must be one of"):
        DirectionCVAEConfig(scorer="gnn")
    with pytest.raises(ValueError, match="the swept scorer needs the scene"):
        model.score_logits(test["directions"], model.condition(test["points"], test["mask"]))


def test_direction_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = create_model("direction-cvae", **DIR_TINY)
    points, _, mask = make_scene(2, 48)
    save_checkpoint(model, tmp_path / "ckpt", training={"steps": 0}, metrics={})
    clone = load_checkpoint(tmp_path / "ckpt")
    model.eval()
    assert isinstance(clone, DirectionCVAE) and clone.config == model.config
    for m in (model, clone):
        torch.manual_seed(11)
        m._out = m(points, mask, 4)
    assert torch.equal(model._out[0], clone._out[0]) and torch.equal(model._out[1], clone._out[1])
    d = hemisphere(5).expand(2, -1, -1)
    assert torch.equal(model.score(points, mask, d), clone.score(points, mask, d))


def test_direction_json_config_round_trip():
    model = create_model("direction-cvae", **DIR_TINY)
    cfg = json.loads(json.dumps(dataclasses.asdict(model.config)))
    clone = create_model("direction-cvae", **cfg)
    assert clone.config == model.config and isinstance(clone.config.sa_mlps[0], tuple)
    assert {k: v.shape for k, v in model.state_dict().items()} == {k: v.shape for k, v in clone.state_dict().items()}


def test_direction_golden_outputs():
    torch.manual_seed(0)
    model = create_model("direction-cvae", **DIR_TINY)
    points, _, mask = make_scene(2, 48, seed=5)
    scores = model.score(points, mask, hemisphere(5).expand(2, -1, -1))
    torch.manual_seed(0)
    d = model.propose(points, mask, 2)
    assert torch.allclose(scores[0, :3], torch.tensor(GOLDEN_DIRECTION_SCORES), atol=1e-5), scores[0, :3].tolist()
    assert torch.allclose(d[1, 0], torch.tensor(GOLDEN_DIRECTION_PROPOSAL), atol=1e-5), d[1, 0].tolist()


# ============================================================== affordance


def test_rotation_6d_round_trip_and_proper():
    r = rotation_from_6d(torch.randn(10, 6, generator=torch.Generator().manual_seed(0)))
    assert is_rotation(r)
    assert torch.allclose(rotation_from_6d(rotation_to_6d(r)), r, atol=1e-6)
    with pytest.raises(ValueError, match="last dimension of 6"):
        rotation_from_6d(torch.zeros(2, 5))


def test_affordance_role_shapes_and_rotations():
    torch.manual_seed(0)
    model = create_model("affordance", **AFF_TINY)
    assert isinstance(model, Affordance) and role_of(model) == "affordance"
    for b, n, k in [(1, 40, 1), (3, 70, 6)]:
        points, _, mask = make_scene(b, n, seed=b)
        s = model.point_scores(points, mask)
        assert s.shape == (b, n)
        assert torch.isfinite(s[mask]).all() and (s[mask] > -1).all() and (s[mask] < 1).all()
        assert (s[~mask] == float("-inf")).all()
        point = points[:, 0] + 0.001
        r = model.propose(points, mask, point, k)
        assert r.shape == (b, k, 3, 3) and is_rotation(r)
        p = model.score_grasps(points, mask, point, r)
        assert p.shape == (b, k) and ((p > 0) & (p < 1)).all()
        gp, gr = model.select(points, mask, k)
        assert gp.shape == (b, 3) and gr.shape == (b, 3, 3) and is_rotation(gr)
        # the selected point is the target's best-scoring cloud point
        assert torch.allclose(gp, points[torch.arange(b), s.argmax(1)])
        assert mask[torch.arange(b), s.argmax(1)].all()


def test_affordance_grouped_records_share_one_backbone_pass_with_the_same_result():
    """Grasps of one object (same scene and mask) run the backbone once per group; features,
    scores and loss equal the per-record computation."""
    torch.manual_seed(0)
    model = create_model("affordance", **AFF_TINY)
    points, _, mask = make_scene(2, 64)
    # records 0, 2, 3 grasp the first scene's target, record 1 the second's
    idx = torch.tensor([0, 1, 0, 0])
    p, m = points[idx], mask[idx]
    group = torch.tensor([5, 9, 5, 5])
    f_all, _ = model.point_features(p, m)
    f_grp, _ = model.point_features(p, m, group)
    assert torch.allclose(f_all, f_grp, atol=1e-6)
    point = p[torch.arange(4), m.float().argmax(1)]
    rot = torch.eye(3).expand(4, 1, 3, 3)
    assert torch.allclose(model.score_grasps(p, m, point, rot), model.score_grasps(p, m, point, rot, group), atol=1e-6)
    batch = {"points": p, "mask": m, "point": point, "rotation": rot[:, 0], "success": torch.tensor([1.0, 0, 1, 0]),
             "safe": torch.tensor([1.0, 0, 0, 0]), "disturbance": torch.tensor([0.0, 0.01, 0.02, 0.0])}
    torch.manual_seed(3)
    a, _ = model.loss(batch)
    torch.manual_seed(3)
    b, _ = model.loss({**batch, "group": group})
    assert torch.allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError, match="group must have shape"):
        model.point_features(p, m, torch.tensor([0, 1]))


def test_affordance_sampling_seed_deterministic():
    model = create_model("affordance", **AFF_TINY)
    points, _, mask = make_scene(2, 48)
    point = points[:, 0]
    torch.manual_seed(4)
    a = model.propose(points, mask, point, 3)
    torch.manual_seed(4)
    assert torch.equal(a, model.propose(points, mask, point, 3))


def test_combine_affordance_is_m1_minus_max_nearby_m2():
    # target points 0, 1, 2 (2 sits next to 0); other-object points 3, 4, 5
    points = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.15, 0, 0], [0.125, 0, 0]]])
    mask = torch.tensor([[True, True, True, False, False, False]])
    m1 = torch.tensor([[0.8, 0.8, 0.5, 0.3, 0.3, 0.3]])
    # point 3: M2-high within 3 cm of target 0 (2 cm) and of target 2 (1 cm);
    # point 4: M2-higher but 5 cm from target 1 (outside); point 5: low M2, 2.5 cm from target 1.
    # Target points have M2 = 1, which must never count (they are not *other* objects).
    m2 = torch.tensor([[1.0, 1.0, 1.0, 0.9, 0.95, 0.2]])
    out = combine_affordance(m1, m2, points, mask, radius=0.03)
    assert torch.allclose(out[0, :3], torch.tensor([0.8 - 0.9, 0.8 - 0.2, 0.5 - 0.9]), atol=1e-6)
    assert (out[0, 3:] == float("-inf")).all()
    # outside the radius nothing counts: 1 cm radius leaves only target 2 with a neighbour
    out = combine_affordance(m1, m2, points, mask, radius=0.015)
    assert torch.allclose(out[0, :3], torch.tensor([0.8, 0.8, 0.5 - 0.9]), atol=1e-6)
    # chunking does not change the result; neither does a batch of two
    big = combine_affordance(m1.repeat(2, 1), m2.repeat(2, 1), points.repeat(2, 1, 1), mask.repeat(2, 1), 0.03, chunk=2)
    assert torch.equal(big[1], combine_affordance(m1, m2, points, mask, 0.03)[0])


def test_point_scores_uses_network_heads_and_radius():
    torch.manual_seed(0)
    model = create_model("affordance", **{**AFF_TINY, "radius": 0.02})
    points, _, mask = make_scene(2, 64)
    feats, _ = model.point_features(points, mask)
    m1, m2 = model.head_scores(feats)
    assert torch.equal(model.point_scores(points, mask), combine_affordance(m1, m2, points, mask, 0.02))
    # a constant M2 = sigmoid(2) lowers exactly the target points that have an other-object point within 2 cm
    with torch.no_grad():
        model.m2[-1].weight.zero_()
        model.m2[-1].bias.fill_(2.0)
    s = model.point_scores(points, mask)
    d = torch.cdist(points, points)
    has = ((d < 0.02) & ~mask.unsqueeze(1)).any(-1)
    expected = torch.where(has, m1 - torch.sigmoid(torch.tensor(2.0)), m1)
    assert has[mask].any() and (~has[mask]).any()  # both cases occur
    assert torch.allclose(s[mask], expected[mask], atol=1e-6)


def test_affordance_loss_parts_and_overfit():
    torch.manual_seed(0)
    model = create_model("affordance", **AFF_TINY)
    batch = grasp_batch()
    loss, parts = model.loss(batch)
    assert loss.dim() == 0 and set(parts) == {"m1", "m2", "recon", "kl", "score"}
    assert all(torch.isfinite(v) for v in parts.values())
    hist = overfit(model, batch, lambda m, b: m.loss(b), steps=250, lr=3e-3)
    first, last = hist[0][1], hist[-1][1]
    assert first["m2"] > 0  # the batch has other-object points within the radius
    for key in ("m1", "m2", "score", "recon"):
        assert last[key] < 0.2 * first[key], (key, first, last)
    assert hist[-1][0] < 0.25 * hist[0][0]
    # the decoder reproduces the successful grasps' rotations (up to the gripper flip)
    with torch.no_grad():
        feats, mask = model.point_features(batch["points"], batch["mask"])
        cond, _ = model.grasp_condition(batch["points"], mask, feats, batch["point"])
        mu, _ = model.encode(batch["rotation"].unsqueeze(1), cond)
        r = model.decode(mu, cond).squeeze(1)
    flip = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))
    err = torch.minimum((r - batch["rotation"]).norm(dim=(-2, -1)), (r - batch["rotation"] @ flip).norm(dim=(-2, -1)))
    assert (err[batch["success"] > 0] < 0.3).all(), err


def test_affordance_m2_term_is_empty_without_neighbours():
    model = create_model("affordance", **{**AFF_TINY, "radius": 1e-4})
    loss, parts = model.loss(grasp_batch())
    assert parts["m2"] == 0 and torch.isfinite(loss)


def test_affordance_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = create_model("affordance", **AFF_TINY)
    points, _, mask = make_scene(2, 48)
    save_checkpoint(model, tmp_path / "aff", training={}, metrics={})
    clone = load_checkpoint(tmp_path / "aff")
    model.eval()
    assert torch.equal(model.point_scores(points, mask), clone.point_scores(points, mask))
    outs = []
    for m in (model, clone):
        torch.manual_seed(2)
        outs.append(m.select(points, mask, 4))
    assert torch.equal(outs[0][0], outs[1][0]) and torch.equal(outs[0][1], outs[1][1])


def test_affordance_json_config_round_trip():
    model = create_model("affordance", **AFF_TINY)
    cfg = json.loads(json.dumps(dataclasses.asdict(model.config)))
    clone = create_model("affordance", **cfg)
    assert clone.config == model.config
    assert {k: v.shape for k, v in model.state_dict().items()} == {k: v.shape for k, v in clone.state_dict().items()}


def test_affordance_golden_outputs():
    torch.manual_seed(0)
    model = create_model("affordance", **AFF_TINY)
    points, _, mask = make_scene(2, 48, seed=5)
    s = model.point_scores(points, mask)
    torch.manual_seed(0)
    r = model.propose(points, mask, points[:, 0], 1)
    assert torch.allclose(s[0][mask[0]][:3], torch.tensor(GOLDEN_AFFORDANCE_SCORES), atol=1e-5), s[0][mask[0]][:3].tolist()
    assert torch.allclose(r[1, 0, :, 2], torch.tensor(GOLDEN_AFFORDANCE_APPROACH), atol=1e-5), r[1, 0, :, 2].tolist()


# ============================================================== safepicking


def policy_inputs(b: int = 2, n: int = 6, seed: int = 0):
    points, labels, _ = make_scene(b, 96, n_objects=n, seed=seed)
    feats = object_pose_map(points, labels, n)
    valid = torch.ones(b, n, dtype=torch.bool)
    return points, labels, feats, valid


def test_object_pose_map_features():
    # one axis-aligned 10 x 4 x 2 cm box of 8 corner points at (0.3, 0.1, 0.01), one missing object, padding -1
    corners = torch.tensor([[x, y, z] for x in (-0.05, 0.05) for y in (-0.02, 0.02) for z in (-0.01, 0.01)])
    points = torch.cat([corners + torch.tensor([0.3, 0.1, 0.01]), torch.zeros(2, 3)]).unsqueeze(0)
    labels = torch.tensor([[0] * 8 + [-1, -1]])
    f = object_pose_map(points, labels, 2)
    assert f.shape == (1, 2, NUM_FEATURES)
    assert torch.allclose(f[0, 0, :3], torch.tensor([0.3, 0.1, 0.01]), atol=1e-6)
    assert torch.allclose(f[0, 0, 3:6], torch.tensor([0.1, 0.04, 0.02]), atol=1e-6)
    axes = f[0, 0, 6:15].view(3, 3)
    assert torch.allclose(axes.abs(), torch.eye(3), atol=1e-6) and is_rotation(axes.T.unsqueeze(0))
    assert torch.allclose(f[0, 0, 15:19], torch.tensor([0.0, 0.02, 1.0, 0.8]), atol=1e-6)
    assert (f[0, 1] == 0).all()  # not observed


def test_safepicking_shapes_padding_and_loss():
    torch.manual_seed(0)
    model = create_model("safepicking", **SP_TINY)
    assert isinstance(model, SafePicking) and role_of(model) == "policy"
    assert model.motion_directions().shape == (5, 3)
    for b, n in [(1, 3), (3, 7)]:
        points, labels, feats, valid = policy_inputs(b, n, seed=n)
        assert model.object_features(points, labels, n).shape == (b, n, NUM_FEATURES)
        valid[:, -1] = False
        v = model(feats, valid, torch.zeros(b, dtype=torch.long))
        assert v.shape == (b, n, 5) and ((v[:, :-1] > 0) & (v[:, :-1] < 1)).all() and (v[:, -1] == 0).all()
        target = torch.rand(b, n, 5)
        target[0, 0, 0] = float("nan")
        loss = model.loss(v, target, valid)
        keep = valid.unsqueeze(-1).expand_as(v).clone()
        keep[0, 0, 0] = False
        assert torch.allclose(loss, (v - target)[keep].abs().mean())
    with pytest.raises(ValueError, match="valid object"):
        model(feats, valid, torch.full((3,), 6))
    with pytest.raises(ValueError, match="num_motions"):
        create_model("safepicking", num_motions=4)


def test_safepicking_permutation_equivariance():
    torch.manual_seed(0)
    model = create_model("safepicking", **SP_TINY)
    _, _, feats, valid = policy_inputs(2, 6)
    target = torch.tensor([2, 2])
    v = model(feats, valid, target)
    perm = torch.tensor([5, 3, 2, 0, 1, 4])  # target stays in slot 2, the others are shuffled
    vp = model(feats[:, perm], valid[:, perm], target)
    assert torch.allclose(vp, v[:, perm], atol=1e-5)
    perm = torch.tensor([2, 4, 0, 1, 5, 3])  # the target moves to slot 0
    vp = model(feats[:, perm], valid[:, perm], torch.tensor([0, 0]))
    assert torch.allclose(vp, v[:, perm], atol=1e-5)
    # the values depend on which object is the target
    assert not torch.allclose(model(feats, valid, torch.tensor([1, 1])), v, atol=1e-4)


def test_safepicking_padding_does_not_affect_valid_objects():
    torch.manual_seed(0)
    model = create_model("safepicking", **SP_TINY)
    _, _, feats, valid = policy_inputs(2, 4)
    target = torch.tensor([1, 3])
    ref = model(feats, valid, target)
    garbage = torch.randn(2, 3, NUM_FEATURES) * 1e3
    padded = torch.cat([feats, garbage], 1)
    pvalid = torch.cat([valid, torch.zeros(2, 3, dtype=torch.bool)], 1)
    out = model(padded, pvalid, target)
    assert torch.allclose(out[:, :4], ref, atol=1e-6) and (out[:, 4:] == 0).all()


def test_safepicking_overfit():
    torch.manual_seed(0)
    model = create_model("safepicking", **SP_TINY)
    _, _, feats, valid = policy_inputs(4, 6)
    valid[1, 4:] = False
    target = torch.tensor([0, 1, 2, 3])
    target_values = torch.rand(4, 6, 5, generator=torch.Generator().manual_seed(9))
    hist = overfit(model, None, lambda m, _: (m.loss(m(feats, valid, target), target_values, valid), {}), steps=300, lr=3e-3)
    assert hist[-1][0] < 0.3 * hist[0][0], (hist[0][0], hist[-1][0])


def test_safepicking_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    model = create_model("safepicking", **SP_TINY)
    _, _, feats, valid = policy_inputs(2, 5)
    save_checkpoint(model, tmp_path / "sp", training={}, metrics={})
    clone = load_checkpoint(tmp_path / "sp")
    model.eval()
    t = torch.tensor([0, 4])
    assert torch.equal(model(feats, valid, t), clone(feats, valid, t))


def test_safepicking_json_config_round_trip():
    model = create_model("safepicking", **SP_TINY)
    cfg = json.loads(json.dumps(dataclasses.asdict(model.config)))
    clone = create_model("safepicking", **cfg)
    assert clone.config == model.config
    assert {k: v.shape for k, v in model.state_dict().items()} == {k: v.shape for k, v in clone.state_dict().items()}


def test_safepicking_golden_outputs():
    torch.manual_seed(0)
    model = create_model("safepicking", **SP_TINY)
    _, _, feats, valid = policy_inputs(1, 4, seed=5)
    v = model(feats, valid, torch.tensor([1]))
    assert torch.allclose(v[0, 0, :3], torch.tensor(GOLDEN_POLICY_VALUES), atol=1e-5), v[0, 0, :3].tolist()


def test_multi_step_rule():
    values = torch.tensor([[[0.95, 0.2], [0.1, 0.7], [0.3, 0.99], [0.4, 0.1]]]).repeat(3, 1, 1)
    valid = torch.ones(3, 4, dtype=torch.bool)
    near = torch.tensor([[True, False, False, True]]).repeat(3, 1)
    # item 0: target 0 is good enough -> target, motion 0
    # item 1: target 1 below threshold -> best near blocker (3 beats 0? 0: 0.95, 3: 0.4) -> object 0
    # item 2: target 2, near only contains 0 and 3 -> object 0 (2's own 0.99 >= threshold -> target)
    obj, motion = choose_action(values, valid, torch.tensor([0, 1, 2]), near, min_retrieve_value=0.9)
    assert obj.tolist() == [0, 0, 2] and motion.tolist() == [0, 0, 1]
    # no blockers near -> retrieve the target anyway
    obj, motion = choose_action(values, valid, torch.tensor([1, 1, 1]), torch.zeros_like(near), min_retrieve_value=0.9)
    assert obj.tolist() == [1, 1, 1] and motion.tolist() == [1, 1, 1]


def test_near_target():
    points = torch.tensor([[[0.0, 0, 0], [0.03, 0, 0], [0.2, 0, 0], [0.01, 0, 0]]])
    labels = torch.tensor([[0, 1, 2, -1]])
    near = near_target(points, labels, torch.tensor([0]), 4, distance=0.04)
    assert near.tolist() == [[False, True, False, False]]
