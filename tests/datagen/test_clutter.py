import numpy as np
import pytest

from clutterbench.datagen.clutter import ClutterSpec, generate_clutter, get_scenario
from clutterbench.datagen.observe import adjacency, farthest_point_sample, observe_raycast
from clutterbench.datagen.sim import Sim, pose_change


def test_same_seed_same_pile_and_pile_is_at_rest():
    a = generate_clutter("demo", 11)
    b = generate_clutter("demo", 11)
    assert np.array_equal(a.poses, b.poses)
    assert {o.category for o in a.objects} <= set(get_scenario("demo").categories)
    sim = Sim.from_poses(a.geometries(), a.poses)
    sim.step(120)
    dt, _ = pose_change(a.poses, sim.poses())
    assert dt.max() < 0.005, "a scene rebuilt from the recorded poses must stay (nearly) still"
    assert not np.array_equal(a.poses, generate_clutter("demo", 12).poses)


def test_spec_json_round_trip():
    a = generate_clutter("demo", 5)
    b = ClutterSpec.from_json(a.to_json())
    assert np.array_equal(a.poses, b.poses) and a.objects == b.objects


def test_unknown_scenario():
    with pytest.raises(ValueError, match="unknown scenario 'kitchenette'"):
        generate_clutter("kitchenette", 0)


def test_observation_labels_and_fixed_count():
    c = generate_clutter("demo", 2)
    g = c.geometries()
    obs = observe_raycast(g, c.poses, num_points=2048, seed=1)
    assert obs.points.shape == (2048, 3) and obs.labels.shape == (2048,)
    assert set(obs.visible()) <= set(range(len(g)))
    again = observe_raycast(g, c.poses, num_points=2048, seed=1)
    assert np.array_equal(obs.points, again.points) and np.array_equal(obs.labels, again.labels)
    # every labelled point lies on (within ray-cast precision of) its object's posed mesh
    from clutterbench.datagen.observe import posed_scene_mesh

    present = np.ones(len(g), bool)
    for k in obs.visible()[:2]:
        mesh, _ = posed_scene_mesh([g[k]], c.poses[[k]], present[[k]])
        _, dist, _ = mesh.nearest.on_surface(obs.object_points(k)[:50])
        assert dist.max() < 1e-4
    # removed objects get no points
    present[obs.visible()[0]] = False
    obs2 = observe_raycast(g, c.poses, present, num_points=2048, seed=1)
    assert obs.visible()[0] not in obs2.visible()
    adj = adjacency(obs, len(g))
    assert np.array_equal(adj, adj.T) and not adj.diagonal().any()


def test_farthest_point_sample_spreads_and_tiles():
    pts = np.array([[0, 0, 0], [0.001, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    s = farthest_point_sample(pts, 3)
    assert {tuple(p) for p in s} == {(0, 0, 0), (1, 0, 0), (0, 1, 0)}
    assert farthest_point_sample(pts[:2], 5).shape == (5, 3)


def test_hand_written_spec_validates_and_settles(tmp_path):
    import json
    from pathlib import Path

    from clutterbench.datagen.clutter import settle_spec, spec_from_user_json

    raw = json.loads((Path(__file__).parents[2] / "examples" / "three-box-stack.json").read_text())
    spec = spec_from_user_json(raw, "example")
    settled = settle_spec(spec)
    dt, _ = pose_change(spec.poses, settled.poses)
    assert dt.max() < 0.01
    assert np.array_equal(ClutterSpec.from_json(settled.to_json()).poses, settled.poses)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["poses"].pop(), "one pose per object"),
    (lambda d: d["objects"][0].update(category="spoon"), "unknown object category 'spoon'"),
    (lambda d: d["objects"][2]["params"].pop("height"), "object 2 (bowl): missing parameter 'height'"),
    (lambda d: d["objects"][0]["params"].update(size="0.1"),
     "object 0 (box): parameter 'size' must be a list of three positive numbers (x, y, z in metres), got '0.1'"),
    (lambda d: d["objects"][0]["params"].update(size=[0.1, 0.0, 0.04]), "parameter 'size' must be a list of three positive"),
    (lambda d: d["objects"][0]["params"].update(axis=1), "object 0 (box): unknown parameter 'axis'; a box takes size, density, friction"),
    (lambda d: d["objects"][2]["params"].update(thickness=0), "object 2 (bowl): parameter 'thickness' must be a positive number, got 0"),
    (lambda d: d["objects"][2]["params"].update(base_ratio=1.5), "parameter 'base_ratio' must be a fraction in (0, 1], got 1.5"),
    (lambda d: d["objects"][1]["params"].update(density=-3), "parameter 'density' must be a positive number in kg/m^3, got -3"),
    (lambda d: d["objects"][1]["params"].update(friction="high"), "parameter 'friction' must be a number >= 0, got 'high'"),
    (lambda d: d["poses"].__setitem__(0, [0, 0, -0.005]), "pose 0 at [0.0, 0.0, -0.005] is not above the table (|x| <= 0.4, |y| <= 0.4, z >= 0 m"),
    (lambda d: d["poses"].__setitem__(1, [0, 0, 0.06, 2, 0, 0, 0]), "quaternion of norm 2.000"),
    (lambda d: d["poses"].__setitem__(0, [0.9, 0, 0.02]), "pose 0 at [0.9, 0.0, 0.02] is not above the table"),
])
def test_hand_written_spec_errors_name_the_field(edit, message):
    import json
    from pathlib import Path

    from clutterbench.datagen.clutter import spec_from_user_json

    raw = json.loads((Path(__file__).parents[2] / "examples" / "three-box-stack.json").read_text())
    edit(raw)
    import re

    with pytest.raises(ValueError, match=re.escape(message)):
        spec_from_user_json(raw, "mine.json")


def test_density_and_friction_override_any_category():
    from clutterbench.datagen.objects import CATEGORIES, ObjectSpec, build_geometry

    plain = build_geometry(ObjectSpec("box", {"size": [0.1, 0.1, 0.1]}))
    heavy = build_geometry(ObjectSpec("box", {"size": [0.1, 0.1, 0.1], "density": 2000.0, "friction": 0.2}))
    assert plain.density == CATEGORIES["box"].density and np.isclose(heavy.mass, plain.mass * 2000.0 / plain.density)
    assert heavy.friction == 0.2 and plain.friction == CATEGORIES["box"].friction


def test_scene_refuses_a_pose_that_settling_moves_far_unless_allowed(tmp_path, capsys):
    import json

    from clutterbench.cli import main

    box = {"category": "box", "params": {"size": [0.1, 0.1, 0.12]}}
    for name, poses, words in (("sunk", [[0, 0, 0.005]], "object 0 (box) 5.5 cm"),
                               ("floating", [[0, 0, 0.31]], "object 0 (box) 25.0 cm"),
                               ("overlapping", [[0, 0, 0.06], [0.03, 0, 0.06]], "more than 1 cm / 10 deg")):
        p = tmp_path / f"{name}.json"
        p.write_text(json.dumps({"objects": [box] * len(poses), "poses": poses}))
        out = tmp_path / f"{name}-settled.json"
        assert main(["scene", str(p), "--out", str(out)]) == 2, name
        err = capsys.readouterr().err
        assert words in err and "pass --allow-move" in err and err.count("\n") == 1, err
        assert not out.exists()
        assert main(["scene", str(p), "--out", str(out), "--allow-move"]) == 0 and out.is_file()
