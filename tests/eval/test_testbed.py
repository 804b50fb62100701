"""The gripper testbed: every category alone on the table, grasped by the analytic planner, lifted
and retrieved along every tilted and horizontal probe direction, holds (issue 15's bar per category)."""

import dataclasses
import hashlib
import json
import shutil

import numpy as np
import pytest

from clutterbench.cli import main
from clutterbench.datagen.grasp_candidates import analytic_grasps
from clutterbench.datagen.gripper import GRIPPER, HANDS
from clutterbench.datagen.objects import CATEGORIES
from clutterbench.eval import testbed

# gripper 2 (14 cm stroke): wider than the hand in every pose the testbed drew; trays: 1 of 8 fits
OUT_OF_REACH_2 = ("bowl", "plate", "tablet", "tray")
# gripper 3 (20 cm stroke, the default): plates 0 and 2 of the first four are wider (23 cm across)
OUT_OF_REACH_3 = {"plate": 0}


def _held(category: str, objects: int, gripper: int = 3) -> tuple[int, int]:
    cfg = testbed.TestbedConfig(objects=objects, categories=category, gripper=gripper)
    grasps = [g for i in range(objects) for g in testbed.run_unit(cfg, category, i)["grasps"]]
    return sum(g["held"] for g in grasps), len(grasps)


@pytest.mark.parametrize("category", list(CATEGORIES))
def test_every_grasp_of_the_first_two_objects_holds(category):
    held, tried = _held(category, 2)
    assert tried and held == tried, f"{category}: {tried - held} of {tried} grasps did not hold"


# plates: 6 of 8 are wider than the stroke, and of the 2 in reach a shallow one (1.8 cm) slips out of
# every grasp, its sloped rim wedged up between the pads (README.md, "Gripper"); not met, not tested
MEETS_THE_BAR = [c for c in CATEGORIES if c != "plate"]


@pytest.mark.slow
@pytest.mark.parametrize("category", MEETS_THE_BAR)
def test_category_meets_the_bar_over_eight_objects(category):
    held, tried = _held(category, 8)
    assert tried and held / tried >= 0.95, f"{category}: {held} of {tried} held"


@pytest.mark.parametrize("gripper,category,index", [(2, c, 0) for c in OUT_OF_REACH_2] + [(3, c, i) for c, i in OUT_OF_REACH_3.items()])
def test_wider_than_the_hand_is_out_of_reach(gripper, category, index):
    unit = testbed.run_unit(testbed.TestbedConfig(objects=index + 1, categories=category, gripper=gripper), category, index)
    assert unit["grasps"] == [], f"a {category} got a grasp from gripper {gripper} though it is wider than the opening"


def test_the_wrist_settles_before_the_fingers_close_on_a_thin_slab():
    """Gripper 3 holds the wrist at the grasp pose before closing (dwell_steps): its drives lag the
    approach by about 8 mm, and without the dwell the pads closed above a 1 cm tablet and slid off
    its top face (0 of 64 held at a 20 cm stroke before the dwell)."""
    base = testbed.TestbedConfig(objects=1, categories="tablet")
    unit = testbed.run_unit(base, "tablet", 0)
    assert unit["grasps"] and all(g["held"] for g in unit["grasps"][:4])
    cfg = dataclasses.replace(base.grasp(), dwell_steps=0)
    from clutterbench.common.directions import hemisphere_directions
    from clutterbench.datagen.gripper import execute_grasp
    from clutterbench.datagen.observe import observe
    from clutterbench.datagen.sim import Sim

    spec = testbed.place_alone("tablet", 0, 0)
    geom = spec.geometries()[0]
    obs = observe("raycast", [geom], spec.poses, num_points=2048, seed=0, views=testbed.VIEWS)
    cand = analytic_grasps(obs.object_points(0).astype(np.float64), cfg.hand)[0]
    sim = Sim.from_poses([geom], spec.poses, physics=cfg.retrieve.physics)
    r = execute_grasp(sim, 0, cand.point, cand.rotation, hemisphere_directions(17)[1], cfg, cand.opening)
    assert not r.success and r.opening < cand.width - 0.01  # the fingers closed over the slab, narrower than it


def test_planner_closes_across_the_narrow_axis_and_respects_the_stroke():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.03, -0.02, 0.0], [0.03, 0.02, 0.10], size=(800, 3))  # standing: 6 x 4 cm, 10 cm tall
    top, side = analytic_grasps(pts, HANDS[2])
    long = rng.uniform([-0.1, -0.02, 0.0], [0.1, 0.02, 0.10], size=(800, 3))
    assert [c.kind for c in analytic_grasps(long, HANDS[2])] == ["top"]  # too long to hold from the side
    assert abs(top.rotation[1, 1]) > 0.99 and top.rotation[2, 2] < -0.99  # opens along y, approaches down
    assert abs(side.rotation[2, 0]) > 0.99 and abs(side.rotation[2, 2]) < 1e-9  # horizontal along x
    assert top.opening == pytest.approx(top.width + 0.03)
    wide = rng.uniform([-0.1, -0.08, 0.0], [0.1, 0.08, 0.02], size=(800, 3))
    assert analytic_grasps(wide, HANDS[2]) == [] and analytic_grasps(pts, HANDS[1]) != []


def test_cli_writes_results_and_refuses_other_settings(tmp_path, capsys):
    out = tmp_path / "tb"
    assert main(["testbed", "--objects", "1", "--categories", "block,plate", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "| block | 1 | 0 | 16 | 16 |" in text and "out of reach for this hand: plate" in text
    res = json.loads((out / "results.json").read_text())
    assert res["bar_met"] and [r["category"] for r in res["rows"]] == ["block", "plate"]
    assert (out / "results.csv").read_text().splitlines()[0].startswith("category,objects,out_of_reach,grasps,held,hold_rate")
    assert (out / "hold_rates.png").stat().st_size > 1000
    before = (out / "units" / "block-000.json").read_bytes()
    assert main(["testbed", "--objects", "1", "--categories", "block", "--out", str(out), "--quiet"]) == 0  # resumed
    assert (out / "units" / "block-000.json").read_bytes() == before
    assert main(["testbed", "--objects", "1", "--categories", "block", "--gripper", "1", "--out", str(out), "--quiet"]) == 2
    assert f"made with gripper {GRIPPER}, this run asks for 1" in capsys.readouterr().err


def test_gripper_1_grasps_regenerate_the_0x_bytes(tiny_store, tmp_path):
    """The grasps stage of gripper 1 is the 0.x datasets' byte for byte (shards made by the code
    before gripper 2 existed, from the tiny config's clutters)."""
    from clutterbench.datagen.pipeline import GenConfig, generate_stage
    from clutterbench.datasets.registry import open_dataset

    from conftest import TINY, TINY_VERSION

    shutil.copytree(tiny_store / "demo-clutters", tmp_path / "demo-clutters")
    clutters = open_dataset(f"demo-clutters@{TINY_VERSION}", store=tmp_path)
    ds = generate_stage("grasps", GenConfig(**TINY, gripper=1), TINY_VERSION, tmp_path, parents={"clutters": clutters},
                        progress=False)
    got = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(ds.dir.glob("grasps-*.tar"))}
    # The hand is a PhysX articulation, and its rollouts are bit-stable on one machine but not across CPU
    # models (DESIGN.md §2): the 0.x code made the first pair, and the same code (commit 267b639) made the
    # second on an AMD EPYC machine of this project's kind, where rigid-body stages rebuild byte for byte.
    assert got in ({"grasps-test-000000.tar": "e07cc487a28815f894ca05b200d761dfa121241b898041f5ec3d9f5b285f01ce",
                    "grasps-train-000000.tar": "6993f53877b7f377b955d69ac48ef3ad73b1accd6ac85b563c1b123ef679fed2"},
                   {"grasps-test-000000.tar": "da648bc7a82276011db4d936dfa14f346fe25735b54ebb4ebf730e9f1dc25aac",
                    "grasps-train-000000.tar": "30340f44e7592f57ea6addb8f6f0665d30992d24556235ec4d44782f88ee65de"})
    assert "gripper" not in ds.manifest["generator"]  # gripper 1 is what manifests without the field were made with


def test_pile_candidates_check_the_hand_against_the_observed_cloud():
    """Two boxes side by side along x, 1 cm apart: closing across x would put a finger into the
    neighbour, so the clear candidate (across y) comes first and the other is counted as hitting.
    Gripper 3's candidates (gripper 5 drops the boxed-in ones, whose pads would keep under 1 cm of grip)."""
    from clutterbench.datagen.grasp_candidates import frame_with_opening, hand_boxes, pile_grasps, points_in_hand
    from clutterbench.datagen.gripper import GRASPS
    from clutterbench.datagen.objects import ObjectSpec, build_geometry
    from clutterbench.datagen.observe import observe

    objs = [ObjectSpec("box", {"size": [0.05, 0.07, 0.05]}), ObjectSpec("box", {"size": [0.05, 0.07, 0.05]})]
    poses = np.array([[0.0, 0.0, 0.025, 1, 0, 0, 0], [0.06, 0.0, 0.025, 1, 0, 0, 0]], float)
    obs = observe("raycast", [build_geometry(o) for o in objs], poses, num_points=4096, views=4)
    ranked = pile_grasps(obs.points, obs.labels, 0, 4, GRASPS[3])
    first = ranked[0][0]
    assert all(h == 0 for _, h in ranked) and abs(first.rotation[1, 1]) > 0.99, "clear grasps only, across y first"
    across_x = frame_with_opening(np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]))
    others = obs.points[obs.labels != 0]
    assert points_in_hand(others, hand_boxes(first.point, across_x, 0.08, GRASPS[3])) > 0, "across x, a finger goes into the neighbour"
    own = obs.points[obs.labels == 0]
    assert points_in_hand(own, hand_boxes(first.point, first.rotation, first.opening, GRASPS[3])[:2]) == 0  # the fingers straddle it
    # boxed in on every side: no clear grasp, so the least obstructed one alone, with its hits
    ring = [[0.0, 0.0, 0.025, 1, 0, 0, 0]] + [[0.055 * np.cos(a), 0.065 * np.sin(a), 0.025, 1, 0, 0, 0] for a in np.arange(8) * np.pi / 4]
    boxes = [ObjectSpec("box", {"size": [0.05, 0.07, 0.05]})] + [ObjectSpec("box", {"size": [0.03, 0.03, 0.05]})] * 8
    obs = observe("raycast", [build_geometry(o) for o in boxes], np.array(ring, float), num_points=8192, views=4)
    ((_, hits),) = pile_grasps(obs.points, obs.labels, 0, 4, GRASPS[3])
    assert hits > 0
    assert pile_grasps(obs.points, obs.labels, 0, 4, GRASPS[5]) == []


def test_pile_candidates_hold_the_object_between_the_pads():
    """A pen on the table: no candidate closes on nothing (the tilted ones lifted clear of the table
    by the hand's clearance) or holds the pen by its ends (across its length); a book lying flat on
    a box is not taken for a standing object, so it gets no side grasp under it."""
    from clutterbench.datagen.grasp_candidates import _variants, pile_grasps, points_between_pads
    from clutterbench.datagen.gripper import GRASPS
    from clutterbench.datagen.objects import ObjectSpec, build_geometry
    from clutterbench.datagen.observe import observe

    pen = ObjectSpec("pen", {"length": 0.14, "radius": 0.006})
    obs = observe("raycast", [build_geometry(pen)], np.array([[0.0, 0.0, 0.006, 0.7071068, 0, 0.7071068, 0]]), num_points=4096, views=1)
    own = obs.points[obs.labels == 0]
    every = _variants(own, GRASPS[2].hand, 0.03)
    assert any(points_between_pads(own, c) < 3 for c in every), "some tilted variant misses the pen"
    kept = [c for c, _ in pile_grasps(obs.points, obs.labels, 0, 8)]
    assert kept and all(points_between_pads(own, c) >= 3 for c in kept)
    assert all(c.width < 0.05 for c in kept), [(c.kind, round(c.width, 3)) for c in kept]
    assert not any(c.kind == "top-across" for c in every), "across the pen's length is not a grasp"
    flat = [ObjectSpec("box", {"size": [0.10, 0.10, 0.08]}), ObjectSpec("box", {"size": [0.05, 0.05, 0.02]})]
    poses = np.array([[0.0, 0.0, 0.04, 1, 0, 0, 0], [0.0, 0.0, 0.09, 1, 0, 0, 0]], float)
    obs = observe("raycast", [build_geometry(o) for o in flat], poses, num_points=4096, views=4)
    assert [c.kind for c in analytic_grasps(obs.points[obs.labels == 1], HANDS[2])] == ["top"]


def test_hand_ablations_are_settings_of_the_run(tmp_path, capsys):
    cfg = testbed.TestbedConfig(hand="solver_iterations=0,table_clearance=none")
    assert cfg.grasp().hand == dataclasses.replace(HANDS[GRIPPER], solver_iterations=0, table_clearance=None)
    assert testbed.unit_inputs(cfg, "pen", 0)["hand"] == "solver_iterations=0,table_clearance=none"
    assert "hand" not in testbed.unit_inputs(testbed.TestbedConfig(), "pen", 0)  # no override, nothing named
    for bad, said in (("grip=3", "is not KEY=VALUE with KEY one of max_opening"), ("finger_stiffness=soft", "must be a number")):
        with pytest.raises(SystemExit):
            main(["testbed", "--hand", bad, "--out", str(tmp_path / "x")])
        assert said in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    (tmp_path / "afile").write_text("")
    assert main(["testbed", "--objects", "1", "--categories", "pen", "--out", str(tmp_path / "afile"), "--quiet"]) == 2
    assert "is a file; expected a folder" in capsys.readouterr().err


def test_grasp_report_counts_a_grasps_dataset_and_refuses_another_kind(tiny_store):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "grasp_report.py"
    r = subprocess.run([sys.executable, str(script), "demo-grasps@0.1.0", "--store", str(tiny_store)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-1500:]
    assert "| all |" in r.stdout and "| first clear of each object |" in r.stdout and "first clear, " in r.stdout
    bad = subprocess.run([sys.executable, str(script), "demo-dynamics@0.1.0", "--store", str(tiny_store)], capture_output=True, text=True)
    assert bad.returncode == 2 and "is a dynamics dataset; expected a grasps dataset" in bad.stderr
    # --graphs: the first clear candidates of the support graphs' leaves and of the rest, which add up
    r = subprocess.run([sys.executable, str(script), "demo-grasps@0.1.0", "--store", str(tiny_store), "--graphs", "demo-directions@0.1.0"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-1500:]
    counts = {row.split(" | ")[0].lstrip("| "): int(row.split(" | ")[1]) for row in r.stdout.splitlines() if row.startswith("| first clear")}
    leaves, rest = counts["first clear, leaves of demo-directions@0.1.0"], counts["first clear, not leaves of demo-directions@0.1.0"]
    assert leaves > 0 and leaves + rest == counts["first clear of each object"]
    # per leaf, what the first clear candidate got and what the best clear one could: never less
    import re

    ceiling = re.search(r"first clear candidate held ([\d.]+) and was safe ([\d.]+); some clear candidate held ([\d.]+) "
                        r"and was safe ([\d.]+)", r.stdout)
    assert ceiling, r.stdout
    first_held, first_safe, any_held, any_safe = map(float, ceiling.groups())
    assert any_held >= first_held and any_safe >= first_safe and any_held >= any_safe
    bad = subprocess.run([sys.executable, str(script), "demo-grasps@0.1.0", "--store", str(tiny_store), "--graphs", "demo-dynamics@0.1.0"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--graphs demo-dynamics@0.1.0 is a dynamics dataset; expected a directions dataset" in bad.stderr


def test_leaf_grasps_compares_grippers_on_the_same_leaves(tiny_store, tmp_path):
    """scripts/leaf_grasps.py grasps every visible leaf once per gripper, writes one CSV row for each,
    pairs the grippers on the same leaves, and refuses an unknown gripper or setting and a wrong dataset kind;
    a variant's changed settings take effect (a grip of 1e-4 N holds nothing)."""
    import csv
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "leaf_grasps.py"
    base = [sys.executable, str(script), "demo", "--store", str(tiny_store), "--clutters", "demo-clutters@0.1.0",
            "--directions", "demo-directions@0.1.0", "--piles", "1"]
    out = tmp_path / "leaves.csv"
    r = subprocess.run([*base, "--grippers", "3,5", "--csv", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-1500:]
    rows = list(csv.DictReader(out.open()))
    by = {g: [(x["pile"], x["object"]) for x in rows if x["gripper"] == g] for g in ("3", "5")}
    assert by["3"] and by["3"] == by["5"]  # the same leaves, once per gripper
    assert all(x["held"] in ("True", "False") and (x["safe"] == "False" or x["held"] == "True") for x in rows)
    assert "| 3 | " in r.stdout and "| gripper − 3 |" in r.stdout
    weak = subprocess.run([*base, "--grippers", "5,5+grip_force=1e-4+retrieve.steps=60"], capture_output=True, text=True)
    assert weak.returncode == 0, weak.stderr[-1500:]
    assert "| 5+grip_force=1e-4+retrieve.steps=60 | " in weak.stdout
    table = weak.stdout.split("| gripper − 5 |")[0]  # the first table: gripper, leaves, clear, held, safe
    held = {line.split(" | ")[0][2:]: line.split(" | ")[3] for line in table.splitlines() if line.startswith("| 5")}
    assert held["5+grip_force=1e-4+retrieve.steps=60"].startswith("0.000") and not held["5"].startswith("0.000"), weak.stdout
    bad = subprocess.run([*base, "--grippers", "3,9"], capture_output=True, text=True)
    assert bad.returncode == 2 and "'9': expected a gripper version out of [1, 2, 3, 4, 5, 6" in bad.stderr
    bad = subprocess.run([*base, "--grippers", "5,5+grip_farce=40"], capture_output=True, text=True)
    assert bad.returncode == 2 and "GraspConfig has no setting 'grip_farce'" in bad.stderr
    bad = subprocess.run([*base, "--grippers", "5,5+grip_force=forty"], capture_output=True, text=True)
    assert bad.returncode == 2 and "'forty' for grip_force is not a number, tuple or None" in bad.stderr
    bad = subprocess.run([sys.executable, str(script), "demo", "--store", str(tiny_store), "--clutters", "demo-dynamics@0.1.0",
                          "--directions", "demo-directions@0.1.0"], capture_output=True, text=True)
    assert bad.returncode == 2 and "is a dynamics dataset; expected a clutters dataset" in bad.stderr
