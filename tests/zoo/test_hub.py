"""The zoo index: publish a checkpoint, list it, pull it over HTTP with every sha256 checked, load it
by name; tampering and unknown names are caught."""

import json
import threading

import pytest
import torch

from clutterbench.cli import main
from clutterbench.datasets.serve import serve
from clutterbench.zoo import hub
from clutterbench.zoo.card import model_card
from clutterbench.zoo.checkpoint import CheckpointError, load_checkpoint
from clutterbench.zoo.train import TrainConfig, train

SMALL = dict(sa_centers=[32, 8], sa_neighbors=[16, 8], sa_mlps=[[16, 32], [32, 64]], global_mlp=[64], fp_mlps=[[64], [64], [64]], head_hidden=[32])


@pytest.fixture
def zoo_env(tmp_path, monkeypatch):
    monkeypatch.setenv("CLUTTERBENCH_ZOO_INDEX", str(tmp_path / "index.json"))
    monkeypatch.setenv("CLUTTERBENCH_ZOO", str(tmp_path / "cache"))
    return tmp_path


def test_push_list_pull_load(tiny, zoo_env, capsys):
    ck = zoo_env / "ck"
    train("ldp-particle", tiny["dynamics"], ck, TrainConfig(max_steps=2, batch_size=4), overrides=SMALL, progress=False)
    remote = zoo_env / "remote"
    assert main(["zoo", "push", "ldp-particle.tiny", "--checkpoint", str(ck), "--to", str(remote)]) == 0
    idx = json.loads((zoo_env / "index.json").read_text())
    e = idx["models"]["ldp-particle.tiny"]
    assert e["role"] == "dynamics" and e["data"] == "demo-dynamics@0.1.0" and set(e["files"]) == set(hub.FILES)
    capsys.readouterr()
    assert main(["zoo", "list"]) == 0
    out = capsys.readouterr().out
    assert "| ldp-particle.tiny | dynamics |" in out and "| no (zoo pull) |" in out
    with pytest.raises(CheckpointError, match="not in the local cache.*zoo pull ldp-particle.tiny"):
        load_checkpoint("ldp-particle.tiny")
    server = serve(remote, port=0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        assert main(["zoo", "pull", "ldp-particle.tiny", "--from", url, "--quiet"]) == 0
    finally:
        server.shutdown()
        server.server_close()
    a, b = load_checkpoint("ldp-particle.tiny"), load_checkpoint(ck)
    x = [torch.randn(2, 64, 3), torch.randn(2, 64, 3), torch.nn.functional.normalize(torch.randn(2, 3), dim=1)]
    assert torch.equal(a.predict_proba(*x), b.predict_proba(*x))
    assert main(["zoo", "info", "ldp-particle.tiny"]) == 0
    assert "# ldp-particle" in capsys.readouterr().out
    # a tampered file in the cache is refused before loading
    w = zoo_env / "cache" / "ldp-particle.tiny" / "model.safetensors"
    data = bytearray(w.read_bytes())
    data[len(data) // 2] ^= 1
    w.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="does not match the index: model.safetensors has sha256"):
        load_checkpoint("ldp-particle.tiny")


def test_bad_names_and_limits(tiny, zoo_env, monkeypatch, capsys):
    assert main(["zoo", "info", "ldp-magic.x"]) == 2
    assert "unknown zoo model 'ldp-magic.x'" in capsys.readouterr().err
    ck = zoo_env / "ck"
    train("ldp-particle", tiny["dynamics"], ck, TrainConfig(max_steps=1, batch_size=4), overrides=SMALL, progress=False)
    with pytest.raises(ValueError, match="must start with the checkpoint's architecture 'ldp-particle'"):
        hub.push(ck, "rd-gnn.x", str(zoo_env / "r"))
    with pytest.raises(ValueError, match="must look like ARCH.TAG"):
        hub.push(ck, "ldp-particle", str(zoo_env / "r"))
    monkeypatch.setattr(hub, "REPO_ROOT", zoo_env)
    monkeypatch.setattr(hub, "MAX_EMBEDDED_BYTES", 1000)
    with pytest.raises(ValueError, match="embedded zoo models must be at most"):
        hub.push(ck, "ldp-particle.big", str(zoo_env / "weights"))
    monkeypatch.setattr(hub, "MAX_EMBEDDED_BYTES", 5 * 1024 * 1024)
    e = hub.push(ck, "ldp-particle.small", str(zoo_env / "weights"))
    assert e["url"] == "repo:weights" and hub.resolve("ldp-particle.small") == zoo_env / "weights" / "ldp-particle.small"


def test_a_name_keeps_its_weights_unless_replaced_on_purpose(tiny, zoo_env, capsys):
    """Other weights under a published name are refused; --replace publishes them and the entry lists
    the weights it superseded; the same weights again (a refreshed card) need no --replace."""
    one, two = zoo_env / "one", zoo_env / "two"
    train("ldp-particle", tiny["dynamics"], one, TrainConfig(max_steps=1, batch_size=4, seed=0), overrides=SMALL, progress=False)
    train("ldp-particle", tiny["dynamics"], two, TrainConfig(max_steps=1, batch_size=4, seed=1), overrides=SMALL, progress=False)
    remote = str(zoo_env / "remote")
    first = hub.push(one, "ldp-particle.t", remote)["files"]["model.safetensors"]["sha256"]
    assert main(["zoo", "push", "ldp-particle.t", "--checkpoint", str(two), "--to", remote]) == 2
    err = capsys.readouterr().err
    assert f"'ldp-particle.t' is already published with other weights (sha256 {first[:12]}" in err and "--replace" in err
    entry = hub.load_index()["models"]["ldp-particle.t"]
    assert entry["files"]["model.safetensors"]["sha256"] == first and "superseded" not in entry
    assert hub.sha256_file(zoo_env / "remote" / "ldp-particle.t" / "model.safetensors") == first  # files untouched
    assert main(["zoo", "push", "ldp-particle.t", "--checkpoint", str(two), "--to", remote, "--replace"]) == 0
    entry = hub.load_index()["models"]["ldp-particle.t"]
    second = entry["files"]["model.safetensors"]["sha256"]
    assert second != first and [s["weights_sha256"] for s in entry["superseded"]] == [first]
    assert entry["superseded"][0]["data"] == "demo-dynamics@0.1.0"
    again = hub.push(two, "ldp-particle.t", remote)  # same weights: allowed, history kept
    assert [s["weights_sha256"] for s in again["superseded"]] == [first]
    hub.pull("ldp-particle.t", progress=False)
    capsys.readouterr()
    assert main(["zoo", "info", "ldp-particle.t"]) == 0
    assert f"supersedes weights sha256 {first} (trained on demo-dynamics@0.1.0)" in capsys.readouterr().out


def test_every_committed_zoo_model_verifies_and_loads():
    """The embedded defaults in zoo/weights match the committed index and load with their cards."""
    idx = hub.load_index()["models"]
    assert "ldp-particle.demo" in idx
    for name, e in idx.items():
        if not e["url"].startswith("repo:"):
            continue
        d = hub.resolve(name)
        assert sum(f["bytes"] for f in e["files"].values()) <= hub.MAX_EMBEDDED_BYTES
        model = load_checkpoint(name)
        assert model.arch == e["arch"] and sum(p.numel() for p in model.parameters()) == e["params"]
        assert (d / "card.md").read_text().startswith(f"# {e['arch']}")
        remade = model_card(model, json.loads((d / "config.json").read_text()), json.loads((d / "metrics.json").read_text()))
        assert (d / "card.md").read_text() == remade, f"{name}: card.md is stale; run scripts/refresh_cards.py {name}"


def test_checkpoints_from_before_a_config_field_load_as_they_were_trained(tmp_path):
    """Committed LDP checkpoints predate ``grouping``: they load with the ball query they were trained
    with ("index"); a new model gets "nearest", and its saved config says so."""
    import json

    import torch

    from clutterbench.models import create_model
    from clutterbench.zoo.checkpoint import save_checkpoint

    for name in ("ldp-particle.demo", "allpairs.demo"):
        assert "grouping" not in json.loads((hub.resolve(name) / "config.json").read_text())["model"]
        assert load_checkpoint(name).config.grouping == "index"
    fresh = create_model("ldp-particle", sa_centers=[16, 4], sa_neighbors=[8, 8])
    assert fresh.config.grouping == "nearest"
    save_checkpoint(fresh, tmp_path / "ck", {}, {})
    again = load_checkpoint(tmp_path / "ck")
    assert again.config.grouping == "nearest"
    # the legacy value changes what the model computes (the test would not notice a field that is ignored)
    legacy = create_model("ldp-particle", sa_centers=[16, 4], sa_neighbors=[8, 8], grouping="index")
    legacy.load_state_dict(fresh.state_dict())
    g = torch.Generator().manual_seed(0)
    a, b = torch.rand(2, 64, 3, generator=g) * 0.05, torch.rand(2, 64, 3, generator=g) * 0.05 + torch.tensor([0.04, 0, 0])
    d = torch.tensor([[1.0, 0, 0], [0, 0, 1.0]])
    fresh.eval(), legacy.eval()
    assert not torch.allclose(fresh(a, b, d), legacy(a, b, d))


def test_checkpoints_with_a_renamed_config_field_load_under_the_new_name():
    """``good_threshold`` is now ``min_good_score`` and ``retrieve_threshold`` ``min_retrieve_value``: the
    committed checkpoints still say the old names and load with their values."""
    import json

    for name, old, new in (("direction-cvae.demo", "good_threshold", "min_good_score"),
                           ("safepicking.demo", "retrieve_threshold", "min_retrieve_value")):
        saved = json.loads((hub.resolve(name) / "config.json").read_text())["model"]
        assert old in saved and new not in saved
        assert getattr(load_checkpoint(name).config, new) == saved[old]


def test_a_config_field_that_moved_to_training_is_left_out_of_the_model():
    """``train_objects`` chose the direction predictor's training data; it is TrainConfig's now, so an old
    checkpoint's model config that still holds it builds the model without it."""
    from clutterbench.models import create_model
    from clutterbench.zoo.checkpoint import legacy_fields

    cfg = legacy_fields("direction-cvae", {"train_objects": "leaves", "good_threshold": 0.8})
    assert cfg == {"min_good_score": 0.8}
    assert create_model("direction-cvae", **cfg).config.min_good_score == 0.8
    with pytest.raises(ValueError, match="unknown config key.*train_objects"):
        create_model("direction-cvae", train_objects="leaves")


def test_the_zoo_grid_shows_which_architecture_has_which_scenario(capsys):
    from clutterbench.datagen.clutter import SCENARIOS
    from clutterbench.models import list_models

    assert main(["zoo", "list", "--grid"]) == 0
    out = capsys.readouterr().out
    idx = hub.load_index()["models"]
    head = out.splitlines()[0].strip("| ").split(" | ")
    rows = {line.split(" | ")[0][2:]: line.strip("| ").split(" | ")[1:] for line in out.splitlines()[2:] if line.startswith("| ")}
    assert set(rows) == set(list_models())
    for arch, cells in rows.items():  # every cell says whether the index has ARCH.TAG
        assert cells == ["yes" if f"{arch}.{t}" in idx else "–" for t in head[1:]], arch
    scenarios = [s for s in SCENARIOS if s != "demo"]
    have = sum(f"{a}.{s}" in idx for a in list_models() for s in scenarios)
    assert f"per-scenario checkpoints: {have} of {len(list_models()) * len(scenarios)}" in out
    assert main(["zoo", "info", "ldp-object.demo", "--grid"]) == 2
    assert "--grid goes with zoo list, not zoo info" in capsys.readouterr().err


def test_a_scenario_without_its_own_checkpoint_takes_the_cross_scenario_one_trained_on_it(tiny, zoo_env, capsys):
    """After ARCH.<scenario>, the evaluator takes ARCH.all when the scenario's data is among what it
    was trained on; otherwise the old order (ARCH.demo, then the zoo's first ARCH.*)."""
    from clutterbench.eval.runner import resolve_checkpoints

    ck = zoo_env / "ck"
    train("ldp-object", tiny["dynamics"], ck, TrainConfig(max_steps=2, batch_size=4), progress=False)  # demo-dynamics@0.1.0
    for name in ("ldp-object.all", "ldp-object.aaa"):
        assert main(["zoo", "push", name, "--checkpoint", str(ck), "--to", str(zoo_env / "remote")]) == 0
    capsys.readouterr()
    assert resolve_checkpoints(["ldp-object"], "demo") == {"ldp-object": "ldp-object.all"}
    assert "the zoo has no ldp-object.demo; ldp-object uses ldp-object.all (trained on demo-dynamics@0.1.0)" in capsys.readouterr().err
    assert resolve_checkpoints(["ldp-object"], "desk") == {"ldp-object": "ldp-object.aaa"}  # .all never saw desk


def test_a_union_card_lists_its_datasets_alike_before_and_after_metrics_json():
    """A union checkpoint's card at the end of training (its datasets in training order) is the card
    remade from metrics.json (written with sorted keys): the datasets come in name order in both."""
    model = load_checkpoint("ldp-particle.all")
    src = hub.resolve("ldp-particle.all")
    config = json.loads((src / "config.json").read_text())
    metrics = json.loads((src / "metrics.json").read_text())
    parts = metrics["test_by_data"]
    shuffled = {k: parts[k] for k in sorted(parts, reverse=True)}
    assert list(shuffled) != list(parts)
    card = model_card(model, config, {**metrics, "test_by_data": shuffled})
    assert card == model_card(model, config, metrics)
    named = [line.split("`")[1] for line in card.splitlines() if line.startswith("| test · ")]
    assert list(dict.fromkeys(named)) == sorted(parts)
