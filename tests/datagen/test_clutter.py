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
    (lambda d: d["objects"][2]["params"].pop("height"), "object 2 (bowl) is missing parameter 'height'"),
    (lambda d: d["poses"].__setitem__(1, [0, 0, 0.06, 2, 0, 0, 0]), "quaternion of norm 2.000"),
    (lambda d: d["poses"].__setitem__(0, [0.9, 0, 0.02]), "pose 0 at [0.9, 0.0, 0.02] is not above the table"),
])
def test_hand_written_spec_errors_name_the_field(edit, message):
    import json
    from pathlib import Path

    from clutterbench.datagen.clutter import spec_from_user_json

    raw = json.loads((Path(__file__).parents[2] / "examples" / "three-box-stack.json").read_text())
    edit(raw)
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(").replace(")", r"\)")):
        spec_from_user_json(raw, "mine.json")
