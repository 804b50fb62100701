"""Every registered architecture trains through the one trainer on the tiny datasets and loads back
from its checkpoint with identical outputs."""

import json

import numpy as np

import pytest
import torch

from clutterbench.models import create_model, list_models
from clutterbench.zoo.checkpoint import load_checkpoint
from clutterbench.zoo.tasks import task_for
from clutterbench.zoo.train import TrainConfig, train


@pytest.fixture
def one_thread():
    """Small models run faster on one thread; restored after, since float sums (and so weight
    bytes) depend on the thread count and other tests compare bytes across processes."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.mark.parametrize("arch", list_models())
def test_trains_and_round_trips(arch, tiny, tmp_path, one_thread):
    task = task_for(create_model(arch))
    out = tmp_path / f"{arch}.tiny"
    m = train(arch, tiny[task.kind], out, TrainConfig(epochs=2, max_steps=2, batch_size=2, val_fraction=0.0), progress=False)
    assert m["steps"] == 2 and "test" in m
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["arch"] == arch and cfg["training"]["data"] == tiny[task.kind].ref
    assert f"# {arch}" in (out / "card.md").read_text()
    a, b = load_checkpoint(out), load_checkpoint(out)
    data = task.load(tiny[task.kind], "test")
    torch.manual_seed(0)
    ma = task.evaluate(a, data)
    torch.manual_seed(0)
    mb = task.evaluate(b, data)
    assert ma == mb


def test_direction_task_on_leaves_keeps_the_objects_that_support_nothing(tiny):
    """train_objects="leaves": the direction task fits only objects whose best probed direction
    moves no other object (what the solver retrieves), a subset of the visible ones."""
    from clutterbench.datasets.reader import read_samples

    ds = tiny["directions"]
    every = task_for(create_model("direction-cvae")).load(ds, "train")
    leaves_task = task_for(create_model("direction-cvae"), "leaves")
    assert leaves_task.objects == "leaves"
    leaves = leaves_task.load(ds, "train")
    support = {g["__key__"]: g["support.npy"].astype(bool) for g in read_samples(ds.shards("graphs", "train"))}
    kept = set(leaves["keys"].tolist())
    assert kept and kept <= set(every["keys"].tolist())
    for key, obj, leaf in zip(every["keys"], every["object"], every["leaf"]):
        s = support[key.split("_", 1)[0]].copy()
        s[obj, obj] = False
        assert (key in kept) == (not s[obj].any()) == leaf
    assert leaves["leaf"].all()


def test_direction_checkpoint_carries_the_up_margin_calibrated_on_validation_leaves(tiny, tmp_path, one_thread):
    """(val_fraction 0.8 holds out one of the two tiny training clutters.) The trainer fits up_margin on the validation leaves, scores the test split without it
    (`test`) and with it (`test_calibrated`), on all objects and on leaves, and the checkpoint's
    config carries it, so the evaluator's select() uses it."""
    out = tmp_path / "direction-cvae.tiny"
    m = train("direction-cvae", tiny["directions"], out, TrainConfig(epochs=1, max_steps=2, batch_size=2, val_fraction=0.8), progress=False)
    cal = m["calibration"]
    assert cal["up_margin"] >= 0 and cal["samples"] > 0
    assert cal["direction_success"] >= max(cal["direction_success_no_margin"], cal["up_direction_success"])
    assert m["test"]["up_margin"] is None and m["test_calibrated"]["up_margin"] == cal["up_margin"]
    for split in ("test", "test_calibrated"):
        t = m[split]
        assert 0 < t["leaf_samples"] <= t["samples"] and "leaf_gain_over_up_ci" in t and "gain_over_up_ci" in t
    assert json.loads((out / "config.json").read_text())["model"]["up_margin"] == cal["up_margin"]
    assert load_checkpoint(out).config.up_margin == cal["up_margin"]
    assert "Up margin calibrated" in (out / "card.md").read_text()


def test_affordance_task_samples_are_objects_with_all_their_grasps(tiny):
    """The affordance task's unit is one (clutter, object): a batch holds every grasp record of its
    objects, tagged by group, and the evaluation scores every record once."""
    task = task_for(create_model("affordance"))
    data = task.load(tiny["grasps"], "train")
    pairs = list(zip(data["scene"].tolist(), data["object"].tolist()))
    assert task.size(data) == len(set(pairs)) < len(pairs)
    first = list(dict.fromkeys(pairs))  # the groups, in order of first appearance
    b = task.batch(data, np.array([2, 0]))
    want = [i for i, pr in enumerate(pairs) if pr == first[0]] + [i for i, pr in enumerate(pairs) if pr == first[2]]
    assert b["group"].tolist() == [0] * (len(want) - pairs.count(first[2])) + [2] * pairs.count(first[2])
    assert torch.equal(b["point"], torch.from_numpy(data["point"][want]))
    torch.manual_seed(0)
    m = task.evaluate(create_model("affordance"), data)
    assert m["samples"] == len(pairs) and m["objects"] == len(first)


def test_affordance_balances_safe_and_reports_the_pick_against_the_first_candidate(tiny):
    """The trainer's class balance reaches the scorer (pos_weight = negatives/positives of safe; the
    other terms unweighted), and evaluate reports what one pick per object gets: a scorer that puts
    the safe candidates on top picks a safe grasp wherever an object has one, and its paired gain
    over the first (the analytic planner's) candidate is the difference of the two safe rates."""
    task = task_for(create_model("affordance"))
    data = task.load(tiny["grasps"], "train")
    safe = data["safe"]
    assert 0 < safe.sum() < len(safe)
    w = task.pos_weight(data)
    assert float(w) == pytest.approx((len(safe) - safe.sum()) / safe.sum())
    model = create_model("affordance")
    b = task.batch(data, np.arange(task.size(data)))
    torch.manual_seed(0)
    _, plain = model.loss(b)
    torch.manual_seed(0)
    _, weighted = model.loss(b, pos_weight=w)
    assert weighted["score"] != plain["score"]
    assert all(torch.equal(plain[k], weighted[k]) for k in ("m1", "m2", "recon", "kl"))

    m = task.pick_metrics(safe + 0.0, data)  # an oracle scorer
    group, order = task._groups(data)
    has_safe = np.array([safe[group == g].any() for g in range(task.size(data))])
    assert m["pick_objects"] == task.size(data) and m["pick_safe"] == pytest.approx(has_safe.mean())
    firsts = [np.flatnonzero(group == g)[np.argmin(data["index"][group == g])] for g in range(task.size(data))]
    assert m["first_safe"] == pytest.approx(safe[firsts].mean())
    assert m["pick_safe_gain"] == pytest.approx(m["pick_safe"] - m["first_safe"])
    worst = task.pick_metrics(1.0 - safe, data)  # ranks every unsafe candidate first
    assert worst["pick_safe"] == pytest.approx(np.mean([safe[group == g].all() for g in range(task.size(data))]))
    assert worst["first_safe"] == m["first_safe"]


def test_context_ldp_trains_and_the_evaluator_builds_the_contexts_it_trained_on(tiny, tmp_path, one_thread):
    """An ldp-particle with ``context_points`` trains on a format 2 dynamics dataset (each pair's
    context built from its clutter's other objects' particles), and the evaluator's dynamics source
    builds the same context, byte for byte, from the clutter's observation."""
    from clutterbench.datagen.observe import Observation
    from clutterbench.datasets.loaders import load_clutters
    from clutterbench.datasets.reader import read_samples
    from clutterbench.eval.methods import LDPDynamics

    overrides = {"context_points": 16, "num_particles": 64, "sa_centers": [16, 8], "sa_neighbors": [8, 8]}  # the tiny data's r
    out = tmp_path / "ldp-particle.context"
    m = train("ldp-particle", tiny["dynamics"], out, TrainConfig(epochs=1, max_steps=2, batch_size=2, val_fraction=0.0),
              overrides=overrides, progress=False)
    assert m["steps"] == 2 and "test" in m
    model = load_checkpoint(out)
    assert model.config.context_points == 16
    task = task_for(model)
    data = task.load(tiny["dynamics"], "test")
    assert data["context"].shape == (len(data["keys"]), 16 + 64, 4)
    meta = {s["__key__"]: s["json"] for s in read_samples(tiny["dynamics"].shards("dynamics", "test"), fields=["json"])}
    clutters = {c["__key__"]: c for c in load_clutters(tiny["clutters"], "test")}
    src = LDPDynamics(model)
    for n in (0, len(data["keys"]) - 1):
        key = data["keys"][n]
        c = clutters[key.split("_", 1)[0]]
        src.bind(None, Observation(c["points.npy"], c["labels.npy"]))
        i, j, d = meta[key]["i"], meta[key]["j"], meta[key]["direction"]
        p = src([(i, j, d)])
        assert np.array_equal(data["pts_i"][n], src.particles(i)) and np.array_equal(data["pts_j"][n], src.particles(j))
        want = task.predict(model, {k: v[n:n + 1] for k, v in data.items()})
        assert np.allclose(p, want, atol=1e-6)


@pytest.mark.parametrize("arch", ["ldp-object", "rd-gnn", "direction-corridor"])
def test_one_model_trains_on_the_union_of_two_datasets(arch, tiny, tiny_cfg, tmp_path_factory, one_thread):
    """`--data A,B` (a cross-scenario `.all` model): the training and test splits are the union, each
    clutter keeps its own dataset's validation choice, the checkpoint names both datasets, and its
    metrics give each dataset's held-out split on its own, as that dataset alone scores it."""
    import dataclasses

    from clutterbench.datagen.pipeline import generate_all
    from clutterbench.zoo.train import open_datasets

    store = tmp_path_factory.mktemp("other")
    kind = task_for(create_model(arch)).kind
    other = generate_all(dataclasses.replace(tiny_cfg, seed=11), "0.1.1", store, progress=False,
                         stages=("clutters", "directions", "dynamics"))[kind]
    one = tiny[kind]
    task = task_for(create_model(arch))
    a, b, both = task.load(one, "train"), task.load(other, "train"), task.load_all([one, other], "train")
    assert task.size(both) == task.size(a) + task.size(b)
    assert sorted(both["keys"]) == sorted([f"{one.ref}/{k}" for k in a["keys"]] + [f"{other.ref}/{k}" for k in b["keys"]])
    if "scene" in both:  # the second dataset's scenes follow the first's
        assert both["scene"].max() == len(both["scene_points"]) - 1
        assert np.array_equal(both["scene_points"][both["scene"][-1]], b["scene_points"][b["scene"][-1]])
    _, val_a = task.split_validation(a, 0.5)
    _, val_both = task.split_validation(both, 0.5)
    if val_a is not None:
        assert {f"{one.ref}/{k}" for k in val_a["keys"]} <= set(val_both["keys"])
    out = tmp_path_factory.mktemp("union") / f"{arch}.all"
    m = train(arch, [one, other], out, TrainConfig(epochs=1, max_steps=2, batch_size=2, val_fraction=0.5), progress=False)
    assert "test" in m
    training = json.loads((out / "config.json").read_text())["training"]
    assert training["data"] == f"{one.ref},{other.ref}"
    assert training["manifest_sha256"] == f"{one.manifest_sha256},{other.manifest_sha256}"
    by = m["test_by_data"]
    assert list(by) == [one.ref, other.ref]
    assert sum(by[r]["test"]["samples"] for r in by) == m["test"]["samples"]
    model = load_checkpoint(out)
    alone = task.evaluate(model, task.load(other, "test"))  # at 0.5, or the published direction model's up margin
    split = "test_calibrated" if "up_margin" in (m.get("calibration") or {}) else "test"
    assert (split == "test_calibrated") == (task.role == "direction")
    for k in ("samples", task.primary[0]):
        assert by[other.ref][split][k] == pytest.approx(alone[k]), k
    assert f"test · `{other.ref}`" in (out / "card.md").read_text()
    with pytest.raises(ValueError, match="more than once"):
        open_datasets(f"{other.ref},{other.ref}", store)
    with pytest.raises(ValueError, match="none empty"):
        open_datasets(f"{other.ref},", store)
