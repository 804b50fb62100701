"""The two levers of the cheaper physics (issue 17): coarser wall cells for the concave shells, and a
longer physics time step. Neither touches what the releases made before them hold."""

import dataclasses

import numpy as np
import pytest
import trimesh

from clutterbench.datagen.clutter import generate_clutter
from clutterbench.datagen.episode import EpisodeConfig
from clutterbench.datagen.objects import CELLS, SHELL_CELLS, ObjectSpec, build_geometry, check_params, sample_spec, with_cells
from clutterbench.datagen.pipeline import GenConfig, LEGACY_STEP
from clutterbench.datagen.probe import probe
from clutterbench.datagen.sim import PHYSX_DEFAULTS, TIMESTEP, PhysicsConfig, PullConfig, Sim

from scenes import settled_spec, stack_of_boxes


@pytest.mark.parametrize("category", sorted(SHELL_CELLS))
def test_coarse_cells_are_fewer_and_keep_the_hollow(category):
    fine = sample_spec(category, np.random.default_rng(3))
    assert with_cells(fine, "fine") is fine  # the fine cells name nothing: the releases' specs stay as they are
    coarse = with_cells(fine, "coarse")
    check_params(category, coarse.params)
    gf, gc = build_geometry(fine), build_geometry(coarse)
    sectors, bands = CELLS["coarse"][category]
    assert len(gc.parts) < len(gf.parts) and coarse.params["sectors"] == sectors and coarse.params["bands"] == bands
    # the hollow is kept: the axis above the base is inside no cell, and the volume is close to the fine one's
    r, h = float(fine.params["radius"]), float(fine.params["height"])
    probe_points = np.array([[0.0, 0.0, z] for z in np.linspace(0.0, h / 2 - 0.002, 5)])  # origin: the box centre
    for g in (gf, gc):
        assert not any(trimesh.convex.convex_hull(p).contains(probe_points).any() for p in g.parts)
    assert abs(gc.volume - gf.volume) < 0.1 * gf.volume
    # the rim stays where it was: the walls' corners are on the same circle
    rim = lambda g: max(float(np.linalg.norm(p[:, :2], axis=1).max()) for p in g.parts)
    assert rim(gc) == pytest.approx(rim(gf), rel=1e-6)


def test_cells_parameters_are_checked_in_one_sentence():
    bowl = sample_spec("bowl", np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"parameter 'sectors' must be an integer of at least 6 .* got 4"):
        check_params("bowl", {**bowl.params, "sectors": 4})
    with pytest.raises(ValueError, match=r"parameter 'bands' must be an integer of at least 1 .* got 1.5"):
        check_params("bowl", {**bowl.params, "bands": 1.5})
    with pytest.raises(ValueError, match=r"unknown parameter 'sectors'; a box takes size"):
        check_params("box", {"size": [0.1, 0.1, 0.1], "sectors": 8})
    with pytest.raises(ValueError, match=r"unknown cells 'medium'; expected one of fine, coarse"):
        with_cells(bowl, "medium")
    with pytest.raises(ValueError, match=r"cells must be one of fine, coarse, got 'medium'"):
        GenConfig(cells="medium")


def test_a_coarse_pile_has_the_fine_piles_objects_in_fewer_cells():
    fine = generate_clutter("kitchen", 7)
    coarse = generate_clutter("kitchen", 7, cells="coarse")
    assert [o.category for o in coarse.objects] == [o.category for o in fine.objects]
    for a, b in zip(fine.objects, coarse.objects):  # the same draws; only the cells are named
        assert {k: v for k, v in b.params.items() if k not in ("sectors", "bands")} == a.params
    parts = lambda spec: sum(len(g.parts) for g in spec.geometries())
    assert parts(coarse) < parts(fine)
    assert np.array_equal(coarse.poses, generate_clutter("kitchen", 7, cells="coarse").poses)  # deterministic
    # recorded only when coarse: every clutters release made before the option keeps its config
    assert "cells" not in GenConfig().stage_config("clutters") and GenConfig(cells="coarse").stage_config("clutters")["cells"] == "coarse"


def test_a_time_step_reaches_the_scene_keeps_the_pull_speed_and_is_recorded_only_when_set():
    half = PhysicsConfig(contact_offset=0.006, timestep=1 / 120)
    assert Sim(half).scene.timestep == pytest.approx(1 / 120) and Sim().scene.timestep == pytest.approx(TIMESTEP)
    cfg = GenConfig(timestep=1 / 120, pull_hold=15, pull_settle=15)
    pull = cfg.pull()
    assert (pull.steps, pull.hold, pull.settle) == (60, 15, 15) and pull.physics == half
    assert cfg.stage_config("directions")["timestep"] == pytest.approx(1 / 120)
    assert "timestep" not in PullConfig(physics=PhysicsConfig(contact_offset=0.006)).to_json()["physics"]
    assert PullConfig.from_json(pull.to_json()) == pull
    legacy = GenConfig(**LEGACY_STEP)
    assert "timestep" not in legacy.stage_config("directions") and legacy.pull() == PullConfig()
    with pytest.raises(ValueError, match=r"physics timestep must be in \[1/1000, 1/60\] s, got 0.05"):
        PhysicsConfig(timestep=0.05).validate()
    with pytest.raises(ValueError, match=r"gripper execution runs the hand's drive tuned at 0.00416667 s"):
        EpisodeConfig(execution="gripper", pull=pull)
    # the evaluator's gripper episodes run the same step in the hand's time step: each phase as long
    back = pull.at_timestep(TIMESTEP)
    assert (back.steps, back.hold, back.settle, back.physics.timestep) == (120, 30, 30, TIMESTEP)
    assert EpisodeConfig(execution="gripper", pull=back).pull.physics.contact_offset == 0.006 and back.at_timestep(TIMESTEP) is back
    assert PHYSX_DEFAULTS.steps(120) == 120 and half.steps(120) == 60


def test_probes_at_a_longer_time_step_are_deterministic_and_keep_the_known_answer():
    spec = settled_spec(*stack_of_boxes())
    geoms = spec.geometries()
    pull = GenConfig(timestep=1 / 120, pull_hold=15, pull_settle=15).pull()
    up = np.array([0.0, 0.0, 1.0])
    a, b = (probe(geoms, spec.poses, 1, up, pull=pull) for _ in range(2))
    assert a.translation.tobytes() == b.translation.tobytes()
    assert a.translation[2] > 0.01 and a.translation[3] < 0.003  # the top box follows the middle one; the lone one stays
    assert a.distance == pytest.approx(probe(geoms, spec.poses, 1, up, pull=dataclasses.replace(pull, physics=PHYSX_DEFAULTS, steps=120)).distance)
