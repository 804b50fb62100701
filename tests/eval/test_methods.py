"""Every method runs through the one runner; a new method plugs in without touching it; the
gripper executes real grasps in the live scene; scenario runs write tables, CSV and charts."""

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from clutterbench.datagen.observe import Observation
from clutterbench.eval import methods as M
from clutterbench.datagen.episode import Action, EpisodeConfig, RetrievalEnv
from clutterbench.eval.grasping import TopGrasp
from clutterbench.eval.methods import PAPER_METHODS, create_method, method_needs, register_method
from clutterbench.eval.rerun_log import recording_entities
from clutterbench.eval.runner import (ChecksConfig, EvalConfig, _load_model, evaluate, evaluate_scenarios, resolve_checkpoints,
                                     run_episode)

from scenes import settled_spec, stack_of_boxes


@pytest.fixture(scope="module")
def zoo_models():
    """The zoo's embedded demo checkpoints for every architecture the paper's methods need."""
    archs = method_needs(PAPER_METHODS) + ["affordance"]
    refs = resolve_checkpoints(archs, "demo")
    return refs, {a: _load_model(r) for a, r in refs.items()}


@pytest.fixture(scope="module")
def stack():
    objects, poses = stack_of_boxes()
    return settled_spec(objects, poses)


def test_every_paper_method_runs_an_episode_through_the_runner(zoo_models, stack):
    refs, models = zoo_models
    assert set(PAPER_METHODS) <= set(M.list_methods())
    for name in PAPER_METHODS:
        rec = run_episode(create_method(name, models), stack, target=0, cfg=EpisodeConfig(max_steps=4), seed=1,
                          episode="stack", checks=ChecksConfig(relation_sources=2, direction_q=3))
        assert rec["method"] == name and 1 <= rec["steps"] <= 4, name
        assert rec["step_records"][0]["obj"] in range(4)
        assert rec["direction_success"] is not None, name
        t = rec["time_s"]
        assert t["total"] >= t["plan"] >= 0 and t["checks"] > 0
        if name in ("naive", "safepicking"):
            assert rec["relations_checked"] == 0
        else:
            assert rec["relations_checked"] > 0 and 0.0 <= rec["relation_success"] <= 1.0, name
        if name == "oracle":
            assert rec["success"] and rec["relation_success"] == 1.0
        if name == "naive":
            assert not rec["success"] and rec["steps"] == 1


def test_ours_takes_the_corridor_direction_predictor_in_the_direction_slot(zoo_models, stack):
    """`--checkpoint direction-cvae=<a direction-corridor checkpoint>`: any direction-role model serves
    the methods' direction predictor; its choices are grid directions."""
    from clutterbench.common.directions import hemisphere_directions
    from clutterbench.models import create_model

    _, models = zoo_models
    torch.manual_seed(0)
    rec = run_episode(create_method("ours", {**models, "direction-cvae": create_model("direction-corridor")}), stack, target=0,
                      cfg=EpisodeConfig(max_steps=2), seed=1, episode="stack", checks=ChecksConfig(relation_sources=2, direction_q=3))
    grid = hemisphere_directions(17)
    for s in rec["step_records"]:
        assert np.abs(grid @ np.asarray(s["direction"]) - 1).min() < 1e-6, s["direction"]
    # every relation the LDP was asked about is kept with its P(moved); the first step's graph is those above 0.5
    first = rec["step_records"][0]
    assert first["asked"] and all(i != j and 0.0 <= pk <= 1.0 for i, j, pk in first["asked"])
    assert {tuple(e) for e in first["graph"]["edges"]} <= {(i, j) for i, j, pk in first["asked"] if pk > 0.5}


def test_allpairs_asks_every_pair_and_broadcasting_asks_fewer(zoo_models, stack):
    _, models = zoo_models
    cfg = EpisodeConfig(max_steps=1)
    off = ChecksConfig(relation_sources=0, direction_q=0)
    wo_rb = run_episode(create_method("wo-rb", models), stack, 0, cfg, seed=1, checks=off)
    ours = run_episode(create_method("wo-dp", models), stack, 0, cfg, seed=1, checks=off)
    visible = 4
    assert wo_rb["queries"] == visible * (visible - 1) + visible  # all ordered pairs + one direction per object
    assert 0 < ours["queries"] < wo_rb["queries"]


def test_a_new_method_plugs_in_without_touching_the_runner(stack):
    class Highest(M.Policy):
        name = "highest-first"

        def act(self, obs: Observation) -> Action:
            z = {int(k): obs.object_points(k)[:, 2].max() for k in obs.visible()}
            return Action(max(z, key=z.get), M.UP.copy(), {"log": ["highest object first"]})

    register_method("highest-first", group="diagnostic")(lambda models, solver: Highest())
    try:
        rec = run_episode(create_method("highest-first"), stack, 0, EpisodeConfig(), seed=1,
                          checks=ChecksConfig(relation_sources=0, direction_q=0))
        assert [s["obj"] for s in rec["step_records"]][:2] == [2, 1] and rec["success"]
    finally:
        del M.METHODS["highest-first"]


def test_unknown_method_missing_checkpoint_and_unknown_tag():
    with pytest.raises(ValueError, match="unknown method 'magic'; known methods: ours, "):
        create_method("magic")
    with pytest.raises(ValueError, match="method 'ours' needs a ldp-particle and a direction-cvae checkpoint"):
        create_method("ours")
    with pytest.raises(ValueError, match="no checkpoint for architecture 'ldp-particle'.*ldp-particle.demo"):
        resolve_checkpoints(["ldp-particle"], "desk", zoo_tag="nosuchtag")


def test_a_scenario_without_its_own_checkpoint_says_which_one_it_uses(capsys):
    assert resolve_checkpoints(["ldp-particle"], "desk") == {"ldp-particle": "ldp-particle.desk"}
    assert resolve_checkpoints(["allpairs"], "kitchen") == {"allpairs": "allpairs.kitchen"}
    assert capsys.readouterr().err == ""
    # the zoo has no affordance.demo and no affordance.all: the first affordance.* by name stands in
    assert resolve_checkpoints(["affordance"], "demo") == {"affordance": "affordance.desk"}
    data = json.loads((Path(__file__).resolve().parents[2] / "zoo" / "index.json").read_text())["models"]["affordance.desk"]["data"]
    assert data.startswith("desk-grasps@")
    assert f"the zoo has no affordance.demo; affordance uses affordance.desk (trained on {data})" in capsys.readouterr().err


def test_the_direction_slot_takes_the_scenarios_best_direction_predictor(capsys):
    """`ours` uses the scenario's direction-role checkpoint whose held-out leaves gain most over
    always-up (desk: direction-corridor.desk), says so, and the run config names it; an explicit
    checkpoint or a zoo tag still wins, and a scenario without a rated one keeps the old rule."""
    assert resolve_checkpoints(["direction-cvae"], "desk") == {"direction-cvae": "direction-corridor.desk"}
    assert "direction-cvae uses direction-corridor.desk" in capsys.readouterr().err
    assert resolve_checkpoints(["direction-cvae"], "desk", zoo_tag="demo") == {"direction-cvae": "direction-cvae.demo"}
    assert resolve_checkpoints(["direction-cvae"], "desk", overrides={"direction-cvae": "direction-cvae.desk"}) == {
        "direction-cvae": "direction-cvae.desk"}
    # kitchen: direction-corridor.kitchen gains +0.044 over up on held-out leaves, direction-cvae.kitchen +0.029
    assert resolve_checkpoints(["direction-cvae"], "kitchen") == {"direction-cvae": "direction-corridor.kitchen"}
    # food: direction-corridor.food +0.025, direction-cvae.food +0.000 (it picks up throughout)
    assert resolve_checkpoints(["direction-cvae"], "food") == {"direction-cvae": "direction-corridor.food"}
    assert resolve_checkpoints(["direction-cvae"], "demo") == {"direction-cvae": "direction-cvae.demo"}


def test_gripper_execution_grasps_the_top_box_and_refuses_a_covered_one(stack):
    cfg = EpisodeConfig(execution="gripper")
    env = RetrievalEnv(stack, 0, cfg, seed=1)
    obs = env.observe()
    before = env.poses()
    # the bottom box is covered: the hand cannot reach it, and the live scene is not touched
    covered = env.step(Action(0, M.UP.copy(), grasp=TopGrasp().plan(obs, 0, 0)))
    assert not covered.retrieved and covered.grasp["reason"] == "pre-grasp pose in collision"
    assert np.array_equal(env.poses(), before) and env.present.all()
    assert [p["phase"] for p in covered.grasp["hand"]["phases"]] == ["pre-grasp"]
    top = env.step(Action(2, M.UP.copy(), grasp=TopGrasp().plan(obs, 2, 0)))
    assert top.retrieved and top.grasp["success"] and top.moved == [] and not env.present[2]
    assert len(env.sim.scene.get_all_articulations()) == 0  # the gripper left with the box
    hand = top.grasp["hand"]  # what the recording draws: the hand per phase, the palm's path, the pads
    assert [p["phase"] for p in hand["phases"]] == ["pre-grasp", "closed", "end"]
    assert {b["link"] for b in hand["phases"][1]["boxes"]} == {"rx", "finger_l", "finger_r"}
    assert len(hand["pads"]) >= 2 and len(hand["path"]) >= 10
    assert hand["path"][-1][2] - min(p[2] for p in hand["path"]) > 0.15  # down to the box, then up with it
    with pytest.raises(ValueError, match="gripper execution needs a grasp for object 1"):
        env.step(Action(1, M.UP.copy()))


def test_a_failed_grasp_is_retried_with_the_planners_next_candidate(stack):
    """A failed grasp can leave the pile as it was, so the policy asks for the same object again;
    the runner counts the object's failed grasps and the planner takes its next candidate, so the
    retry is not the same failure again."""

    class MissesFirst(TopGrasp):  # the first grasp closes on the air 30 cm above the box
        def __init__(self):
            super().__init__()
            self.asked = []

        def plan(self, obs, obj, seed, attempt=0):
            self.asked.append((int(obj), attempt))
            g = super().plan(obs, obj, seed, attempt)
            if attempt == 0:
                g["point"] = np.asarray(g["point"]) + [0.0, 0.0, 0.3]
            return g

    env = RetrievalEnv(stack, 2, EpisodeConfig(execution="gripper"), seed=1)
    obs = env.observe()
    cands = [TopGrasp().plan(obs, 2, 0, attempt=a) for a in range(3)]
    closing = [np.asarray(c["rotation"])[:, 1] for c in cands]  # the pads' closing axis
    assert abs(closing[0] @ closing[1]) < 0.1  # the next candidate closes across the other axis
    planner = MissesFirst()
    rec = run_episode(create_method("naive", {}), stack, target=2, cfg=EpisodeConfig(execution="gripper", max_steps=3), seed=1,
                      grasps=planner, checks=ChecksConfig(relation_sources=1, direction_q=3))
    assert planner.asked == [(2, 0), (2, 1)]
    first, second = rec["step_records"]
    assert not first["retrieved"] and second["retrieved"] and rec["success"] and rec["grasp_failures"] == 1
    # the failed grasp nudged the pile by micrometres, so the retry's view differs a little
    assert np.allclose(second["grasp"]["point"], cands[1]["point"], atol=1e-3)
    assert abs(np.asarray(second["grasp"]["rotation"])[:, 1] @ closing[1]) > 0.99
    assert "grasp attempt 2 on object 2: the planner's next candidate" in second["log"]


def test_affordance_planner_takes_its_best_scored_pile_candidate(zoo_models, stack):
    """The affordance planner scores the pile candidates (what its grasps data holds) and takes the
    best; with rank=False, or where the pile offers none, the paper's cVAE rule."""
    from clutterbench.datagen.grasp_candidates import pile_grasps
    from clutterbench.datagen.gripper import GRASPS, GRIPPER
    from clutterbench.eval.grasping import RANK_CANDIDATES, AffordanceGrasp

    refs, _ = zoo_models
    model = _load_model(refs["affordance"])
    env = RetrievalEnv(stack, 0, EpisodeConfig(execution="gripper"), seed=1)
    obs = env.observe()
    cands = pile_grasps(obs.points, obs.labels, 2, RANK_CANDIDATES, GRASPS[GRIPPER])
    plan = AffordanceGrasp(model).plan(obs, 2, 0)
    assert plan["ranked"] == len(cands) >= 1
    points, labels = M.scene_tensors(obs)
    mask = labels == 2
    with torch.no_grad():
        scores = [float(model.score_grasps(points, mask, torch.tensor(c.point[None], dtype=torch.float32),
                                           torch.tensor(c.rotation[None, None], dtype=torch.float32))) for c, _ in cands]
    best = cands[int(np.argmax(scores))][0]
    assert np.array_equal(plan["point"], best.point) and plan["score"] == pytest.approx(max(scores), abs=1e-6)
    paper, again = (AffordanceGrasp(model, rank=False).plan(obs, 2, 0) for _ in range(2))
    assert "ranked" not in paper and all(np.array_equal(paper[k], again[k]) for k in ("point", "rotation"))


def test_gripper_episode_with_affordance_grasps_is_recorded(zoo_models, tiny, tmp_path):
    refs, _ = zoo_models
    out = tmp_path / "grip"
    cfg = EpisodeConfig(execution="gripper", max_steps=3)
    r = evaluate(tiny["directions"], ["oracle-up"], out, checkpoints={"affordance": refs["affordance"]},
                 config=EvalConfig(episode=cfg, progress=False, checks=ChecksConfig(relation_sources=1, direction_q=3)))
    rec = r["records"][0]
    assert r["config"]["grasp_planner"] == "affordance" and rec["grasp_planner"] == "affordance"
    assert all(s["grasp"] is not None and "reason" in s["grasp"] for s in rec["step_records"])
    assert rec["grasp_failures"] == sum(not s["retrieved"] for s in rec["step_records"])
    ents = recording_entities(next(out.glob("recordings/oracle-up/*.rrd")))
    assert "/world/grasp" in ents and "/world/hand/pre-grasp" in ents
    if any(s["grasp"]["reason"] != "pre-grasp pose in collision" for s in rec["step_records"]):
        assert {"/world/hand/closed", "/world/hand/path"} <= ents


def test_scenario_run_writes_tables_csv_charts_and_resumes(zoo_models, tiny_store, tmp_path):
    refs, _ = zoo_models
    out = tmp_path / "run"
    methods = ["naive", "ours", "oracle"]
    config = EvalConfig(store=tiny_store, progress=False, checks=ChecksConfig(relation_sources=1, direction_q=3), workers=2)
    kw = dict(checkpoint_overrides={a: refs[a] for a in method_needs(methods)}, config=config)
    r = evaluate_scenarios(["demo"], methods, out, **kw)
    md = (out / "results.md").read_text()
    assert "### demo (demo-directions@0.1.0, 1 test clutters)" in md and "| ours |" in md and "relation success" in md
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert [row["method"] for row in rows] == methods and {row["scenario"] for row in rows} == {"demo"}
    assert float(rows[2]["success_rate"]) == r["metrics"]["demo"]["oracle"]["success_rate"]
    for key in ("success_rate", "displacement_cm", "steps_common", "relation_success", "direction_success"):
        png = out / "plots" / f"{key}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 2000
    assert len(list(out.glob("demo/recordings/*/*.rrd"))) == 3 and not list(out.glob("**/*.partial"))
    cfg = json.loads((out / "demo" / "config.json").read_text())
    assert cfg["checkpoints"]["ldp-particle"]["name"] == refs["ldp-particle"] and len(cfg["checkpoints"]["ldp-particle"]["weights_sha256"]) == 64
    # resume: finished episodes are read back, not rerun; other settings are refused
    mtimes = {p: p.stat().st_mtime_ns for p in out.glob("demo/episodes/*/*.json")}
    evaluate_scenarios(["demo"], methods, out, **kw)
    assert {p: p.stat().st_mtime_ns for p in out.glob("demo/episodes/*/*.json")} == mtimes
    with pytest.raises(ValueError, match="made from a different checks"):
        evaluate_scenarios(["demo"], methods, out, **{**kw, "config": dataclasses.replace(
            config, checks=ChecksConfig(relation_sources=2, direction_q=3))})
    # the report reads the run folder: CIs, paired differences, the paper's tables, the failure attribution
    from clutterbench.cli import main

    rec = json.loads(next(out.glob("demo/episodes/ours/*.json")).read_text())
    assert all(isinstance(st["neighbours"], list) and st["fell"] == [] for st in rec["step_records"])
    assert main(["report", str(out), "--paper", "--failures"]) == 0
    md = (out / "report.md").read_text()
    assert "## demo" in md and "| ours | 1 |" in md and "Paired differences" in md and "| oracle | 1 |" in md
    assert "Failed episodes by the first disturbing step's cause" in md
    rows = list(csv.DictReader(open(out / "report.csv")))
    assert {r["metric"] for r in rows} >= {"success_rate", "success_rate_diff"} and all(r["track"] == "all" for r in rows)
    assert (out / "report-plots" / "success_rate.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["report", str(tmp_path / "nothing-here")]) == 2


def test_an_object_pushed_off_the_table_counts_once_and_leaves_the_scene():
    """The table has no floor: a fallen object is counted in the step that pushed it off, then taken
    away, so it cannot add metres of free fall to later steps; a fallen target is not retrieved."""
    from scenes import box

    items = [box(0.28, 0.0, 0.02, (0.06, 0.06, 0.04)), box(0.345, 0.0, 0.02, (0.06, 0.06, 0.04)),
             box(-0.2, 0.0, 0.02, (0.06, 0.06, 0.04))]
    spec = settled_spec([s for s, _ in items], np.stack([p for _, p in items]))
    push = np.array([1.0, 0.0, 0.0])
    env = RetrievalEnv(spec, 2, EpisodeConfig(), seed=0)
    first = env.step(Action(0, push))
    assert first.fell == [1] and 1 in first.moved and env.fallen[1] and not env.present[1]
    assert 0 < first.displacement_cm < 100
    second = env.step(Action(2, M.UP.copy()))
    assert second.translation[1] is None and second.moved == [] and second.fell == []
    assert env.target_retrieved and not env.success and env.done
    env = RetrievalEnv(spec, 1, EpisodeConfig(), seed=0)
    env.step(Action(0, push))
    assert env.done and not env.target_retrieved and not env.success


def test_mutual_support_fallback_looks_for_the_least_disturbing_removal(stack):
    from clutterbench.eval.solver import SolverConfig

    from scenes import book_tent

    off = ChecksConfig(relation_sources=0, direction_q=0)
    tent = settled_spec(*book_tent())
    rec = run_episode(create_method("oracle-ms"), tent, 0, EpisodeConfig(max_steps=1), seed=1, checks=off)
    log = rec["step_records"][0]["log"]
    assert any(line.startswith("no safe leaf: 1 is predicted to move [0]") for line in log), log
    plain = run_episode(create_method("oracle"), tent, 0, EpisodeConfig(max_steps=1), seed=1, checks=off)
    assert not any("no safe leaf" in line for line in plain["step_records"][0]["log"])
    # where the leaf is safe, the fallback changes nothing
    a = run_episode(create_method("oracle-ms"), stack, 0, EpisodeConfig(), seed=1, checks=off)
    b = run_episode(create_method("oracle"), stack, 0, EpisodeConfig(), seed=1, checks=off)
    assert a["success"] and [s["obj"] for s in a["step_records"]] == [s["obj"] for s in b["step_records"]]
    with pytest.raises(ValueError, match="fallback 'random' must be one of none, least-disturbance"):
        SolverConfig(fallback="random")
    with pytest.raises(ValueError, match="relation-threshold 1.5 must be a probability"):
        SolverConfig(relation_threshold=1.5)


def test_an_unseen_target_and_a_raising_method_end_their_episode_only(zoo_models, tmp_path):
    """The cube under the tray is never seen: SafePicking pulls it blind instead of raising, and a
    method that raises ends only its own episode, recorded with the traceback."""
    import json as _json

    from clutterbench.datagen.clutter import settle_spec, spec_from_user_json
    from clutterbench.eval.runner import evaluate_spec

    spec = settle_spec(spec_from_user_json(_json.loads(open("examples/cube-under-tray.json").read()), "cube-under-tray"))
    _, models = zoo_models
    rec = run_episode(create_method("safepicking", models), spec, 0, EpisodeConfig(max_steps=2), seed=1,
                      checks=ChecksConfig(relation_sources=0, direction_q=0))
    assert rec["step_records"][0]["obj"] == 0 and "not visible" in rec["step_records"][0]["log"][0]

    class Broken(M.Policy):
        name = "broken"

        def act(self, obs):
            raise RuntimeError("this policy always fails")

    register_method("broken", group="diagnostic")(lambda models, solver: Broken())
    try:
        r = evaluate_spec(spec, 2, ["broken", "naive"], tmp_path / "run",
                          config=EvalConfig(progress=False, rerun=False, checks=ChecksConfig(relation_sources=0, direction_q=0)))
        from clutterbench.cli import main

        code = main(["eval", "--spec", "examples/cube-under-tray.json", "--target", "2", "--methods", "broken,naive",
                     "--out", str(tmp_path / "cli"), "--quiet", "--no-rerun", "--zoo-tag", "demo"])
    finally:
        M.METHODS.pop("broken")
    by = {x["method"]: x for x in r["records"]}
    assert not by["broken"]["success"] and "this policy always fails" in by["broken"]["error"]
    assert by["broken"]["failure"] == "the method raised RuntimeError: this policy always fails"
    assert r["errors"] == ["broken on custom: RuntimeError: this policy always fails"]
    assert by["naive"]["success"] and "error" not in by["naive"]
    assert code == 1, "the CLI finishes the other methods, then exits non-zero with a summary"
    assert (tmp_path / "cli" / "episodes" / "naive" / "cube-under-tray.json").is_file()
    # every registered method ends the unseen-target episode as a failure with a reason, none raises
    every = [m for m in M.list_methods() if all(a in models for a in M.METHODS[m].needs)]
    r = evaluate_spec(spec, 0, every, tmp_path / "all", checkpoints=zoo_models[0],
                      config=EvalConfig(progress=False, rerun=False, checks=ChecksConfig(relation_sources=0, direction_q=0)))
    assert len(every) >= 13 and r["errors"] == []
    assert all(x["success"] or x["failure"] for x in r["records"])
