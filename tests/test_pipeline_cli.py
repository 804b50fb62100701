"""The whole path through the command line on tiny inputs: datagen -> verify -> train -> eval."""

import json

import pytest

from clutterbench.cli import main

SMALL = ["--set", "sa_centers=[32,8]", "--set", "sa_neighbors=[16,8]", "--set", "sa_mlps=[[16,32],[32,64]]",
         "--set", "global_mlp=[64]", "--set", "fp_mlps=[[64],[64],[64]]", "--set", "head_hidden=[32]"]


def test_cli_end_to_end(tmp_path, capsys):
    ck, run = tmp_path / "ck", tmp_path / "run"
    st = ["--store", str(tmp_path / "store")]
    assert main(["datagen", "clutters", "--clutters", "1", "--test-clutters", "1", "--points", "1024", "--seed", "5",
                 "--quiet", *st]) == 0
    assert main(["datagen", "directions", "--from", "demo-clutters@0.1.0", "--directions", "3", "--quiet", *st]) == 0
    assert main(["datagen", "dynamics", "--from", "demo-directions@0.1.0", "--particles", "64", "--quiet", *st]) == 0
    assert main(["datagen", "grasps", "--from", "demo-clutters@0.1.0", "--grasps", "1", "--quiet", *st]) == 0
    out = capsys.readouterr().out
    for line in ("demo-clutters@0.1.0", "piles rejected", "support edges", "adjacent", "held"):
        assert line in out, line
    for kind in ("clutters", "directions", "dynamics", "grasps"):
        assert main(["data", "verify", f"demo-{kind}@0.1.0", *st]) == 0
    data = "demo-dynamics@0.1.0"
    assert main(["train", "ldp-particle", "--data", data, *st, "--out", str(ck), "--max-steps", "2", "--batch-size", "4", "--quiet", *SMALL]) == 0
    assert json.loads((ck / "config.json").read_text())["model"]["head_hidden"] == [32]
    # an existing checkpoint is not overwritten silently
    assert main(["train", "ldp-particle", "--data", data, *st, "--out", str(ck), "--max-steps", "2", "--quiet"]) == 2
    assert main(["eval", "--data", "demo-directions@0.1.0", *st, "--methods", "naive,wo-dp", "--checkpoint", f"ldp-particle={ck}",
                 "--out", str(run), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "| naive |" in out and "| wo-dp |" in out
    assert len(list(run.glob("recordings/*/*.rrd"))) == 2


@pytest.mark.slow
def test_demo_runs_and_prints_the_table(tmp_path, capsys, real_registry):
    from clutterbench.demo import run_demo

    assert run_demo(tmp_path / "demo", quiet=True) == 0
    out = capsys.readouterr().out
    for m in ("ours", "wo-dp", "wo-pr", "wo-rb", "wo-ga", "rd-gnn", "safepicking", "oracle", "naive"):
        assert f"| {m} |" in out
    for kind in ("clutters", "directions", "dynamics"):  # the demo rebuilds the committed datasets byte for byte
        assert f"demo-{kind}@0.1.0: byte for byte the committed dataset" in out
    res = json.loads((tmp_path / "demo" / "eval" / "results.json").read_text())
    assert res["metrics"]["oracle"]["success_rate"] >= res["metrics"]["naive"]["success_rate"]
