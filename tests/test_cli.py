"""The command line: help on every subcommand; bad input gets one sentence, exit 2, nothing written."""

import subprocess
import sys

import pytest

from clutterbench.cli import main

SUBCOMMANDS = ["datagen", "data", "train", "eval", "view", "demo"]


@pytest.mark.parametrize("cmd", SUBCOMMANDS)
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    assert "usage: clutterbench " + cmd in capsys.readouterr().out


def test_console_script_runs():
    exe = [sys.executable, "-m", "clutterbench.cli", "--version"]
    assert subprocess.run(exe, capture_output=True, text=True).stdout.startswith("clutterbench ")


def test_unknown_subcommand(capsys):
    with pytest.raises(SystemExit) as e:
        main(["frobnicate"])
    assert e.value.code == 2 and "invalid choice: 'frobnicate'" in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["--scenario", "kitchenette"], "unknown scenario 'kitchenette'"),
    (["--clutters", "0"], "clutters must be a positive integer, got 0"),
    (["--directions", "-3"], "directions must be a positive integer, got -3"),
    (["--directions", "4"], "direction count 4 must be 1 + 2k"),
])
def test_datagen_bad_input_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "ds"
    try:
        code = main(["datagen", "--out", str(out), "--quiet", *args])
    except SystemExit as e:
        code = e.code
    assert code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_datagen_refuses_other_dataset(tiny_dataset, capsys):
    code = main(["datagen", "--out", str(tiny_dataset), "--seed", "42", "--quiet"])
    assert code == 2 and "already holds a different dataset" in capsys.readouterr().err


def test_train_unknown_model_writes_nothing(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "ck"
    code = main(["train", "ldp-magic", "--data", str(tiny_dataset), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "unknown model 'ldp-magic'" in err and "ldp-particle" in err
    assert not out.exists()


def test_train_bad_counts(tiny_dataset, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "ldp-particle", "--data", str(tiny_dataset), "--out", str(tmp_path / "x"), "--steps", "0"])
    assert e.value.code == 2 and "steps must be a positive integer, got 0" in capsys.readouterr().err


def test_eval_unknown_method_writes_nothing(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["eval", "--data", str(tiny_dataset), "--methods", "naive,magic", "--out", str(out), "--quiet"])
    assert code == 2 and "unknown method 'magic'" in capsys.readouterr().err
    assert not out.exists()


def test_data_verify_and_info(tiny_dataset, capsys, tmp_path):
    assert main(["data", "verify", str(tiny_dataset)]) == 0
    assert "shards verified" in capsys.readouterr().out
    sheet = tmp_path / "sheet.md"
    assert main(["data", "info", str(tiny_dataset), "--out", str(sheet)]) == 0
    text = sheet.read_text()
    for part in ("objects per clutter", "categories", "support-chain depth", "label balance"):
        assert part in text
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
