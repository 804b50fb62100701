"""The command line: help on every subcommand; bad input gets one sentence, exit 2, nothing written."""

import subprocess
import sys

import pytest

from clutterbench.cli import build_parser, main

def _commands(parser, prefix=()):
    """Every command path of the parser: (), ("datagen",), ("datagen", "clutters"), ..."""
    import argparse

    yield prefix
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, (*prefix, name))


SUBCOMMANDS = [" ".join(c) for c in _commands(build_parser())]


def test_every_command_is_covered():
    assert {"", "datagen certify", "report", "data", "zoo", "scene"} <= set(SUBCOMMANDS)


@pytest.mark.parametrize("cmd", SUBCOMMANDS)
def test_help(cmd, capsys):
    """`--help` works on the top level and on every subcommand (a stray % once broke the top level)."""
    with pytest.raises(SystemExit) as e:
        main([*cmd.split(), "--help"])
    assert e.value.code == 0
    assert ("usage: clutterbench " + cmd).strip() in capsys.readouterr().out


def test_console_script_runs():
    exe = [sys.executable, "-m", "clutterbench.cli", "--version"]
    assert subprocess.run(exe, capture_output=True, text=True).stdout.startswith("clutterbench ")


def test_unknown_subcommand(capsys):
    with pytest.raises(SystemExit) as e:
        main(["frobnicate"])
    assert e.value.code == 2 and "invalid choice: 'frobnicate'" in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["clutters", "--scenario", "kitchenette"], "unknown scenario 'kitchenette'"),
    (["clutters", "--clutters", "0"], "clutters must be a positive integer, got 0"),
    (["all", "--directions", "-3"], "directions must be a positive integer, got -3"),
    (["all", "--directions", "4"], "direction count 4 must be 1 + 2k"),
    (["clutters", "--version", "1.0"], "dataset version '1.0' must be a semantic version"),
    (["directions", "--from", "demo-clutters@9.9.9"], "dataset demo-clutters@9.9.9 is not in the store"),
    (["directions", "--from", "demo-clutters"], "must look like NAME@VERSION"),
])
def test_datagen_bad_input_writes_nothing(tmp_path, capsys, args, message):
    store = tmp_path / "store"
    try:
        code = main(["datagen", *args, "--store", str(store), "--quiet"])
    except SystemExit as e:
        code = e.code
    assert code == 2
    assert message in capsys.readouterr().err
    assert not store.exists() or not any(store.rglob("*.tar"))


def test_datagen_refuses_other_config_at_same_version(tiny_store, capsys):
    code = main(["datagen", "clutters", "--store", str(tiny_store), "--seed", "42", "--quiet"])
    assert code == 2 and "bump --version" in capsys.readouterr().err


def test_datagen_stage_needs_the_right_parent(tiny_store, capsys):
    code = main(["datagen", "dynamics", "--from", "demo-clutters@0.1.0", "--store", str(tiny_store), "--quiet"])
    assert code == 2 and "reads from a clutters and directions dataset" in capsys.readouterr().err


def test_train_unknown_model_writes_nothing(tiny, tmp_path, capsys):
    out = tmp_path / "ck"
    code = main(["train", "ldp-magic", "--data", str(tiny["dynamics"].dir), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "unknown model 'ldp-magic'" in err and "ldp-particle" in err
    assert not out.exists()


def test_train_bad_counts(tiny, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "ldp-particle", "--data", str(tiny["dynamics"].dir), "--out", str(tmp_path / "x"), "--epochs", "0"])
    assert e.value.code == 2 and "epochs must be a positive integer, got 0" in capsys.readouterr().err


def test_train_bad_device_leaves_the_folder_alone(tiny, tmp_path, capsys):
    import torch

    out = tmp_path / "ck"
    out.mkdir()
    (out / "keep").write_text("x")
    bad = {"tpu": "device must be 'cpu' or 'cuda', got 'tpu'"}
    if not torch.cuda.is_available():
        bad["cuda"] = "device 'cuda': this machine has no CUDA device"
    for device, message in bad.items():  # refused by the flag's check (TrainConfig's), before anything runs
        with pytest.raises(SystemExit) as e:
            main(["train", "ldp-particle", "--data", str(tiny["dynamics"].dir), "--out", str(out), "--force", "--device", device, "--quiet"])
        assert e.value.code == 2 and message in capsys.readouterr().err
        assert (out / "keep").read_text() == "x"


def test_train_wrong_kind_of_dataset(tiny_store, tmp_path, capsys):
    out = tmp_path / "ck"
    code = main(["train", "ldp-particle", "--data", "demo-clutters@0.1.0", "--store", str(tiny_store), "--out", str(out), "--quiet"])
    assert code == 2 and "trains on a dynamics dataset, got demo-clutters@0.1.0" in capsys.readouterr().err
    assert not out.exists()


def test_eval_unknown_method_writes_nothing(tiny, tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["eval", "--data", str(tiny["directions"].dir), "--methods", "naive,magic", "--out", str(out), "--quiet"])
    assert code == 2 and "unknown method 'magic'" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("args, message", [
    (["--checkpoint", "runs/x"], "--checkpoint 'runs/x' must look like ARCH=REF"),
    (["--methods", "ours", "--zoo-tag", "nosuchtag"], "no checkpoint for architecture 'ldp-particle'"),
    (["--methods", "wo-dp", "--checkpoint", "ldp-particle=/nonexistent/ckpt"], "is not a checkpoint: config.json is missing"),
    (["--episodes", "5"], "--episodes 5 is more than the 1 test clutters"),
    (["--workers", "0"], "workers must be a positive integer, got 0"),
])
def test_eval_bad_input_is_one_sentence_and_writes_nothing(tiny, tmp_path, capsys, args, message):
    out = tmp_path / "run"
    try:
        code = main(["eval", "--data", str(tiny["directions"].dir), "--methods", "naive", "--out", str(out), "--quiet", *args])
    except SystemExit as e:  # argparse's own checks
        code = e.code
    assert code == 2 and message in capsys.readouterr().err
    assert not out.exists()


def test_eval_on_a_user_written_spec(tmp_path, capsys):
    out = tmp_path / "spec-run"
    assert main(["eval", "--spec", "examples/three-box-stack.json", "--target", "0", "--methods", "naive,oracle-up",
                 "--out", str(out), "--quiet", "--direction-q", "3"]) == 0
    text = capsys.readouterr().out
    assert "| oracle-up | 1 | 1.00 ± 0.00 |" in text and "| naive | 1 | 0.00 ± 0.00 |" in text
    rec = (out / "episodes" / "oracle-up" / "three-box-stack.json").read_text()
    assert '"target": 0' in rec and (out / "recordings" / "oracle-up" / "three-box-stack.rrd").is_file()
    assert main(["eval", "--spec", "examples/three-box-stack.json", "--target", "7", "--methods", "naive",
                 "--out", str(tmp_path / "bad"), "--quiet"]) == 2
    assert "--target 7 is not an object id" in capsys.readouterr().err and not (tmp_path / "bad").exists()


@pytest.mark.parametrize("kind, parts", [
    ("clutters", ("objects per clutter", "categories", "piles rejected")),
    ("directions", ("support-chain depth", "support-set size", "best direction")),
    ("dynamics", ("adjacent pairs by direction", "moved:")),
    ("grasps", ("held", "outcomes")),
])
def test_data_verify_and_info(tiny_store, capsys, tmp_path, kind, parts):
    ref = f"demo-{kind}@0.1.0"
    assert main(["data", "verify", ref, "--store", str(tiny_store)]) == 0
    assert "shards verified" in capsys.readouterr().out
    sheet = tmp_path / "sheet.md"
    assert main(["data", "info", ref, "--store", str(tiny_store), "--out", str(sheet)]) == 0
    text = sheet.read_text()
    for part in parts:
        assert part in text, part
    assert main(["data", "verify", str(tmp_path)]) == 2
    assert "holds no manifest.json" in capsys.readouterr().err


def test_view_command(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nope.rrd")]) == 2
    f = tmp_path / "a.rrd"
    f.write_bytes(b"x")
    assert main(["view", str(f), "--web", "--print-command"]) == 0
    assert "--bind 127.0.0.1" in capsys.readouterr().out


def test_scene_settles_example_and_refuses_bad_json(tmp_path, capsys):
    from pathlib import Path

    example = Path(__file__).parents[1] / "examples" / "three-box-stack.json"
    out = tmp_path / "settled.json"
    assert main(["scene", str(example), "--out", str(out)]) == 0
    import json

    settled = json.loads(out.read_text())
    assert len(settled["poses"]) == 3 and len(settled["poses"][0]) == 7
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["scene", str(bad), "--out", str(tmp_path / "x.json")]) == 2
    assert "is not valid JSON" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_eval_spec_warns_about_what_the_view_hides(tmp_path, capsys):
    """A 2 cm cube under a 30 cm tray: the camera sees none of it."""
    args = ["eval", "--spec", "examples/cube-under-tray.json", "--methods", "naive", "--quiet", "--no-rerun", "--direction-q", "0"]
    assert main([*args, "--target", "1", "--out", str(tmp_path / "a")]) == 0
    assert "object(s) 0 touch the target 1 but show no visible point" in capsys.readouterr().err
    assert main([*args, "--target", "0", "--out", str(tmp_path / "b")]) == 0
    assert "the target, object 0, has no visible point in the first observation" in capsys.readouterr().err
    assert main([*args, "--target", "2", "--out", str(tmp_path / "c")]) == 0
    assert "warning" not in capsys.readouterr().err
