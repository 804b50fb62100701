"""Tests for the ablation / baseline architectures: ``ldp-object`` (w/o PR), ``allpairs`` (w/o RB)
and ``rd-gnn`` (RD-GNN). Configs are tiny so the file runs in well under a minute on a shared CPU."""

from __future__ import annotations

import json
from dataclasses import asdict

import pytest
import torch
import torch.nn.functional as F
from clutterbench.models import create_model, list_models
from clutterbench.models.allpairs import AllPairs, AllPairsConfig
from clutterbench.models.ldp_object import LDPObject, LDPObjectConfig, object_descriptor
from clutterbench.models.rd_gnn import INVALID_LOGIT, RDGNN, RDGNNConfig, relation_mask
from clutterbench.models.roles import role_of
from clutterbench.zoo.checkpoint import load_checkpoint, save_checkpoint

TINY = {
    "ldp-object": {"hidden": (32, 32), "num_particles": 32},
    "allpairs": {
        "num_particles": 32, "sa_centers": (16, 8), "sa_radii": (0.05, 0.3), "sa_neighbors": (8, 8), "sa_mlps": ((16,), (32,)),
        "global_mlp": (32,), "fp_mlps": ((32,), (32,), (32,)), "head_hidden": (32,),
    },
    "rd-gnn": {"points_per_object": 16, "point_mlp": (16, 32), "hidden": 32, "layers": 2, "heads": 2, "edge_hidden": (32,)},
}
DYNAMICS = ("ldp-object", "allpairs")
ARCHS = (*DYNAMICS, "rd-gnn")

# First outputs of tiny models built after torch.manual_seed(0) on the seeded inputs below
# (golden_inputs). A change here means the architecture (or its init order) changed.
GOLDEN = {
    "ldp-object": [0.1854424, 0.1564362, 0.1663495, 0.1445607],
    "allpairs": [0.1154701, 0.1088842, 0.1290552, 0.0899429],
    "rd-gnn": [0.04701249, 0.09659027, 0.06873684, 0.1671592],
}
# allpairs with the ball query of the checkpoints before issue 14 (first k by index): the old golden values
GOLDEN_INDEX_GROUPING = [0.1048788, 0.06525779, 0.1279452, 0.06381342]


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    """The tensors here are tiny: intra-op threads only add contention on a shared CPU (~10x slower)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def tiny(arch: str, seed: int = 0, **extra):
    torch.manual_seed(seed)
    return create_model(arch, **{**TINY[arch], **extra})


# ------------------------------------------------------------------------------------- data


def make_pairs(b=8, r=32, seed=0, distances=(0.07,)):
    """O_i: 6 cm box at the origin; O_j: 6 cm box at ``dist`` along +-d. Label 1 iff O_j is ahead of O_i.

    ``distances`` cycles over the batch (pairs of samples share a distance, one ahead, one behind).
    """
    g = torch.Generator().manual_seed(seed)
    direction = F.normalize(torch.randn(b, 3, generator=g), dim=-1)
    sign = torch.tensor([1.0, -1.0]).repeat((b + 1) // 2)[:b]
    dist = torch.tensor([distances[(k // 2) % len(distances)] for k in range(b)])
    pts_i = (torch.rand(b, r, 3, generator=g) - 0.5) * 0.06
    pts_j = (torch.rand(b, r, 3, generator=g) - 0.5) * 0.06 + ((dist * sign)[:, None] * direction)[:, None]
    return pts_i, pts_j, direction, (sign > 0).float()


def make_scenes(n_objects=(3, 5, 4), num_points=192, seed=0, occluded=((1, 2),), pad=((2, 40),)):
    """Box-shaped objects scattered on a 40 cm table, points split evenly among the visible objects.

    ``occluded``: (item, object) pairs that get no points; ``pad``: (item, count) -- the last
    ``count`` points of the item are padding (label -1, placed far away at 5 m).
    Target ``[b, i, j]`` = 1 iff ``c_j`` is above ``c_i`` and within 12 cm horizontally.
    """
    g = torch.Generator().manual_seed(seed)
    batch, n = len(n_objects), max(n_objects)
    points = torch.zeros(batch, num_points, 3)
    labels = torch.full((batch, num_points), -1, dtype=torch.long)
    target = torch.zeros(batch, n, n)
    occ, padding = {}, dict(pad)
    for b, k in occluded:
        occ.setdefault(b, set()).add(k)
    for b, nb in enumerate(n_objects):
        centers = torch.rand(nb, 3, generator=g) * torch.tensor([0.4, 0.4, 0.2]) + torch.tensor([0.0, 0.0, 0.03])
        half = 0.015 + torch.rand(nb, 3, generator=g) * 0.025
        visible = [k for k in range(nb) if k not in occ.get(b, set())]
        used = num_points - padding.get(b, 0)
        owner = torch.tensor(visible)[torch.arange(used) % len(visible)]
        labels[b, :used] = owner
        points[b, :used] = centers[owner] + (torch.rand(used, 3, generator=g) * 2 - 1) * half[owner]
        points[b, used:] = 5.0
        dz = centers[None, :, 2] - centers[:, None, 2]
        dxy = (centers[None, :, :2] - centers[:, None, :2]).norm(dim=-1)
        target[b, :nb, :nb] = ((dz > 0) & (dxy < 0.12)).float()
    return points, labels, torch.tensor(n_objects), target


def golden_inputs(arch: str):
    if arch == "rd-gnn":
        points, labels, n, _ = make_scenes(seed=11)
        return points, labels, n
    pts_i, pts_j, d, _ = make_pairs(b=4, seed=11)
    return pts_i, pts_j, d


def run(model, inputs):
    return model(*inputs)


def first_values(arch: str, out: torch.Tensor) -> list[float]:
    if arch == "rd-gnn":
        mask = relation_mask(golden_inputs(arch)[2], out.shape[1])
        return out[mask][:4].tolist()
    return out[:4].tolist()


# ------------------------------------------------------------------------------------- common


def test_registered_with_roles():
    assert {"ldp-object", "allpairs", "rd-gnn"} <= set(list_models())
    for arch, cls, role in [("ldp-object", LDPObject, "dynamics"), ("allpairs", AllPairs, "dynamics"), ("rd-gnn", RDGNN, "graph")]:
        model = tiny(arch)
        assert isinstance(model, cls) and model.arch == arch and role_of(model) == role


@pytest.mark.parametrize("arch", ARCHS)
def test_config_json_round_trip(arch):
    model = tiny(arch)
    cfg = json.loads(json.dumps(asdict(model.config)))
    clone = create_model(arch, **cfg)
    assert clone.config == model.config
    assert {k: v.shape for k, v in clone.state_dict().items()} == {k: v.shape for k, v in model.state_dict().items()}
    # defaults round-trip too
    default = create_model(arch)
    assert create_model(arch, **json.loads(json.dumps(asdict(default.config)))).config == default.config


@pytest.mark.parametrize("arch", ARCHS)
def test_save_load_round_trip(arch, tmp_path):
    model = tiny(arch).eval()
    inputs = golden_inputs(arch)
    save_checkpoint(model, tmp_path / "ck", training={"test": True}, metrics={})
    loaded = load_checkpoint(tmp_path / "ck")
    assert type(loaded) is type(model) and loaded.config == model.config and not loaded.training
    with torch.no_grad():
        assert torch.equal(run(model, inputs), run(loaded, inputs))


@pytest.mark.parametrize("arch", ARCHS)
def test_eval_forward_is_deterministic(arch):
    inputs = golden_inputs(arch)
    a, b = tiny(arch, seed=5).eval(), tiny(arch, seed=5).eval()
    with torch.no_grad():
        out = run(a, inputs)
        assert torch.equal(out, run(a, inputs))
        assert torch.equal(out, run(b, inputs))


@pytest.mark.parametrize("arch,extra", [(a, {}) for a in ARCHS] + [("allpairs", {"grouping": "index"})])
def test_golden_outputs(arch, extra):
    model = tiny(arch, **extra).eval()
    with torch.no_grad():
        got = first_values(arch, run(model, golden_inputs(arch)))
    want = GOLDEN_INDEX_GROUPING if extra else GOLDEN[arch]
    assert got == pytest.approx(want, abs=1e-5), got


@pytest.mark.parametrize("arch", ARCHS)
def test_invalid_config_values_raise(arch):
    bad = {"ldp-object": {"length_scale": 0.0}, "allpairs": {"sa_radii": (0.05,)}, "rd-gnn": {"hidden": 30, "heads": 4}}[arch]
    with pytest.raises(ValueError):
        create_model(arch, **bad)


# ------------------------------------------------------------------------------------- dynamics role


@pytest.mark.parametrize("arch", DYNAMICS)
def test_dynamics_shapes_and_predict_proba(arch):
    model = tiny(arch)
    for b, r_i, r_j in [(1, 32, 32), (3, 16, 40), (5, 64, 8)]:
        pts_i, pts_j, d, _ = make_pairs(b=b, r=max(r_i, r_j))
        logits = model(pts_i[:, :r_i], pts_j[:, :r_j], d)
        assert logits.shape == (b,) and logits.dtype == torch.float32 and torch.isfinite(logits).all()
    pts_i, pts_j, d, y = make_pairs(b=4)
    model.train()
    p = model.predict_proba(pts_i, pts_j, d)
    assert p.shape == (4,) and not p.requires_grad and ((p > 0) & (p < 1)).all() and model.training
    loss = model.loss(model(pts_i, pts_j, d), y, pos_weight=2.0)
    assert loss.dim() == 0 and torch.isfinite(loss)


@pytest.mark.parametrize("arch", DYNAMICS)
def test_dynamics_input_errors(arch):
    model = tiny(arch)
    pts_i, pts_j, d, _ = make_pairs(b=4)
    with pytest.raises(ValueError, match="batch mismatch"):
        model(pts_i, pts_j[:3], d)
    with pytest.raises(ValueError, match="batch mismatch"):
        model(pts_i, pts_j, d[:2])
    with pytest.raises(ValueError):
        model(pts_i[..., :2], pts_j, d)


@pytest.mark.parametrize("arch", DYNAMICS)
def test_dynamics_translation_invariance_and_direction_scale(arch):
    model = tiny(arch).eval()
    pts_i, pts_j, d, _ = make_pairs(b=4)
    shift = torch.tensor([0.31, -0.22, 0.75])
    base = model.predict_proba(pts_i, pts_j, d)
    assert torch.allclose(base, model.predict_proba(pts_i + shift, pts_j + shift, d), atol=1e-5)
    assert torch.allclose(base, model.predict_proba(pts_i, pts_j, 3.0 * d), atol=1e-6)
    assert not torch.allclose(base, model.predict_proba(pts_i, pts_j, -d), atol=1e-6)


@pytest.mark.parametrize("arch", DYNAMICS)
def test_dynamics_overfits_tiny_batch(arch):
    # allpairs also gets far pairs, labelled "moves" only when near *and* ahead.
    if arch == "allpairs":
        pts_i, pts_j, d, y = make_pairs(b=16, distances=(0.07, 0.5, 0.1, 0.35))
        far = (pts_j.mean(1) - pts_i.mean(1)).norm(dim=-1) > 0.2
        y = y * (~far).float()
    else:
        pts_i, pts_j, d, y = make_pairs(b=16)
    model = tiny(arch)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    initial = model.loss(model(pts_i, pts_j, d), y).item()
    for _ in range(300):
        loss = model.loss(model(pts_i, pts_j, d), y)
        if loss.item() < initial / 30:
            break
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < initial / 30, (initial, loss.item())
    assert ((model.predict_proba(pts_i, pts_j, d) > 0.5).float() == y).all()


# ------------------------------------------------------------------------------------- ldp-object


def moment_preserving_replacement(pts: torch.Tensor, k: int = 8, seed: int = 0) -> torch.Tensor:
    """Replace the ``k`` points nearest the centroid by other points with the same mean and scatter.

    With ``H`` the (3, k) deviations of the group from its mean and ``Q`` a random orthogonal (k, k)
    matrix fixing the all-ones vector, ``H Q`` has the same mean (0) and the same ``H H^T``, so the
    cloud's centroid and covariance are unchanged; the group stays well inside the bounding box.
    """
    g = torch.Generator().manual_seed(seed)
    x = pts.double().clone()
    idx = (x - x.mean(0)).norm(dim=-1).argsort()[:k]
    group = x[idx]
    mean = group.mean(0)
    h = (group - mean).T  # (3, k)
    ones = torch.ones(k, 1, dtype=torch.float64) / k**0.5
    basis = torch.linalg.qr(torch.cat([ones, torch.randn(k, k - 1, generator=g, dtype=torch.float64)], 1))[0][:, 1:]
    rot = torch.linalg.qr(torch.randn(k - 1, k - 1, generator=g, dtype=torch.float64))[0]
    q = ones @ ones.T + basis @ rot @ basis.T
    x[idx] = (h @ q).T + mean
    return x.float()


def test_ldp_object_ignores_particle_order_and_detail():
    model = tiny("ldp-object").eval()
    pts_i, pts_j, d, _ = make_pairs(b=4, r=64)
    base = model.predict_proba(pts_i, pts_j, d)
    perm = torch.randperm(64, generator=torch.Generator().manual_seed(3))
    assert torch.allclose(base, model.predict_proba(pts_i[:, perm], pts_j[:, perm.flip(0)], d), atol=1e-6)

    new_j = torch.stack([moment_preserving_replacement(p, seed=s) for s, p in enumerate(pts_j)])
    # really different particles: the replaced ones are not in the original cloud ...
    dist = torch.cdist(new_j, pts_j).amin(-1)
    assert (dist > 1e-4).sum(-1).min() >= 4
    # ... but the same object-level descriptor, hence the same prediction
    s = model.config.length_scale
    for a, b in zip(object_descriptor(pts_j, s), object_descriptor(new_j, s)):
        assert torch.allclose(a, b, atol=1e-5)
    assert torch.allclose(base, model.predict_proba(pts_i, new_j, d), atol=1e-5)
    # whereas the particle LDP sees the change
    ldp = create_model("ldp-particle", num_particles=64, sa_centers=(16, 8), sa_neighbors=(8, 8), sa_mlps=((16,), (32,)),
                       global_mlp=(32,), fp_mlps=((32,), (32,), (32,)), head_hidden=(16,))
    assert not torch.allclose(ldp.predict_proba(pts_i, pts_j, d), ldp.predict_proba(pts_i, new_j, d), atol=1e-7)


def test_ldp_object_descriptor_layout():
    # a 2 x 4 x 6 cm box's corners: box +-(1, 2, 3) cm about (1, 1, 1) m, principal stds 1, 2, 3 cm
    corners = torch.tensor([[sx * 0.01, sy * 0.02, sz * 0.03] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) + 1.0
    desc, c, lo, hi = object_descriptor(corners[None], 0.1)
    assert torch.allclose(c, torch.ones(1, 3))
    assert torch.allclose(lo, torch.tensor([[0.99, 0.98, 0.97]])) and torch.allclose(hi, torch.tensor([[1.01, 1.02, 1.03]]))
    assert torch.allclose(desc[0, :6], torch.tensor([-0.1, -0.2, -0.3, 0.1, 0.2, 0.3]), atol=1e-5)
    assert torch.allclose(desc[0, 6:12], torch.tensor([1, 4, 9, 0, 0, 0]) / 14.0, atol=1e-5)
    assert torch.allclose(desc[0, 12:], torch.tensor([0.3, 0.2, 0.1]), atol=1e-5)
    assert LDPObjectConfig(hidden=[8, 8]).hidden == (8, 8)


# ------------------------------------------------------------------------------------- allpairs


def test_allpairs_far_pairs():
    model = tiny("allpairs").eval()
    near = make_pairs(b=4, distances=(0.07,))
    far = make_pairs(b=4, distances=(0.8,))
    p_far = model.predict_proba(*far[:3])
    assert p_far.shape == (4,) and torch.isfinite(p_far).all()
    assert not torch.allclose(model.predict_proba(*near[:3]), p_far, atol=1e-4)
    # the offset channels carry the centroid offset, which the network sees for every point
    xyz, feats = model.build_cloud(*far[:3])
    offset = (far[1].mean(1) - far[0].mean(1)) / model.config.offset_scale
    assert torch.allclose(feats[:, 0, 5:8], offset, atol=1e-6) and torch.allclose(feats[:, -1, 5:8], -offset, atol=1e-6)
    assert torch.allclose(feats[:, :, 8], offset.norm(dim=-1, keepdim=True).expand(-1, feats.shape[1]), atol=1e-6)
    assert torch.allclose(xyz[:, :32].mean(1), torch.zeros(4, 3), atol=1e-6)
    assert AllPairsConfig(sa_mlps=[[8], [8]], sa_centers=[4, 2], sa_radii=[0.1, 0.2], sa_neighbors=[4, 4],
                          fp_mlps=[[8], [8], [8]]).sa_mlps == ((8,), (8,))


# ------------------------------------------------------------------------------------- rd-gnn


def test_rd_gnn_shapes_padding_and_loss_mask():
    model = tiny("rd-gnn").eval()
    points, labels, n, target = make_scenes()
    with torch.no_grad():
        out = model(points, labels, n)
    assert out.shape == (3, 5, 5) and torch.isfinite(out).all()
    mask = relation_mask(n, 5)
    assert (out[~mask] == INVALID_LOGIT).all() and (out[mask] != INVALID_LOGIT).all()
    # each item equals the item alone (other items and their n do not leak in); padding points are ignored
    for b in range(3):
        nb, keep = int(n[b]), labels[b] >= 0
        with torch.no_grad():
            alone = model(points[b : b + 1, keep], labels[b : b + 1, keep], n[b : b + 1])
        assert alone.shape == (1, nb, nb)
        assert torch.allclose(alone[0], out[b, :nb, :nb], atol=1e-5)
    with torch.no_grad():  # int32 labels / counts (as stored in the clutters shards) are accepted
        assert torch.equal(model(points, labels.int(), n.int()), out)
    moved = points.clone()
    moved[labels < 0] = -3.0
    with torch.no_grad():
        assert torch.allclose(model(moved, labels, n), out, atol=1e-6)
    # B = 1, single object: no edges at all, still a (1, 1, 1) output and a zero (finite) loss
    one = model(points[:1, :50], torch.zeros(1, 50, dtype=torch.long), torch.tensor([1]))
    assert one.shape == (1, 1, 1) and model.loss(one, torch.zeros(1, 1, 1), torch.tensor([1])).item() == 0.0

    # the loss ignores the diagonal and padded entries, in target and in logits
    logits = torch.randn(3, 5, 5, requires_grad=True)
    ref = model.loss(logits, target, n)
    junk = target.clone()
    junk[~mask] = 1.0
    noisy = logits.detach().clone()
    noisy[~mask] = 50.0
    assert torch.allclose(ref, model.loss(logits, junk, n)) and torch.allclose(ref, model.loss(noisy, target, n))
    expected = F.binary_cross_entropy_with_logits(logits[mask], target[mask])
    assert torch.allclose(ref, expected)
    assert model.loss(logits, target, n, pos_weight=3.0) > ref
    ref.backward()
    assert (logits.grad[~mask] == 0).all()


def test_rd_gnn_input_errors():
    model = tiny("rd-gnn")
    points, labels, n, target = make_scenes()
    with pytest.raises(ValueError, match="labels must be"):
        model(points, labels[:2], n)
    with pytest.raises(ValueError, match="n_objects must be"):
        model(points, labels, n[:2])
    with pytest.raises(ValueError, match="n_objects"):
        model(points, labels, torch.tensor([2, 5, 4]))  # item 0 has label 2
    with pytest.raises(ValueError, match="target shape"):
        model.loss(torch.zeros(3, 5, 5), target[:, :4, :4], n)


def test_rd_gnn_permutation_equivariance_and_occluded_rows():
    model = tiny("rd-gnn").eval()
    points, labels, n, _ = make_scenes(n_objects=(5, 4), occluded=((0, 1),), pad=())
    perm = torch.tensor([3, 0, 4, 1, 2])  # object k of item 0 becomes object perm[k]
    relabelled = labels.clone()
    relabelled[0] = perm[labels[0]]
    with torch.no_grad():
        out = model(points, labels, n)
        new = model(points, relabelled, n)
    assert torch.allclose(new[0][perm][:, perm], out[0], atol=1e-5)
    assert torch.allclose(new[1], out[1], atol=1e-6)

    # occluded object 1 of item 0: no points, still a full row and column, driven by the learned embedding
    assert not (labels[0] == 1).any()
    assert torch.isfinite(out[0, 1]).all() and (out[0, 1, [0, 2, 3, 4]] != INVALID_LOGIT).all()
    with torch.no_grad():
        model.unseen.add_(1.0)
        changed = model(points, labels, n)
    assert not torch.allclose(changed[0, 1], out[0, 1]) and not torch.allclose(changed[0, :, 1], out[0, :, 1])
    assert torch.allclose(changed[1], out[1], atol=1e-6)  # item 1 has no occluded object


def test_rd_gnn_overfits_tiny_batch():
    points, labels, n, target = make_scenes(n_objects=(5, 6, 4, 6), seed=2, occluded=(), pad=((1, 30),))
    assert target.sum() > 3
    model = tiny("rd-gnn")
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    initial = model.loss(model(points, labels, n), target, n).item()
    for _ in range(300):
        loss = model.loss(model(points, labels, n), target, n)
        if loss.item() < initial / 30:
            break
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < initial / 30, (initial, loss.item())
    mask = relation_mask(n, target.shape[1])
    pred = model.predict_proba(points, labels, n) > 0.5
    assert (pred[mask] == (target[mask] > 0.5)).all()
    assert RDGNNConfig(point_mlp=[8], edge_hidden=[4]).point_mlp == (8,)
