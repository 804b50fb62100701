"""Training from shards lowers the loss, and checkpoints round-trip exactly."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from clutterbench.datasets.loaders import load_pairs
from clutterbench.models import create_model
from clutterbench.zoo.card import model_card
from clutterbench.zoo.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from clutterbench.zoo.train import TrainConfig, train

SMALL = dict(sa_centers=[32, 8], sa_neighbors=[16, 8], sa_mlps=[[16, 32], [32, 64]], global_mlp=[64], fp_mlps=[[64], [64], [64]], head_hidden=[32])


def test_training_step_lowers_loss_on_fixed_batch(tiny):
    pairs = load_pairs(tiny["dynamics"], "train")
    idx = np.arange(min(16, len(pairs["moved"])))
    batch = [torch.from_numpy(pairs[k][idx]) for k in ("pts_i", "pts_j", "direction")]
    y = torch.from_numpy(pairs["moved"][idx])
    torch.manual_seed(0)
    model = create_model("ldp-particle", **SMALL)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(25):
        loss = model.loss(model(*batch), y)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert model.loss(model(*batch), y).item() < 0.7 * first


def test_train_writes_checkpoint_that_round_trips(tiny, tmp_path):
    out = tmp_path / "ldp-particle.test"
    m = train("ldp-particle", tiny["dynamics"], out, TrainConfig(epochs=2, max_steps=3, batch_size=4, val_fraction=0.8), overrides=SMALL, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["card.md", "config.json", "metrics.json", "model.safetensors"]
    card = (out / "card.md").read_text()
    assert "# ldp-particle" in card and "demo-dynamics@0.1.0" in card and "| test |" in card and "parameters:" in card
    # the card is a function of the folder's files: remade from them (metrics.json keeps sorted keys) it is the same text
    files = {n: json.loads((out / n).read_text()) for n in ("config.json", "metrics.json")}
    assert model_card(load_checkpoint(out), files["config.json"], files["metrics.json"]) == card
    assert m["steps"] == 3 and len(m["history"]) == 1 and "val" in m["history"][0]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["arch"] == "ldp-particle" and cfg["training"]["manifest_sha256"]
    assert "test" in m and 0.0 <= m["test"]["accuracy"] <= 1.0
    cal = m["calibration"]  # the relation threshold chosen on the validation clutters, and the test split at it
    assert 0.05 <= cal["relation_threshold"] <= 0.95 and cal["accuracy"] >= cal["accuracy_at_0.5"] and cal["samples"] == m["val"]["samples"]
    assert m["test_calibrated"]["samples"] == m["test"]["samples"] and "Relation threshold calibrated" in card
    assert json.loads((out / "metrics.json").read_text())["calibration"] == cal
    model = load_checkpoint(out)
    pairs = load_pairs(tiny["dynamics"], "test")
    args = [torch.from_numpy(pairs[k][:5]) for k in ("pts_i", "pts_j", "direction")]
    again = load_checkpoint(out)
    assert torch.equal(model.predict_proba(*args), again.predict_proba(*args))


def test_same_seed_same_weights(tiny, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for p in (a, b):
        train("ldp-particle", tiny["dynamics"], p, TrainConfig(max_steps=2, batch_size=4, seed=7), overrides=SMALL, progress=False)
    assert (a / "model.safetensors").read_bytes() == (b / "model.safetensors").read_bytes()


def test_checkpoint_errors(tmp_path):
    with pytest.raises(CheckpointError, match="config.json is missing"):
        load_checkpoint(tmp_path)
    model = create_model("ldp-particle", **SMALL)
    save_checkpoint(model, tmp_path / "ck", {}, {})
    cfg = json.loads((tmp_path / "ck" / "config.json").read_text())
    cfg["model"]["head_hidden"] = [48]
    (tmp_path / "ck" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(tmp_path / "ck")


def test_killed_training_resumes_to_the_same_weights(tiny, tmp_path):
    """SIGKILL a training run after its first epoch, resume it: same bytes as an uninterrupted run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from clutterbench.zoo.train import STATE_SUFFIX

    cfg = TrainConfig(epochs=6, batch_size=8, seed=3, val_fraction=0.0)
    full = tmp_path / "full"
    train("ldp-particle", tiny["dynamics"], full, cfg, overrides=SMALL, progress=False)
    cut = tmp_path / "cut"
    state = cut.with_name(cut.name + STATE_SUFFIX) / "last" / "state.json"
    sets = [x for k, v in SMALL.items() for x in ("--set", f"{k}={json.dumps(v)}")]
    proc = subprocess.Popen([sys.executable, "-m", "clutterbench.cli", "train", "ldp-particle", "--data", str(tiny["dynamics"].dir),
                             "--out", str(cut), "--epochs", "6", "--batch-size", "8", "--seed", "3", "--val-fraction", "0",
                             "--quiet", *sets], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if state.is_file() and json.loads(state.read_text())["epoch"] >= 1:
            os.kill(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.01)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"the run was not killed (rc {proc.returncode}): {proc.stderr.read().decode()[-2000:]}"
    assert not cut.exists(), "a killed run leaves no checkpoint folder"
    if not state.is_file():  # killed inside the swap: the previous state is kept as last.old
        state = state.parent.with_name("last.old") / "state.json"
    done = json.loads(state.read_text())["epoch"]
    assert 1 <= done < 6
    with pytest.raises(ValueError, match="different config"):
        train("ldp-particle", tiny["dynamics"], cut, dataclasses.replace(cfg, lr=0.5), overrides=SMALL, progress=False, resume=True)
    assert json.loads(state.read_text())["epoch"] == done, "a refused resume writes nothing"
    m = train("ldp-particle", tiny["dynamics"], cut, cfg, overrides=SMALL, progress=False, resume=True)
    assert m["epochs_run"] == 6
    assert (cut / "model.safetensors").read_bytes() == (full / "model.safetensors").read_bytes()


def test_ddp_two_processes_match_one(tiny, tmp_path):
    """torchrun with 2 gloo processes: each takes half of every global batch; the weights match a
    single process with the same global batch size."""
    import subprocess
    import sys

    from safetensors.torch import load_file

    cfg = TrainConfig(epochs=2, batch_size=8, seed=5, val_fraction=0.0)
    one = tmp_path / "one"
    train("ldp-particle", tiny["dynamics"], one, cfg, overrides=SMALL, progress=False)
    two = tmp_path / "two"
    sets = [x for k, v in SMALL.items() for x in ("--set", f"{k}={json.dumps(v)}")]
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "clutterbench.cli",
                        "train", "ldp-particle", "--data", str(tiny["dynamics"].dir), "--out", str(two), "--epochs", "2",
                        "--batch-size", "8", "--seed", "5", "--val-fraction", "0", "--quiet", *sets],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((two / "config.json").read_text())["training"]["world_size"] == 2
    a, b = load_file(str(one / "model.safetensors")), load_file(str(two / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.allclose(a[k], b[k], atol=1e-4, rtol=1e-3), k


def test_threshold_calibration_picks_the_most_accurate_cut():
    from clutterbench.zoo.tasks import calibrate_relation_threshold

    prob = np.array([0.1, 0.2, 0.3, 0.35, 0.6, 0.7, 0.8, 0.9])
    label = np.array([0, 0, 0, 1, 1, 1, 1, 1])
    c = calibrate_relation_threshold(prob, label)
    assert c["accuracy"] == 1.0 and 0.3 <= c["relation_threshold"] < 0.35 and c["accuracy_at_0.5"] == 7 / 8
    # separable anywhere between 0.3 and 0.6: the tie goes to the cut nearest 0.5
    assert calibrate_relation_threshold(np.array([0.3, 0.6]), np.array([0, 1]))["relation_threshold"] == 0.5
    assert calibrate_relation_threshold(np.array([0.1, 0.2]), np.array([0, 0]))["accuracy"] == 1.0


def test_a_costlier_miss_lowers_the_calibrated_threshold():
    """by_miss_cost: K · missed + false relations, minimised. Here one positive sits at 0.2 among
    negatives at 0.3 and 0.4: the most accurate cut (K = 1) gives it up, K = 3 keeps it (at the price
    of both false relations), and a costlier miss never raises the threshold."""
    from clutterbench.zoo.tasks import calibrate_relation_threshold

    prob = np.array([0.1, 0.2, 0.3, 0.4, 0.7, 0.8])
    label = np.array([0, 1, 0, 0, 1, 1])
    by = calibrate_relation_threshold(prob, label, miss_costs=(1, 2, 3))["by_miss_cost"]
    assert 0.4 <= by["1"]["relation_threshold"] < 0.7 and by["1"]["recall"] == 2 / 3
    assert 0.1 <= by["3"]["relation_threshold"] < 0.2 and by["3"]["recall"] == 1.0 and by["3"]["false_positive_rate"] == 2 / 3
    rng = np.random.default_rng(0)
    p = rng.random(400)
    lab = rng.random(400) < p
    ts = [v["relation_threshold"] for v in calibrate_relation_threshold(p, lab, miss_costs=(1, 2, 4, 8))["by_miss_cost"].values()]
    assert ts == sorted(ts, reverse=True) and ts[0] > ts[-1]


def test_lr_defaults_to_the_architecture_s_own(tiny, tmp_path):
    """No --lr: ldp-particle trains at its DEFAULT_LR (3e-4: 1e-3 and above collapse its default
    width), the others at 1e-3; the resolved rate is what the checkpoint records."""
    for arch, data, lr in (("ldp-particle", tiny["dynamics"], 3e-4), ("ldp-object", tiny["dynamics"], 1e-3)):
        out = tmp_path / arch
        over = SMALL if arch == "ldp-particle" else None
        train(arch, data, out, TrainConfig(max_steps=1, batch_size=4, val_fraction=0.0), overrides=over, progress=False)
        assert json.loads((out / "config.json").read_text())["training"]["config"]["lr"] == lr
    out = tmp_path / "given"
    train("ldp-particle", tiny["dynamics"], out, TrainConfig(max_steps=1, batch_size=4, lr=2e-3, val_fraction=0.0), overrides=SMALL, progress=False)
    assert json.loads((out / "config.json").read_text())["training"]["config"]["lr"] == 2e-3


def test_a_collapsed_epoch_is_flagged_and_warned(tiny, tmp_path, capsys):
    """An absurd learning rate drives every validation prediction to one class: the epoch's history
    says so and the trainer prints one sentence naming the epoch and the rate; a sane run is not flagged."""
    m = train("ldp-particle", tiny["dynamics"], tmp_path / "hot", TrainConfig(epochs=2, batch_size=4, lr=3.0, val_fraction=0.8),
              overrides=SMALL, progress=False)
    shares = [h["val"]["predicted_positive_rate"] for h in m["history"]]
    assert [h.get("collapsed", False) for h in m["history"]] == [s in (0.0, 1.0) for s in shares]
    assert any(h.get("collapsed") for h in m["history"]), shares
    err = capsys.readouterr().err
    assert "every validation prediction is" in err and "(lr 3)" in err and "collapsed to the class prior" in err
    m = train("ldp-particle", tiny["dynamics"], tmp_path / "ok", TrainConfig(epochs=1, batch_size=4, val_fraction=0.8),
              overrides=SMALL, progress=False)
    assert (0.0 < m["history"][0]["val"]["predicted_positive_rate"] < 1.0) == (not m["history"][0].get("collapsed", False))


def test_card_gives_budget_and_clutter_intervals(tiny, tmp_path):
    out = tmp_path / "ck"
    m = train("ldp-particle", tiny["dynamics"], out, TrainConfig(max_steps=2, batch_size=4, val_fraction=0.8), overrides=SMALL, progress=False)
    b = m["budget"]
    assert b["processes"] == 1 and b["threads"] == torch.get_num_threads() and b["device"] == "cpu"
    assert b["cpu_core_hours"] == pytest.approx(b["wall_s"] * b["threads"] / 3600)
    clutters = len({str(k).split("_", 1)[0] for k in load_pairs(tiny["dynamics"], "test", adjacent_only=True)["keys"]})
    assert m["test"]["clutters"] == clutters
    card = (out / "card.md").read_text()
    assert "CPU core-hours" in card
    assert clutters == 1 and m["test"]["accuracy_ci"] is None  # the tiny set's one test clutter: no interval
    assert f"| test | {m['test']['accuracy']:.3f} |" in card
    k3 = m["calibration"]["by_miss_cost"]["3"]["relation_threshold"]
    assert f"K = 3: **{k3:.2f}**" in card  # the cost-aware thresholds are on the card


def test_relation_metrics_interval_is_over_clutters():
    from clutterbench.zoo.tasks import relation_metrics

    prob = np.array([0.9] * 10 + [0.1] * 10 + [0.9] * 10)
    label = np.array([1] * 10 + [1] * 10 + [0] * 10)
    m = relation_metrics(prob, label, np.array(["a"] * 10 + ["b"] * 10 + ["c"] * 10))
    assert m["clutters"] == 3 and m["accuracy"] == pytest.approx(1 / 3)
    assert m["accuracy_ci"][0] == 0.0 and m["accuracy_ci"][1] >= 2 / 3  # whole clutters right or wrong: wide


def test_cluster_bootstrap_resamples_whole_groups():
    from clutterbench.common.stats import bootstrap_mean, cluster_bootstrap

    # two clutters, one all right and one all wrong: per-sample resampling is falsely narrow
    v, g = [1] * 50 + [0] * 50, ["a"] * 50 + ["b"] * 50
    iv = cluster_bootstrap(v, g)
    assert iv.n == 2 and iv.mean == 0.5 and iv.low == 0.0 and iv.high == 1.0
    assert bootstrap_mean(v).high - bootstrap_mean(v).low < 0.25
    assert cluster_bootstrap(v, g) == iv  # seeded
    one = cluster_bootstrap([1, 0, 1], ["a"] * 3)  # a single clutter gives no interval
    assert one.n == 1 and one.mean == pytest.approx(2 / 3) and np.isnan(one.low) and np.isnan(one.high)


def test_zoo_calibrate_refits_thresholds_from_the_checkpoint_s_own_validation_clutters(tiny, tiny_store, tmp_path, capsys):
    """A checkpoint calibrated before per-miss-cost thresholds were recorded gets them again from the
    same data and validation clutters: the same most-accurate threshold, the same by_miss_cost as the
    trainer's, the weights untouched. Other data, roles without a threshold and a missing --out are
    refused with one sentence."""
    import shutil

    from clutterbench.cli import main
    from clutterbench.zoo.calibrate import recalibrate

    ck = tmp_path / "ck"
    m = train("ldp-particle", tiny["dynamics"], ck, TrainConfig(max_steps=2, batch_size=4, val_fraction=0.8), overrides=SMALL, progress=False)
    old = ck / "metrics.json"
    stripped = json.loads(old.read_text())
    del stripped["calibration"]["by_miss_cost"]  # as the trainer wrote it before
    old.write_text(json.dumps(stripped))
    out = tmp_path / "recalibrated"
    assert main(["zoo", "calibrate", str(ck), "--store", str(tiny_store), "--out", str(out)]) == 0
    assert "per miss cost K=1" in capsys.readouterr().out
    cal = json.loads((out / "metrics.json").read_text())["calibration"]
    assert cal == json.loads(json.dumps(m["calibration"]))
    assert (out / "model.safetensors").read_bytes() == (ck / "model.safetensors").read_bytes()
    assert "K = 4: **" in (out / "card.md").read_text()
    load_checkpoint(out)
    assert main(["zoo", "calibrate", str(ck), "--store", str(tiny_store)]) == 2
    assert "zoo calibrate needs --out" in capsys.readouterr().err
    other = tmp_path / "other"
    shutil.copytree(ck, other)
    cfg = json.loads((other / "config.json").read_text())
    cfg["training"]["manifest_sha256"] = "0" * 64
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="calibrate it on the data it was trained on"):
        recalibrate(other, tmp_path / "x", store=tiny_store)
    with pytest.raises(ValueError, match="only relation models"):
        recalibrate("direction-cvae.demo", tmp_path / "y")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
