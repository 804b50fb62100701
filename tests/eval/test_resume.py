"""Runs cannot mix: every finished episode is keyed by the hash of all its inputs, a rerun with other
inputs is refused naming what differs, and the outputs parse with strict JSON readers."""

import json
import math
from pathlib import Path


from clutterbench.cli import main

SPEC = str(Path(__file__).resolve().parents[2] / "examples" / "cube-under-tray.json")


def _eval(out, *extra):
    return main(["eval", "--spec", SPEC, "--out", str(out), "--quiet", "--no-rerun", "--relation-sources", "0",
                 "--direction-q", "0", *extra])


def _strict(text):
    def bad(c):
        raise ValueError(f"non-standard JSON constant {c}")

    return json.loads(text, parse_constant=bad)


def test_a_rerun_with_another_target_is_refused_naming_the_target(tmp_path, capsys):
    out = tmp_path / "run"
    assert _eval(out, "--target", "0", "--methods", "naive") == 0
    rec_path = out / "episodes" / "naive" / "cube-under-tray.json"
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()
    assert _eval(out, "--target", "2", "--methods", "naive") == 2
    err = capsys.readouterr().err
    assert "naive on cube-under-tray made from a different target (0 there, 2 now)" in err, err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before, "a refused rerun writes nothing"
    # the same inputs resume: naive is read back, a new method is added, a dropped one is no reason to refuse
    assert _eval(out, "--target", "0", "--methods", "naive,oracle-up") == 0
    assert rec_path.read_bytes() == before[rec_path]
    assert _eval(out, "--target", "0", "--methods", "oracle-up") == 0
    # another spec content under the same file name is another input too
    spec = json.loads(Path(SPEC).read_text())
    spec["poses"][2][0] = 0.3
    moved = tmp_path / "cube-under-tray.json"
    moved.write_text(json.dumps(spec))
    assert main(["eval", "--spec", str(moved), "--out", str(out), "--quiet", "--no-rerun", "--target", "0",
                 "--methods", "naive"]) == 2
    assert "made from a different clutter_sha256" in capsys.readouterr().err


def test_records_say_why_they_failed_and_every_output_is_strict_json(tmp_path):
    out = tmp_path / "run"
    assert _eval(out, "--target", "0", "--methods", "naive,oracle") == 0
    naive = json.loads((out / "episodes" / "naive" / "cube-under-tray.json").read_text())
    oracle = json.loads((out / "episodes" / "oracle" / "cube-under-tray.json").read_text())
    assert not naive["success"] and naive["failure"].startswith("step 1 (object 0 along [0.0, 0.0, 1.0]) moved object(s) 1")
    assert oracle["success"] and oracle["failure"] is None
    assert len(naive["inputs_sha256"]) == 64 and naive["inputs"]["target"] == 0
    for p in out.rglob("*.json"):
        _strict(p.read_text())  # NaN (steps of a method that solved nothing) is written as null
    res = _strict((out / "results.json").read_text())
    assert res["metrics"]["naive"]["steps_common"] is None
    prov = res["config"]["provenance"]
    assert isinstance(prov["command"], list) and "git_commit" in prov and "git_dirty" in prov
    assert prov["packages"]["sapien"] == "3.0.3" and prov["written_at"].endswith("+00:00")


def test_write_json_atomic_writes_null_for_nan(tmp_path):
    from clutterbench.datasets.manifest import write_json_atomic

    write_json_atomic(tmp_path / "x.json", {"a": math.nan, "b": [1.0, math.inf], "c": {"d": -math.inf}})
    assert _strict((tmp_path / "x.json").read_text()) == {"a": None, "b": [1.0, None], "c": {"d": None}}
    assert not list(tmp_path.glob("*.partial"))


def test_records_from_an_older_clutterbench_are_not_silently_resumed(tmp_path, capsys):
    out = tmp_path / "run"
    assert _eval(out, "--target", "0", "--methods", "naive") == 0
    p = out / "episodes" / "naive" / "cube-under-tray.json"
    rec = json.loads(p.read_text())
    del rec["inputs"], rec["inputs_sha256"]
    p.write_text(json.dumps(rec))
    capsys.readouterr()
    assert _eval(out, "--target", "0", "--methods", "naive") == 2
    assert "did not record its inputs" in capsys.readouterr().err


def test_a_spec_run_explains_its_table_and_records_hold_the_ground_truth(tmp_path):
    import csv

    out = tmp_path / "run"
    assert _eval(out, "--target", "2", "--methods", "naive,oracle") == 0
    md = (out / "results.md").read_text()
    assert md.startswith("# custom: spec:cube-under-tray (spec split, 1 episodes)") and "target 2" in md
    assert "steps (own successes)" in md and "mean ± the standard deviation over episodes" in md and "written 20" in md
    # naive fails on nothing here (the lone cube): both methods solved it, so both steps columns are filled
    row = next(line for line in md.splitlines() if line.startswith("| oracle |"))
    assert row.count("(n=1)") == 2, row
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert {"success_rate", "success_rate_std", "displacement_cm", "displacement_cm_std", "steps_solved", "solved_episodes",
            "time_total_s", "time_total_s_std"} <= set(rows[0])
    assert all(not k.endswith("_std") or k[:-4] in rows[0] for k in rows[0]), "every _std column follows its mean"
    assert (out / "plots" / "success_rate.png").read_bytes()[:4] == b"\x89PNG"
    rec = json.loads((out / "episodes" / "oracle" / "cube-under-tray.json").read_text())
    assert rec["categories"] == ["box", "box", "box"]
    gt = rec["ground_truth"]
    assert gt["support_edges"] == [[0, 1]] and gt["source"].startswith("sweep of 17 directions"), gt  # pulling the cube moves the tray


def test_records_under_the_old_name_of_a_setting_still_resume(tmp_path, capsys):
    """`solver.threshold` became `solver.relation_threshold`, and `solver.miss_cost` is new: a record made
    before, with the same value, is read back; with another value, or another miss cost, it is refused."""
    from clutterbench.eval.runner import _sha256_json

    out = tmp_path / "run"
    assert _eval(out, "--target", "0", "--methods", "naive") == 0
    path = out / "episodes" / "naive" / "cube-under-tray.json"
    rec = json.loads(path.read_text())
    solver = rec["inputs"]["solver"]
    solver["threshold"] = solver.pop("relation_threshold")  # as an older clutterbench wrote it
    del solver["miss_cost"]  # added later: records without it were made without it (None)
    rec["inputs_sha256"] = _sha256_json(rec["inputs"])
    path.write_text(json.dumps(rec))
    before = path.read_bytes()
    assert _eval(out, "--target", "0", "--methods", "naive") == 0
    assert path.read_bytes() == before, "read back, not rerun"
    capsys.readouterr()
    assert _eval(out, "--target", "0", "--methods", "naive", "--relation-threshold", "0.7") == 2
    assert "made from a different solver" in capsys.readouterr().err
    assert _eval(out, "--target", "0", "--methods", "naive", "--miss-cost", "2") == 2
    assert "made from a different solver" in capsys.readouterr().err


def test_a_gripper_record_from_before_gripper_6_reads_back_as_made_with_the_same_grasp():
    """Gripper 6 added two grasp settings (``min_grip_share``, ``offcentre``); gripper 5's records,
    written before, hold neither and must still match gripper 5's config today, and gripper 6's must not."""
    import dataclasses

    from clutterbench.datagen.episode import EpisodeConfig
    from clutterbench.datagen.gripper import GRASPS
    from clutterbench.eval.runner import _cfg_json, _episode_config

    raw = json.loads(json.dumps(dataclasses.asdict(EpisodeConfig(execution="gripper", grasp=GRASPS[5]))))
    older = json.loads(json.dumps(raw))
    del older["grasp"]["min_grip_share"], older["grasp"]["offcentre"]  # as records before gripper 6 hold it
    assert _episode_config(older) == _episode_config(raw) == _cfg_json(EpisodeConfig(execution="gripper", grasp=GRASPS[5]))
    six = _cfg_json(EpisodeConfig(execution="gripper", grasp=GRASPS[6]))
    assert six != _episode_config(older) and six["grasp"]["offcentre"] == [0.2, -0.2, 0.35, -0.35]
