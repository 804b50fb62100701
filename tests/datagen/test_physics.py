"""Physics with known answers: stacks move with their support, lone objects stay, bowls are hollow."""

import numpy as np

from clutterbench.datagen.objects import ObjectSpec, build_geometry
from clutterbench.common.directions import hemisphere_directions
from clutterbench.datagen.probe import probe, sweep
from clutterbench.datagen.sim import MovementThresholds

from scenes import box, settled_spec, stack_of_boxes

TH = MovementThresholds()
UP = np.array([0.0, 0.0, 1.0])
SIDE = np.array([1.0, 0.0, 0.0])


def test_box_on_box_moves_when_lower_pulled_lone_box_does_not():
    spec = settled_spec(*stack_of_boxes())
    geoms = spec.geometries()
    for d in (UP, SIDE):
        r = probe(geoms, spec.poses, 1, d)  # pull the middle box
        moved = TH.moved(r.translation, r.rotation)
        assert moved[2], f"top box should move when the middle one is pulled along {d}"
        assert not moved[3], "the lone box must stay put"
        assert not moved[0], "the bottom box under the pulled one must stay put"
    r = probe(geoms, spec.poses, 3, UP)  # pulling the lone box disturbs nobody
    assert not TH.moved(r.translation, r.rotation).any()


def test_support_graph_of_stack():
    spec = settled_spec(*stack_of_boxes())
    sw = sweep(spec.geometries(), spec.poses, hemisphere_directions(3))
    g = sw.support_graph()
    assert g[0, 1] and g[1, 2], "bottom supports middle, middle supports top"
    assert not g[2].any(), "the top box supports nothing"
    assert not g[3].any() and not g[:, 3].any(), "the lone box is unrelated"


def test_bowl_is_hollow():
    """A small box dropped into a bowl comes to rest inside it, below the rim (a filled hull would hold it on top)."""
    bowl = ObjectSpec("bowl", {"radius": 0.08, "height": 0.05, "thickness": 0.006, "base_ratio": 0.5})
    geom = build_geometry(bowl)
    assert len(geom.parts) > 10  # analytic convex decomposition
    small, _ = box(0, 0, 0, (0.03, 0.03, 0.02))
    spec = settled_spec([bowl, small], np.array([[0, 0, 0.025, 1, 0, 0, 0], [0, 0, 0.08, 1, 0, 0, 0]], float))
    assert spec.poses[1, 2] < 0.03, f"box rests at z={spec.poses[1, 2]:.3f} m, above the bottom of the bowl"
    # lifting the bowl carries the box inside it
    r = probe(spec.geometries(), spec.poses, 0, UP)
    assert r.translation[1] > 0.1


def test_mass_from_density_and_volume():
    g = build_geometry(ObjectSpec("box", {"size": [0.1, 0.1, 0.1]}))
    assert abs(g.volume - 1e-3) < 1e-9
    assert abs(g.mass - g.density * 1e-3) < 1e-9


def test_probe_is_deterministic_in_fresh_scenes():
    spec = settled_spec(*stack_of_boxes())
    geoms = spec.geometries()
    a = probe(geoms, spec.poses, 0, SIDE)
    b = probe(geoms, spec.poses, 0, SIDE)
    assert np.array_equal(a.translation, b.translation) and np.array_equal(a.rotation, b.rotation)


def test_contacts_are_the_touching_pairs():
    from clutterbench.datagen.sim import Sim

    spec = settled_spec(*stack_of_boxes())
    sim = Sim.from_poses(spec.geometries(), spec.poses)
    sim.step(1)
    c = sim.contacts()
    assert c[0, 1] and c[1, 2] and c[1, 0]
    assert not c[0, 2] and not c[3].any()
