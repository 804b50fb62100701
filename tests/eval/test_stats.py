"""Confidence intervals, paired differences and the report built from episode records."""

import json

import numpy as np
import pytest

from clutterbench.eval.report import ReportConfig, build_report, markdown, write_report
from clutterbench.common.stats import bootstrap_mean, mcnemar_exact, paired


def test_bootstrap_interval_covers_the_mean_and_is_seeded():
    v = np.random.default_rng(0).normal(1.0, 0.5, 200)
    iv = bootstrap_mean(v, seed=3)
    assert iv.low < iv.mean < iv.high and iv.n == 200
    assert abs((iv.high - iv.low) / 2 - 1.96 * 0.5 / np.sqrt(200)) < 0.02, "close to the normal CI for n=200"
    assert bootstrap_mean(v, seed=3) == iv and bootstrap_mean(v, seed=4) != iv
    assert bootstrap_mean([None, None]).n == 0 and bootstrap_mean([None, None]).fmt() == "–"
    assert bootstrap_mean([1.0, None, 0.0]).n == 2


def test_mcnemar_exact():
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(10, 0) == pytest.approx(2 / 2 ** 10)
    assert mcnemar_exact(5, 5) == 1.0
    assert mcnemar_exact(3, 9) == mcnemar_exact(9, 3) == pytest.approx(2 * sum(__import__("math").comb(12, i) for i in range(4)) / 2 ** 12)


def test_paired_difference_uses_shared_episodes_only():
    a = {f"e{k}": 1.0 for k in range(40)}
    b = {f"e{k}": float(k % 4 == 0) for k in range(40)}
    b["extra"] = 0.0
    p = paired(a, b, binary=True)
    assert p.diff.n == 40 and p.diff.mean == pytest.approx(0.75) and p.wins == 30 and p.losses == 0
    assert p.significant and p.p_value < 1e-6 and p.fmt().endswith("*")
    same = paired(a, dict(a), binary=True)
    assert not same.significant and same.p_value == 1.0
    few = paired({f"e{k}": 1.0 for k in range(10)}, {f"e{k}": float(k >= 3) for k in range(10)}, binary=True)
    assert few.diff.low > 0 and few.p_value == 0.25 and not few.significant, "3 discordant of 10: McNemar says no"


def _record(ep, method, success, steps=3, disp=0.0, track=None, plan=None):
    r = {"episode": ep, "method": method, "success": success, "target_retrieved": True, "steps": steps,
         "displacement_cm": disp, "queries": 5, "relation_success": None, "direction_success": 1.0,
         "time_s": {"total": 1.0}, "target": 0, "step_records": [{"moved": [] if success else [1], "obj": 0, "graph": None,
                                                                   "neighbours": [], "direction_check": {"ok": True}}]}
    if track:
        r["certificate"] = {"track": track, "plan_length": plan}
    return r


def test_report_splits_tracks_and_pairs_ours(tmp_path):
    run = tmp_path / "run" / "desk"
    for k in range(30):
        track = "standard" if k < 20 else "hard"
        recs = {"ours": _record(f"c{k}", "ours", k % 5 != 0, track=track, plan=3),
                "wo-dp": _record(f"c{k}", "wo-dp", k % 2 == 0, disp=2.0, track=track, plan=3),
                "oracle": _record(f"c{k}", "oracle", k < 20, steps=4, track=track, plan=3)}
        for m, r in recs.items():
            p = run / "episodes" / m / f"c{k}.json"
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(r))
    rep = build_report(tmp_path / "run", failures=True)
    assert list(rep["scenarios"]["desk"]) == ["all", "standard", "hard"]
    std = rep["scenarios"]["desk"]["standard"]["summary"]
    assert std["methods"]["oracle"]["success_rate"].mean == 1.0 and std["methods"]["ours"]["episodes"] == 20
    assert std["paired"]["wo-dp"]["success_rate"].diff.n == 20
    plans = rep["scenarios"]["desk"]["standard"]["plans"]["oracle"]
    assert plans["steps"].mean == 4 and plans["plan_length"].mean == 3 and plans["extra_steps"].diff.mean == 1
    md = markdown(rep, paper=True, failures=True)
    assert "## desk — standard track" in md and "| oracle | 20 |" in md and "0.84 ± 0.03" in md  # the paper's desk success for ours
    md2, pngs = write_report(tmp_path / "run", config=ReportConfig(paper=True))
    assert (tmp_path / "run" / "report.md").read_text() == md2 and len(pngs) == 18
    assert build_report(tmp_path / "run", track="hard")["scenarios"]["desk"].keys() == {"hard"}
    vs = build_report(tmp_path / "run", reference="oracle")["scenarios"]["desk"]["standard"]["summary"]["paired"]
    assert set(vs) == {"ours", "wo-dp"} and vs["ours"]["success_rate"].diff.mean > 0
    with pytest.raises(ValueError, match="reference method 'nope' has no episodes"):
        build_report(tmp_path / "run", reference="nope")
    with pytest.raises(ValueError, match="holds no episode records"):
        build_report(tmp_path / "run" / "desk" / "episodes" / "ours")


def test_report_gives_grasp_hold_and_safe_rates_for_gripper_runs(tmp_path):
    """Gripper episodes: the share of grasps that held and that were safe (held, nothing else moved),
    pooled over grasps with a CI over episodes; kinematic runs have no grasp section."""
    run = tmp_path / "run" / "desk"
    for k in range(12):
        r = _record(f"c{k}", "ours", True)
        # per episode 5 grasps: the first fails, the second holds but moves object 3, the retry of the
        # first holds cleanly (not a first grasp of its object), two more hold cleanly
        r["step_records"] = [{"retrieved": False, "moved": [], "obj": 1}, {"retrieved": True, "moved": [3], "obj": 2},
                             {"retrieved": True, "moved": [], "obj": 1},
                             {"retrieved": True, "moved": [], "obj": 4}, {"retrieved": True, "moved": [], "obj": 0}]
        r["grasp_failures"], r["grasp_planner"] = 1, "top"
        p = run / "episodes" / "ours" / f"c{k}.json"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(r))
        q = _record(f"c{k}", "wo-dp", True)  # a kinematic record: no grasps
        q["grasp_failures"] = None
        (run / "episodes" / "wo-dp").mkdir(parents=True, exist_ok=True)
        (run / "episodes" / "wo-dp" / f"c{k}.json").write_text(json.dumps(q))
    rep = build_report(tmp_path / "run")
    g = rep["scenarios"]["desk"]["all"]["grasps"]
    assert set(g) == {"ours"} and g["ours"]["grasps"] == 60 and g["ours"]["episodes"] == 12 and g["ours"]["planner"] == "top"
    assert g["ours"]["hold_rate"].mean == 0.8 and g["ours"]["safe_rate"].mean == 0.6 and g["ours"]["hold_rate"].n == 12
    # each object's first grasp only: 4 per episode, 3 held, 2 safe
    assert g["ours"]["first_grasps"] == 48 and g["ours"]["first_hold_rate"].mean == 0.75 and g["ours"]["first_safe_rate"].mean == 0.5
    md = markdown(rep)
    assert "Grasps (gripper execution)" in md and "| ours | top | 12 | 60 | 0.80" in md and "| 48 | 0.75" in md
    write_report(tmp_path / "run", config=ReportConfig(plots=False))
    csv_text = (tmp_path / "run" / "report.csv").read_text()
    assert "grasp_hold_rate" in csv_text and "grasp_first_safe_rate" in csv_text


def _write_run(root, recs):
    for r in recs:
        p = root / "desk" / "episodes" / r["method"] / f"{r['episode']}.json"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(r))


def test_report_against_another_run_pairs_each_method_with_itself(tmp_path, capsys):
    """--against: this run − another run of the same episodes, per method, with the checkpoints
    that differ; an episode made from another clutter or target is refused, naming it."""
    from clutterbench.cli import main
    from clutterbench.eval.report import against

    def rec(ep, method, success, ckpt, disp=0.0):
        r = _record(ep, method, success, disp=disp, track="standard", plan=3)
        r["inputs"] = {"clutter_sha256": f"sha-{ep}", "target": 0}
        r["checkpoints"] = {"ldp-particle": ckpt} if method == "ours" else {}
        if method == "oracle-up":  # the same zoo name, re-published with other weights
            r["checkpoints"] = {"ldp-particle": "ldp-particle.desk"}
            r["inputs"]["checkpoints"] = {"ldp-particle": {"name": "ldp-particle.desk", "weights_sha256": ckpt * 8}}
        return r

    new, old = tmp_path / "new", tmp_path / "old"
    # ours: 9 episodes won and 1 lost on the same 30 episodes with the new checkpoint; oracle the same
    _write_run(new, [rec(f"c{k}", "ours", k < 20, "ldp-particle.desk", disp=1.0) for k in range(30)]
               + [rec(f"c{k}", "oracle", True, None) for k in range(30)] + [rec("c0", "oracle-up", True, "aa")])
    _write_run(old, [rec(f"c{k}", "ours", 8 <= k < 19 or k == 25, "ldp-particle.demo", disp=3.0) for k in range(30)]
               + [rec(f"c{k}", "oracle", True, None) for k in range(30)] + [rec("c99", "ours", False, "ldp-particle.demo")]
               + [rec("c0", "oracle-up", True, "bb")])
    res = against(new, old)["desk"]
    sr = res["ours"]["success_rate"]
    assert sr.diff.n == 30 and (sr.wins, sr.losses) == (9, 1) and sr.diff.mean == pytest.approx(8 / 30)
    assert res["ours"]["displacement_cm"].diff.mean == pytest.approx(-2.0)
    assert res["ours"]["checkpoints"] == {"ldp-particle": ["ldp-particle.desk", "ldp-particle.demo"]}
    assert res["oracle"]["checkpoints"] == {} and res["oracle"]["success_rate"].diff.mean == 0
    assert res["oracle-up"]["checkpoints"] == {"ldp-particle": ["ldp-particle.desk (weights aaaaaaaa)", "ldp-particle.desk (weights bbbbbbbb)"]}
    assert main(["report", str(new), "--against", str(old), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert f"## Against {old}" in out and "| desk | ours | 30 | +0.27" in out and "| 9 / 1 |" in out
    assert "ldp-particle: ldp-particle.desk → ldp-particle.demo" in out and "| desk | oracle | 30 |" in out
    assert json.loads((new / "report.json").read_text())["against"]["desk"]["ours"]["success_rate"]["wins"] == 9
    # another clutter under the same episode name is not the same episode
    bad = json.loads((old / "desk" / "episodes" / "ours" / "c3.json").read_text())
    bad["inputs"]["clutter_sha256"] = "other"
    (old / "desk" / "episodes" / "ours" / "c3.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="episode c3 of ours is not the same episode .* its clutter_sha256 is sha-c3 here and other there"):
        against(new, old)
    assert main(["report", str(new), "--against", str(tmp_path / "nowhere"), "--no-plots"]) == 2
    assert "--against" in capsys.readouterr().err
