"""The comparative evaluation writes records, a table and one rerun recording per episode, and resumes."""

import json

import numpy as np
import pytest

from clutterbench.eval.runner import EvalConfig, evaluate
from clutterbench.eval.methods import create_method, list_methods
from clutterbench.eval.rerun_log import recording_entities


def test_evaluate_two_methods_with_recordings_and_resume(tiny, tmp_path):
    out = tmp_path / "run"
    r = evaluate(tiny["directions"], ["naive", "oracle-up"], out, config=EvalConfig(progress=False))
    assert set(r["metrics"]) == {"naive", "oracle-up"}
    rrds = sorted(out.glob("recordings/*/*.rrd"))
    assert len(rrds) == 2 and all(p.stat().st_size > 1000 for p in rrds)
    ents = recording_entities(next(out.glob("recordings/oracle-up/*.rrd")))
    for e in ("/world/points", "/world/support", "/world/action", "/graph", "/log"):
        assert e in ents, f"{e} missing from the recording ({sorted(ents)})"
    assert any(e.startswith("/displacement/obj_") for e in ents)
    from clutterbench.eval.rerun_log import recording_rows

    rec_json = json.loads(next(out.glob("episodes/oracle-up/*.json")).read_text())
    rows = recording_rows(next(out.glob("recordings/oracle-up/*.rrd")))
    assert rows["/log"]["static"] == 0 and rows["/log"]["timed"] >= 3, "the decisions log is timed, so the viewer shows it"
    assert rows["/world/points"]["timed"] == rec_json["steps"] + 1, "a cloud per step and one after the last action"
    assert rows["/world/truth"]["timed"] >= 1 and rows["blueprints"]["static"] == 1
    assert not list(out.glob("**/*.partial"))
    rec = json.loads(next(out.glob("episodes/oracle-up/*.json")).read_text())
    assert rec["seed"] == rec["clutter_seed"] and rec["step_records"]
    # every probed direction's outcome is kept: oracle-up pulls up, the first of them
    dc = rec["step_records"][0]["direction_check"]
    assert len(dc["probed"]) == rec["checks"]["direction_q"] == 9
    assert dc["probed"][0] == [dc["chosen_moved"], dc["chosen"]] and [dc["best_moved"], dc["best"]] == min(dc["probed"])
    # and what the view showed: a neighbour in the view is a visible object
    assert all(s["visible"] and set(s["neighbours"]) <= set(s["visible"]) for s in rec["step_records"])
    assert "| naive |" in (out / "results.md").read_text()
    res = json.loads((out / "results.json").read_text())
    assert res["config"]["methods"] == ["naive", "oracle-up"]
    # resume: finished episodes are read back, not rerun
    mtimes = {p: p.stat().st_mtime_ns for p in out.glob("episodes/*/*.json")}
    evaluate(tiny["directions"], ["naive", "oracle-up"], out, config=EvalConfig(progress=False))
    assert {p: p.stat().st_mtime_ns for p in out.glob("episodes/*/*.json")} == mtimes


def test_unknown_method_and_missing_checkpoint():
    with pytest.raises(ValueError, match="unknown method 'magic'; known methods: "):
        create_method("magic")
    with pytest.raises(ValueError, match="needs a ldp-particle checkpoint"):
        create_method("wo-dp")
    assert {"naive", "oracle", "wo-dp"} <= set(list_methods())


def test_steps_are_averaged_over_episodes_every_compared_method_solved():
    """The bounds are references: naive failing everywhere does not empty the common set."""
    from clutterbench.eval.runner import aggregate

    def rec(m, e, success, steps):
        return {"method": m, "episode": e, "success": success, "steps": steps, "displacement_cm": 0.0, "queries": 0,
                "time_s": {"total": 1.0}, "n_objects": 3, "step_records": []}

    records = [rec("ours", "a", True, 2), rec("ours", "b", True, 4), rec("wo-dp", "a", True, 3), rec("wo-dp", "b", False, 12),
               rec("naive", "a", False, 1), rec("naive", "b", False, 1), rec("oracle", "a", True, 2), rec("oracle", "b", True, 3)]
    a = aggregate(records, ["ours", "wo-dp", "oracle", "naive"])
    assert a["ours"]["common_episodes"] == 1 and a["ours"]["steps_common"] == 2 and a["wo-dp"]["steps_common"] == 3
    assert a["oracle"]["steps_common"] == 2 and np.isnan(a["naive"]["steps_common"])  # naive solved none of them
    assert a["naive"]["common_episodes"] == 0 and a["oracle"]["common_episodes"] == 1
    only_bounds = aggregate([r for r in records if r["method"] in ("oracle", "naive")], ["oracle", "naive"])
    assert only_bounds["oracle"]["common_episodes"] == 0


def test_a_certified_plan_longer_than_the_step_limit_gets_its_steps(tiny, tiny_store, tmp_path):
    """An episode of a release with certificates never fails for the step limit alone: its limit is
    at least the certified plan's length, and each record says which limit it ran under."""
    import shutil

    from clutterbench.datagen.episode import EpisodeConfig
    from clutterbench.datagen.pipeline import GenConfig, generate_stage
    from clutterbench.datasets.reader import read_samples

    store = tmp_path / "store"
    shutil.copytree(tiny_store, store)  # the session's store stays without certificates
    d = tiny["directions"]
    parents = {"clutters": tiny["clutters"], "directions": d}
    certs = generate_stage("certificates", GenConfig(certify_rollouts=60, split="test"), d.version, store, parents, progress=False)
    (cert,) = [r["json"] for r in read_samples(certs.shards("certificates", "test"))]
    assert cert["certified"] and cert["plan_length"] >= 2, cert
    r = evaluate(f"{d.name}@{d.version}", ["oracle"], tmp_path / "run",
                 config=EvalConfig(episode=EpisodeConfig(max_steps=1), store=store, progress=False, rerun=False))
    (rec,) = r["records"]
    assert rec["certificate"]["plan_length"] == cert["plan_length"] and rec["max_steps"] == cert["plan_length"]
    assert rec["success"], "the oracle replays a safe plan within the certificate's length"
    assert certs.manifest["generator"]["episode_settle"] == 0
    # certificates are of episodes that start as the evaluation's do: the newest such version is used
    from clutterbench.eval.runner import load_certificates

    generate_stage("certificates", GenConfig(certify_rollouts=60, split="test", episode_settle=60), "0.2.0", store, parents,
                   progress=False)
    assert load_certificates(d, "test", store, True, EpisodeConfig())[1] == "demo-certificates@0.1.0"
    assert load_certificates(d, "test", store, True, EpisodeConfig(settle_steps=60))[1] == "demo-certificates@0.2.0"
    # and none of them certifies episodes that start otherwise: refused, nothing written
    with pytest.raises(ValueError, match=r"demo-certificates@0.2.0 certified episodes that settle 60 steps .* but these "
                                         r"episodes settle 30; regenerate the certificates"):
        evaluate(f"{d.name}@{d.version}", ["oracle"], tmp_path / "run60",
                 config=EvalConfig(episode=EpisodeConfig(settle_steps=30), store=store, progress=False, rerun=False,
                                   track="standard"))
    assert not (tmp_path / "run60").exists()


def test_miss_cost_takes_each_method_s_threshold_from_its_checkpoint(tiny, tmp_path, capsys):
    """--miss-cost K: ours and wo-dp run at the threshold their LDP checkpoint was calibrated to for
    cost K (metrics.json), which the run's config and every episode's inputs record; the oracle,
    which answers from the simulator, keeps --relation-threshold; a checkpoint without a calibration
    keeps it too and the run says so."""
    from pathlib import Path

    from clutterbench.cli import main
    from clutterbench.zoo.train import TrainConfig, train

    ck = tmp_path / "ldp"
    small = dict(sa_centers=[32, 8], sa_neighbors=[16, 8], sa_mlps=[[16, 32], [32, 64]], global_mlp=[64],
                 fp_mlps=[[64], [64], [64]], head_hidden=[32])
    m = train("ldp-particle", tiny["dynamics"], ck, TrainConfig(max_steps=2, batch_size=4, val_fraction=0.8), overrides=small, progress=False)
    want = m["calibration"]["by_miss_cost"]["3"]["relation_threshold"]
    spec = str(Path(__file__).resolve().parents[2] / "examples" / "cube-under-tray.json")
    common = ["eval", "--spec", spec, "--target", "0", "--quiet", "--no-rerun", "--relation-sources", "0", "--direction-q", "0",
              "--max-steps", "2"]
    out = tmp_path / "run"
    assert main([*common, "--out", str(out), "--methods", "ours,wo-dp,oracle", "--checkpoint", f"ldp-particle={ck}",
                 "--miss-cost", "3", "--relation-threshold", "0.45"]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["relation_thresholds"] == {"ours": want, "wo-dp": want, "oracle": 0.45}
    for method, t in cfg["relation_thresholds"].items():
        rec = json.loads((out / "episodes" / method / "cube-under-tray.json").read_text())
        assert rec["inputs"]["solver"]["relation_threshold"] == t and rec["inputs"]["solver"]["miss_cost"] == 3
    # a checkpoint calibrated before thresholds per miss cost, or not at all: ours keeps --relation-threshold, and says so
    import shutil

    for name, drop, said in (("older", "by_miss_cost", "calibrated before thresholds per miss cost were recorded"),
                             ("none", None, "no checkpoint of its models carries a relation threshold calibration")):
        old = tmp_path / name
        shutil.copytree(ck, old)
        metrics = json.loads((old / "metrics.json").read_text())
        if drop:
            del metrics["calibration"][drop]
        else:
            del metrics["calibration"]
        (old / "metrics.json").write_text(json.dumps(metrics))
        capsys.readouterr()
        out2 = tmp_path / f"run-{name}"
        assert main([*common, "--out", str(out2), "--methods", "ours", "--checkpoint", f"ldp-particle={old}", "--miss-cost", "2"]) == 0
        err = capsys.readouterr().err
        assert said in err and "keeps --relation-threshold 0.5" in err, err
        assert json.loads((out2 / "config.json").read_text())["relation_thresholds"] == {"ours": 0.5}
