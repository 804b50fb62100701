"""PhysX settings (datagen/sim.py PhysicsConfig): the default changes nothing, a setting reaches every
shape and body, is recorded where labels are made, and the evaluator's episodes run it too."""

import dataclasses
import shutil

import numpy as np
import pytest

from clutterbench.datagen.pipeline import GenConfig, generate_stage
from clutterbench.datagen.probe import probe
from clutterbench.datagen.sim import PHYSX_DEFAULTS, PhysicsConfig, PullConfig, Sim
from clutterbench.datagen.step import pull_config

from scenes import settled_spec, stack_of_boxes

FAST = PhysicsConfig(contact_offset=0.006, solver_iterations=4)


def _shapes(sim):
    return [s for e in sim.scene.entities for c in e.components if hasattr(c, "collision_shapes") for s in c.collision_shapes]


def test_a_setting_reaches_every_shape_and_body_and_the_default_is_physx_own():
    spec = settled_spec(*stack_of_boxes())
    default = Sim.from_poses(spec.geometries(), spec.poses)
    assert {round(float(s.contact_offset), 6) for s in _shapes(default)} == {0.01}
    assert {b.solver_position_iterations for b in default.bodies} == {10}
    fast = Sim.from_poses(spec.geometries(), spec.poses, physics=FAST)
    shapes = _shapes(fast)
    assert len(shapes) == len(_shapes(default)) and {round(float(s.contact_offset), 6) for s in shapes} == {0.006}  # table too
    assert {b.solver_position_iterations for b in fast.bodies} == {4}


def test_probes_under_a_setting_are_deterministic_and_keep_the_known_answer():
    spec = settled_spec(*stack_of_boxes())
    geoms = spec.geometries()
    pull = PullConfig(physics=FAST)
    a = probe(geoms, spec.poses, 1, np.array([0.0, 0.0, 1.0]), pull=pull)
    b = probe(geoms, spec.poses, 1, np.array([0.0, 0.0, 1.0]), pull=pull)
    assert a.translation.tobytes() == b.translation.tobytes() and a.rotation.tobytes() == b.rotation.tobytes()
    assert a.translation[2] > 0.01 and a.translation[3] < 0.003  # the top box follows the middle one; the lone one stays
    d = probe(geoms, spec.poses, 1, np.array([0.0, 0.0, 1.0]))
    assert d.translation.tobytes() != a.translation.tobytes(), "a different setting is a different simulation"


def test_a_contact_offset_within_the_pull_clearance_is_refused():
    with pytest.raises(ValueError, match=r"contact_offset 0\.004 m must exceed the pull clearance 0\.005 m"):
        PullConfig(physics=PhysicsConfig(contact_offset=0.004)).validate()
    with pytest.raises(ValueError, match=r"contact_offset 0\.004 m must exceed the pull clearance"):
        GenConfig(contact_offset=0.004)
    with pytest.raises(ValueError, match=r"solver_iterations must be an integer in 1\.\.255, got 0"):
        PhysicsConfig(solver_iterations=0).validate()
    with pytest.raises(ValueError, match="label rule 1"):
        pull_config(1, FAST)
    assert PullConfig.from_json(PullConfig(physics=FAST).to_json()) == PullConfig(physics=FAST)
    assert "physics" not in PullConfig().to_json() and PullConfig.from_json(PullConfig().to_json()) == PullConfig()


def test_a_setting_is_recorded_where_labels_are_made_and_episodes_run_it(tiny, tiny_store, tmp_path):
    from clutterbench.eval.runner import EvalConfig, evaluate

    from clutterbench.datagen.pipeline import GEN_PULL, LEGACY_STEP

    # new datasets record the generator's step settings; the old ones are recorded nowhere, so the
    # manifests of every dataset made before the settings existed stay as they are and read back so
    gen = tiny["directions"].manifest
    assert gen["generator"]["contact_offset"] == GEN_PULL.physics.contact_offset and gen["pull"] == GEN_PULL.to_json()
    assert (gen["generator"]["pull_hold"], gen["generator"]["pull_settle"]) == (GEN_PULL.hold, GEN_PULL.settle)
    legacy = GenConfig(**LEGACY_STEP)
    assert not set(LEGACY_STEP) & set(legacy.stage_config("directions")) and legacy.pull() == PullConfig()
    old = GenConfig.from_manifests({"generator": {"directions": 17, "labels": 2}})
    assert old.physics == PHYSX_DEFAULTS and old.pull() == PullConfig()
    store = tmp_path / "store"
    shutil.copytree(tiny_store, store)
    cfg = GenConfig(directions=3, contact_offset=FAST.contact_offset, solver_iterations=FAST.solver_iterations)
    d = generate_stage("directions", cfg, "0.3.0", store, {"clutters": tiny["clutters"]}, progress=False)
    assert d.manifest["generator"]["contact_offset"] == 0.006 and d.manifest["generator"]["solver_iterations"] == 4
    made = dataclasses.replace(FAST, timestep=GEN_PULL.physics.timestep)  # the generator's time step, FAST's others
    assert d.manifest["pull"] == dataclasses.replace(GEN_PULL, physics=made).to_json()
    parents = {"clutters": tiny["clutters"], "directions": d}
    # certificates and pair labels follow their sweep's physics, whatever the config says
    certs = generate_stage("certificates", GenConfig(certify_rollouts=60, split="test"), "0.3.0", store, parents, progress=False)
    assert certs.manifest["generator"]["contact_offset"] == 0.006 and certs.manifest["pull"]["physics"] == made.to_json()
    dyn = generate_stage("dynamics", GenConfig(particles=64), "0.3.0", store, parents, progress=False)
    assert dyn.manifest["pull"]["physics"] == made.to_json()
    r = evaluate(f"{d.name}@{d.version}", ["naive"], tmp_path / "run", config=EvalConfig(store=store, progress=False, rerun=False))
    (rec,) = r["records"]
    assert rec["episode_config"]["pull"] == d.manifest["pull"]  # the episodes ran the labels' step
    assert r["config"]["episode_config"]["pull"]["physics"] == made.to_json()
    # episodes in PhysX's own setting do not name it (records made before the setting existed resume)
    from clutterbench.eval.runner import _cfg_json
    from clutterbench.datagen.episode import EpisodeConfig

    assert "physics" not in _cfg_json(EpisodeConfig())["pull"] and "grasp" not in _cfg_json(EpisodeConfig())  # kinematic: no hand
    assert "physics" not in _cfg_json(EpisodeConfig(execution="gripper"))["grasp"]["retrieve"]
    assert PHYSX_DEFAULTS.is_default and not FAST.is_default


def test_desk_takes_its_own_step_unless_a_flag_sets_one():
    """New desk directions default to the 1/180 s step (SCENARIO_PULL), every other scenario to
    GEN_PULL; the scenario decides once the stage knows it, a flag overrides it, and hold and
    settle left unset last as long as the scenario's at the step set. desk-directions@1.3.0 is
    desk's default: its committed generator config is what `datagen directions --first 80` records."""
    import json
    from pathlib import Path

    from clutterbench.cli import _gen_config, build_parser
    from clutterbench.datagen.pipeline import GEN_PULL, SCENARIO_PULL, GenConfig

    desk = SCENARIO_PULL["desk"]
    assert (desk.physics.timestep, desk.hold, desk.settle, desk.steps) == (1 / 180, 22, 22, 90)
    assert GenConfig(scenario="desk").pull() == desk and GenConfig(scenario="kitchen").pull() == GEN_PULL
    assert dataclasses.replace(GenConfig(), scenario="desk").pull() == desk  # resolved when the scenario is known
    other = GenConfig(scenario="desk", timestep=1 / 120).pull()
    assert (other.physics.timestep, other.hold, other.settle, other.steps) == (1 / 120, 15, 15, 60)
    assert GenConfig(scenario="desk", pull_hold=30).pull().hold == 30
    a = build_parser().parse_args(["datagen", "directions", "--from", "desk-clutters@1.0.0", "--first", "80"])
    made = json.loads((Path(__file__).resolve().parents[2] / "datasets/desk-directions/1.3.0/manifest.json").read_text())
    assert _gen_config(a, scenario="desk").stage_config("directions") == made["generator"]
    assert _gen_config(a, scenario="desk").pull().to_json() == made["pull"]
