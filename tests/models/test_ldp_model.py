"""Tests for the model registry and the particle Local Dynamics Predictor."""

import dataclasses
import json

import pytest
import torch
import torch.nn.functional as F

from clutterbench.models import create_model, get_model_config, list_models, register_model
from clutterbench.models import registry
from clutterbench.models.ldp import LDPParticle, LDPParticleConfig, ldp_loss


def make_batch(b=8, r=64, seed=0):
    """O_i: 6 cm box at the origin; O_j: 6 cm box 7 cm away, in front of or behind d.

    Label 1 iff O_j lies ahead of O_i along the retrieval direction, so it is a
    function of geometry + direction that the model must learn.
    """
    g = torch.Generator().manual_seed(seed)
    direction = F.normalize(torch.randn(b, 3, generator=g), dim=-1)
    sign = torch.tensor([1.0, -1.0]).repeat((b + 1) // 2)[:b]
    pts_i = (torch.rand(b, r, 3, generator=g) - 0.5) * 0.06
    pts_j = (torch.rand(b, r, 3, generator=g) - 0.5) * 0.06 + (0.07 * sign[:, None] * direction)[:, None]
    return pts_i, pts_j, direction, (sign > 0).float()


@pytest.fixture(scope="module")
def batch():
    return make_batch()


# ---------------------------------------------------------------- registry


def test_list_models_and_pattern():
    assert "ldp-particle" in list_models()
    assert list_models() == sorted(list_models())
    assert list_models("ldp-*") == ["ldp-object", "ldp-particle"]
    assert list_models("nope-*") == []


def test_unknown_model_message_lists_known_names():
    with pytest.raises(KeyError) as exc:
        create_model("foo")
    msg = str(exc.value)
    assert "unknown model 'foo'" in msg and "ldp-particle" in msg
    with pytest.raises(ValueError):  # also catchable as ValueError
        create_model("foo.some-tag")


def test_create_model_override_and_tag_stripping():
    model = create_model("ldp-particle.demo", head_hidden=(32,), num_particles=128)
    assert isinstance(model, LDPParticle)
    assert model.arch == "ldp-particle"
    assert model.config.num_particles == 128 and model.config.head_hidden == (32,)
    assert model.head[0].out_features == 32


def test_unknown_override_raises_with_valid_keys():
    with pytest.raises(ValueError) as exc:
        create_model("ldp-particle", hiden=3)
    msg = str(exc.value)
    assert "'hiden'" in msg and "num_particles" in msg and "sa_radii" in msg


def test_config_json_round_trip():
    model = create_model("ldp-particle", sa_radii=[0.04, 0.12], fp_mlps=[[64], [64], [32]])
    cfg_dict = json.loads(json.dumps(dataclasses.asdict(model.config)))
    clone = create_model(model.arch, **cfg_dict)
    assert clone.config == model.config
    assert clone.config.fp_mlps == ((64,), (64,), (32,))
    shapes = {k: v.shape for k, v in model.state_dict().items()}
    assert shapes == {k: v.shape for k, v in clone.state_dict().items()}
    assert get_model_config("ldp-particle", **cfg_dict) == model.config


def test_register_model_rejects_bad_and_conflicting_names(monkeypatch):
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    with pytest.raises(ValueError):
        register_model("has.dot", config_cls=LDPParticleConfig)

    @register_model("tmp-net", config_cls=LDPParticleConfig)
    def tmp_net(**overrides):
        return LDPParticle(LDPParticleConfig(**overrides))

    assert create_model("tmp-net").arch == "tmp-net"
    with pytest.raises(ValueError):
        register_model("tmp-net", config_cls=LDPParticleConfig)(lambda **kw: None)


def test_invalid_config_values_raise():
    with pytest.raises(ValueError):
        LDPParticleConfig(sa_radii=(0.05,))
    with pytest.raises(ValueError):
        LDPParticleConfig(norm="batch")


# ---------------------------------------------------------------- LDP model


def test_forward_shape_and_predict_proba(batch):
    pts_i, pts_j, d, _ = batch
    model = create_model("ldp-particle")
    logits = model(pts_i, pts_j, d)
    assert logits.shape == (8,) and logits.dtype == torch.float32
    model.train()
    p = model.predict_proba(pts_i, pts_j, d)
    assert p.shape == (8,) and not p.requires_grad
    assert ((p > 0) & (p < 1)).all()
    assert model.training  # mode restored
    assert torch.allclose(p, torch.sigmoid(logits.detach()), atol=1e-6)


def test_translation_invariance(batch):
    pts_i, pts_j, d, _ = batch
    torch.manual_seed(0)
    model = create_model("ldp-particle")
    shift = torch.tensor([0.31, -0.22, 0.75])
    a = model.predict_proba(pts_i, pts_j, d)
    b = model.predict_proba(pts_i + shift, pts_j + shift, d)
    assert torch.allclose(a, b, atol=1e-5)


def test_depends_on_direction_and_is_scale_free_in_d(batch):
    pts_i, pts_j, d, _ = batch
    torch.manual_seed(0)
    model = create_model("ldp-particle")
    base = model.predict_proba(pts_i, pts_j, d)
    assert torch.allclose(base, model.predict_proba(pts_i, pts_j, 3.0 * d), atol=1e-6)
    assert not torch.allclose(base, model.predict_proba(pts_i, pts_j, -d), atol=1e-6)


def test_determinism_same_seed_same_outputs(batch):
    pts_i, pts_j, d, _ = batch
    torch.manual_seed(123)
    a = create_model("ldp-particle")
    torch.manual_seed(123)
    b = create_model("ldp-particle")
    assert torch.equal(a(pts_i, pts_j, d), b(pts_i, pts_j, d))
    assert torch.equal(a(pts_i, pts_j, d), a(pts_i, pts_j, d))


def test_loss_helper_matches_bce_and_pos_weight():
    logits = torch.tensor([0.5, -1.0, 2.0])
    labels = torch.tensor([True, False, True])
    ref = F.binary_cross_entropy_with_logits(logits, labels.float())
    assert torch.allclose(ldp_loss(logits, labels), ref)
    assert torch.allclose(LDPParticle.loss(logits, labels.long()), ref)
    assert ldp_loss(logits, labels, pos_weight=3.0) > ref


def test_one_optimisation_step_lowers_loss(batch):
    pts_i, pts_j, d, y = batch
    torch.manual_seed(0)
    model = create_model("ldp-particle")
    opt = torch.optim.SGD(model.parameters(), lr=1e-2)
    before = model.loss(model(pts_i, pts_j, d), y)
    opt.zero_grad()
    before.backward()
    opt.step()
    after = model.loss(model(pts_i, pts_j, d), y)
    assert after.item() < before.item()


def test_overfits_tiny_batch(batch):
    pts_i, pts_j, d, y = batch
    torch.manual_seed(0)
    model = create_model("ldp-particle", num_particles=64)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    initial = None
    for _ in range(150):
        loss = model.loss(model(pts_i, pts_j, d), y)
        initial = loss.item() if initial is None else initial
        if loss.item() < initial / 50:
            break
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < initial / 50, (initial, loss.item())
    assert ((model.predict_proba(pts_i, pts_j, d) > 0.5).float() == y).all()


def test_sample_particles():
    model = create_model("ldp-particle", num_particles=16)
    cloud = torch.rand(2, 100, 3)
    parts = model.sample_particles(cloud)
    assert parts.shape == (2, 16, 3)
    assert model.sample_particles(cloud[0]).shape == (16, 3)
    assert torch.equal(parts[0, 0], cloud[0, 0])


@pytest.mark.parametrize("arch", ["ldp-particle", "ldp-object"])
def test_table_height_sees_height_above_the_table_and_only_that(batch, arch):
    """With ``table_height`` a horizontal shift still changes nothing, a vertical one does (the
    neighbour on the table or resting on something); the option off is the old model, z-invariant."""
    pts_i, pts_j, d, _ = batch
    torch.manual_seed(0)
    model = create_model(arch, table_height=True)
    assert model.config.table_height is True
    base = model.predict_proba(pts_i, pts_j, d)
    flat = torch.tensor([0.31, -0.22, 0.0])
    up = torch.tensor([0.0, 0.0, 0.12])
    assert torch.allclose(base, model.predict_proba(pts_i + flat, pts_j + flat, d), atol=1e-5)
    assert not torch.allclose(base, model.predict_proba(pts_i + up, pts_j + up, d), atol=1e-4)
    torch.manual_seed(0)
    plain = create_model(arch)
    assert plain.config.table_height is False
    assert torch.allclose(plain.predict_proba(pts_i, pts_j, d), plain.predict_proba(pts_i + up, pts_j + up, d), atol=1e-5)


def test_swept_descriptor_puts_a_neighbour_ahead_in_the_corridor():
    """A box ahead of O_i along d lies in its corridor; the same box behind it does not, and the
    option changes the object model's input only by those 7 numbers."""
    from clutterbench.models.ldp_object import PAIR_DIM, SWEPT_DIM, swept_descriptor

    g = torch.Generator().manual_seed(0)
    box = (torch.rand(1, 64, 3, generator=g) - 0.5) * 0.06
    d = torch.tensor([[1.0, 0.0, 0.0]])
    ahead = swept_descriptor(box, box + torch.tensor([0.07, 0.0, 0.0]), d, 0.1)
    behind = swept_descriptor(box, box - torch.tensor([0.07, 0.0, 0.0]), d, 0.1)
    assert ahead.shape == (1, SWEPT_DIM)
    assert ahead[0, 6] > 0.9 and behind[0, 6] == 0.0          # share of O_j in the corridor ahead
    assert ahead[0, 1] > 0.5 and behind[0, 1] < -0.5           # mean offset along d, in 0.1 m
    model = create_model("ldp-object", swept_features=True)
    assert model.pair_features(box, box, d).shape == (1, PAIR_DIM + SWEPT_DIM)
