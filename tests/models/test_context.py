"""The context cloud of a pair (models/context.py) and the particle LDP that sees it."""

import numpy as np
import pytest
import torch

from clutterbench.models import create_model
from clutterbench.models.context import context_cloud

COMPACT = dict(sa_centers=[16, 8], sa_neighbors=[8, 8], sa_mlps=[[16], [16]], global_mlp=[16], fp_mlps=[[16], [16], [16]],
               head_hidden=[16])


def box(centre, size=0.06, n=64, seed=0):
    rng = np.random.default_rng(seed)
    return ((rng.random((n, 3)) - 0.5) * size + np.asarray(centre)).astype(np.float32)


def test_context_cloud_keeps_the_surroundings_and_the_table():
    """The cloud holds the other objects' points inside the pair's grown box and the table grid
    under it, flagged, farthest-point sampled to k, and is the same for the same inputs."""
    pi, pj = box([0, 0, 0.03]), box([0.065, 0, 0.03], seed=1)
    near, far = box([0.03, 0.07, 0.03], seed=2), box([0.5, 0.5, 0.03], seed=3)
    c = context_cloud(pi, pj, [near, far], 48)
    assert c.shape == (48 + 64, 4) and c.dtype == np.float32 and (c[48:, 3] == 1).all()
    assert np.array_equal(c, context_cloud(pi, pj, [near, far], 48))
    lo = np.minimum(pi.min(0), pj.min(0)) - 0.03
    hi = np.maximum(pi.max(0), pj.max(0)) + 0.03
    obj, table = c[c[:, 3] == 0], c[c[:, 3] == 1]
    assert len(obj) and len(table)
    assert ((obj[:, :3] >= lo - 1e-6) & (obj[:, :3] <= hi + 1e-6)).all(), "only points inside the pair's box"
    assert (np.abs(table[:, 2]) == 0).all()
    assert np.array_equal(c, context_cloud(pi, pj, [near], 48)), "an object far from the pair adds nothing"
    alone = context_cloud(pi, pj, [], 48)
    assert (alone[:, 3] == 1).all(), "with no other object the context is the table"
    assert np.array_equal(alone[48:], c[48:]), "the table grid depends on the pair's box only"
    with pytest.raises(ValueError, match="k must be >= 1"):
        context_cloud(pi, pj, [], 0)


def test_ldp_with_context_sees_a_third_object_and_needs_its_context():
    pi, pj = box([0, 0, 0.03]), box([0.065, 0, 0.03], seed=1)
    third = box([0.065, 0, 0.095], seed=2)  # resting on the neighbour
    t = lambda a: torch.from_numpy(np.asarray(a))[None]
    d = torch.tensor([[0.0, 0.0, 1.0]])
    torch.manual_seed(0)
    model = create_model("ldp-particle", context_points=32, **COMPACT)
    empty, with_third = context_cloud(pi, pj, [], 32), context_cloud(pi, pj, [third], 32)
    assert not torch.allclose(model.predict_proba(t(pi), t(pj), d, t(empty)),
                              model.predict_proba(t(pi), t(pj), d, t(with_third)), atol=1e-5)
    shift = np.array([0.2, -0.1, 0.0], np.float32)  # a horizontal shift changes nothing but float32 rounding
    moved = context_cloud(pi + shift, pj + shift, [third + shift], 32)
    assert torch.allclose(model.predict_proba(t(pi), t(pj), d, t(with_third)),
                          model.predict_proba(t(pi + shift), t(pj + shift), d, t(moved)), atol=1e-3)
    with pytest.raises(ValueError, match="needs context of shape"):
        model(t(pi), t(pj), d)
    plain = create_model("ldp-particle", **COMPACT)
    assert plain.config.context_points == 0
    with pytest.raises(ValueError, match="takes no context"):
        plain(t(pi), t(pj), d, t(empty))
    with pytest.raises(ValueError, match="context_points"):
        create_model("ldp-particle", context_points=-1)
