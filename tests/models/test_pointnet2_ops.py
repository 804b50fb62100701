"""Tests for clutterbench.models.pointnet2 (pure-torch PointNet++)."""

import pytest
import torch

from clutterbench.models.pointnet2 import (
    FeaturePropagation,
    GlobalSetAbstraction,
    PointNet2Cls,
    PointNet2Seg,
    SetAbstraction,
    ball_query,
    farthest_point_sample,
    index_points,
    square_distance,
)

# Small networks keep the suite fast on 2 shared cores.
SMALL = dict(
    sa_centers=(32, 8),
    sa_radii=(0.05, 0.15),
    sa_neighbors=(8, 8),
    sa_mlps=((16, 16), (16, 32)),
    global_mlp=(32,),
)


def rand_cloud(b, n, seed=0, scale=0.1):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 3, generator=g) * scale


# ------------------------------------------------------------------ FPS


def test_fps_distinct_and_starts_at_zero():
    xyz = rand_cloud(3, 50)
    idx = farthest_point_sample(xyz, 50)
    assert idx.shape == (3, 50) and idx.dtype == torch.long
    assert (idx[:, 0] == 0).all()
    for row in idx:
        assert sorted(row.tolist()) == list(range(50))


def test_fps_distinct_with_duplicate_points():
    xyz = torch.zeros(2, 10, 3)
    xyz[:, 5:] = 1.0
    idx = farthest_point_sample(xyz, 10)
    for row in idx:
        assert len(set(row.tolist())) == 10


def test_fps_known_small_sets():
    line = torch.tensor([[0.0], [1.0], [2.0], [10.0], [5.0], [9.0]])
    line = torch.cat([line, torch.zeros(6, 2)], dim=1)
    # Unit square corners plus centre (and one duplicate corner to fill N=6).
    square = torch.tensor(
        [[0, 0, 0], [0.5, 0.5, 0], [1, 1, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0]], dtype=torch.float32
    )
    idx = farthest_point_sample(torch.stack([line, square]), 4)
    # line: 0 -> 10 (far end) -> 5 (middle of the gap) -> 2.
    assert idx[0].tolist() == [0, 3, 4, 2]
    # square: origin -> opposite corner -> the two remaining corners (tie -> lower index first).
    assert idx[1].tolist() == [0, 2, 3, 4]


def test_fps_rejects_too_many_samples():
    with pytest.raises(ValueError):
        farthest_point_sample(rand_cloud(1, 5), 6)


def test_fps_accepts_grad_input():
    xyz = rand_cloud(2, 20).requires_grad_()
    assert farthest_point_sample(xyz, 5).shape == (2, 5)


# ------------------------------------------------------------ ball query


def test_ball_query_matches_brute_force():
    xyz = rand_cloud(2, 60, seed=1)
    centers = index_points(xyz, farthest_point_sample(xyz, 10))
    radius, k = 0.04, 6
    idx = ball_query(radius, k, xyz, centers)
    assert idx.shape == (2, 10, k) and idx.dtype == torch.long
    for b in range(2):
        for m in range(10):
            d = (xyz[b] - centers[b, m]).norm(dim=-1)
            inside = [n for n in range(60) if d[n] <= radius]
            expected = inside[:k] + [inside[0]] * max(0, k - len(inside))
            assert idx[b, m].tolist() == expected


def test_ball_query_only_returns_points_within_radius():
    xyz = rand_cloud(4, 128, seed=2)
    centers = index_points(xyz, farthest_point_sample(xyz, 32))
    radius = 0.03
    idx = ball_query(radius, 16, xyz, centers)
    dist = (index_points(xyz, idx) - centers.unsqueeze(2)).norm(dim=-1)
    assert (dist <= radius + 1e-6).all()


@pytest.mark.parametrize("grouping", ["index", "nearest"])
def test_ball_query_pads_and_falls_back_to_nearest(grouping):
    xyz = torch.tensor([[[0.0, 0, 0], [0.01, 0, 0], [1.0, 0, 0]]])
    centers = torch.tensor([[[0.0, 0, 0], [0.9, 0, 0]]])
    idx = ball_query(0.05, 5, xyz, centers, grouping)  # k > N also exercised
    assert idx[0, 0].tolist() == [0, 1, 0, 0, 0]
    assert idx[0, 1].tolist() == [2] * 5  # empty ball -> nearest point


def test_nearest_grouping_takes_the_closest_in_ball_points():
    xyz = rand_cloud(2, 60, seed=5)
    centers = index_points(xyz, farthest_point_sample(xyz, 10))
    radius, k = 0.05, 6
    idx = ball_query(radius, k, xyz, centers, "nearest")
    for b in range(2):
        for m in range(10):
            d = (xyz[b] - centers[b, m]).norm(dim=-1)
            inside = sorted(d[d <= radius].tolist())
            got = idx[b, m].tolist()
            found = min(k, len(inside))
            assert d[got[:found]].tolist() == inside[:found]  # the closest in-ball points, nearest first
            assert all(g == got[0] for g in got[found:])  # padding repeats the nearest


def test_nearest_grouping_sees_both_objects_at_a_contact():
    # two objects of 200 points each, touching at x = 0: object i first in the cloud, as the LDP builds it
    g = torch.Generator().manual_seed(0)
    obj_i = torch.rand(1, 200, 3, generator=g) * torch.tensor([0.05, 0.05, 0.05]) - torch.tensor([0.05, 0, 0])
    obj_j = torch.rand(1, 200, 3, generator=g) * torch.tensor([0.05, 0.05, 0.05])
    xyz = torch.cat([obj_i, obj_j], 1)
    center = torch.tensor([[[0.0, 0.025, 0.025]]])  # on the contact plane
    share_j = {gr: (ball_query(0.03, 32, xyz, center, gr) >= 200).float().mean().item() for gr in ("index", "nearest")}
    assert share_j["index"] == 0.0  # the first 32 in-ball points by index are all object i's
    assert 0.3 < share_j["nearest"] < 0.7


def test_unknown_grouping_is_refused():
    with pytest.raises(ValueError, match="grouping must be one of nearest, index, got 'random'"):
        ball_query(0.1, 4, rand_cloud(1, 8, seed=0), rand_cloud(1, 2, seed=1), "random")


# ---------------------------------------------------------------- helpers


def test_index_points_and_square_distance():
    pts = torch.arange(2 * 5 * 4, dtype=torch.float32).reshape(2, 5, 4)
    idx = torch.tensor([[[0, 4], [1, 1], [2, 3]], [[4, 4], [0, 1], [3, 2]]])
    out = index_points(pts, idx)
    assert out.shape == (2, 3, 2, 4)
    assert torch.equal(out[1, 2, 0], pts[1, 3])
    a, b = rand_cloud(2, 7, seed=3), rand_cloud(2, 9, seed=4)
    assert torch.allclose(square_distance(a, b), torch.cdist(a, b).square(), atol=1e-6)


# ----------------------------------------------------------------- layers


def test_set_abstraction_shapes_and_center_clipping():
    xyz = rand_cloud(2, 40)
    feats = torch.randn(2, 40, 5)
    sa = SetAbstraction(16, 0.05, 8, 5, (16, 24))
    new_xyz, new_feats = sa(xyz, feats)
    assert new_xyz.shape == (2, 16, 3) and new_feats.shape == (2, 16, 24)
    # Centers are a subset of the input points.
    assert square_distance(new_xyz, xyz).amin(-1).max() == 0
    new_xyz, new_feats = SetAbstraction(100, 0.05, 8, 0, (8,))(xyz)
    assert new_xyz.shape == (2, 40, 3) and new_feats.shape == (2, 40, 8)


def test_global_set_abstraction_shape():
    xyz, feats = rand_cloud(3, 20), torch.randn(3, 20, 4)
    new_xyz, new_feats = GlobalSetAbstraction(4, (8, 12), scale=0.1)(xyz, feats)
    assert new_xyz.shape == (3, 1, 3) and (new_xyz == 0).all()
    assert new_feats.shape == (3, 1, 12)


def test_feature_propagation_shapes_and_exact_hits():
    torch.manual_seed(0)
    fine, coarse = rand_cloud(2, 30, seed=5), rand_cloud(2, 10, seed=6)
    f_fine, f_coarse = torch.randn(2, 30, 4), torch.randn(2, 10, 6)
    fp = FeaturePropagation(10, (16,))
    assert fp(fine, coarse, f_fine, f_coarse).shape == (2, 30, 16)
    # Global level: one coarse point is broadcast.
    out = FeaturePropagation(6, (8,))(fine, coarse[:, :1], None, f_coarse[:, :1])
    assert out.shape == (2, 30, 8) and torch.allclose(out, out[:, :1].expand_as(out))
    # Interpolating at the coarse points themselves reproduces their features.
    fp6 = FeaturePropagation(6, (8,))
    assert torch.allclose(fp6(coarse, coarse, None, f_coarse), fp6.mlp(f_coarse), atol=1e-5)


# --------------------------------------------------------------- networks


def test_seg_and_cls_shapes_and_all_params_get_grad():
    torch.manual_seed(0)
    xyz, feats = rand_cloud(2, 64), torch.randn(2, 64, 5)
    seg = PointNet2Seg(5, fp_mlps=((32,), (32,), (24,)), **SMALL)
    out = seg(xyz, feats)
    assert out.shape == (2, 64, 24) and seg.out_channels == 24
    out.square().mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in seg.parameters())
    cls = PointNet2Cls(0, **SMALL)
    assert cls(xyz).shape == (2, 32) and cls.out_channels == 32


def test_seg_batch_independent_and_train_eval_identical():
    torch.manual_seed(0)
    xyz, feats = rand_cloud(3, 64, seed=7), torch.randn(3, 64, 2)
    seg = PointNet2Seg(2, fp_mlps=((16,), (16,), (16,)), **SMALL)
    batched = seg(xyz, feats)
    single = seg(xyz[1:2], feats[1:2])
    assert torch.allclose(batched[1:2], single, atol=1e-5)
    seg.eval()
    assert torch.allclose(seg(xyz, feats), batched, atol=1e-6)


def test_seg_default_sizes_shape():
    seg = PointNet2Seg(3)
    assert seg(rand_cloud(1, 512), torch.randn(1, 512, 3)).shape == (1, 512, 128)


def test_bad_inputs_raise():
    seg = PointNet2Seg(3, fp_mlps=((8,), (8,), (8,)), **SMALL)
    with pytest.raises(ValueError):
        seg(rand_cloud(1, 40), None)
    with pytest.raises(ValueError):
        seg(torch.zeros(1, 40, 2), torch.zeros(1, 40, 3))
    with pytest.raises(ValueError):
        PointNet2Seg(3, fp_mlps=((8,), (8,)), **SMALL)
