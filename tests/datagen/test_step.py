"""The one retrieval step: probes measure what an episode step does (pull until clear, hold, take
away, settle), and the best direction moves the fewest objects first."""

import numpy as np
import pytest

from clutterbench.datagen.episode import Action, RetrievalEnv
from clutterbench.common.directions import hemisphere_directions
from clutterbench.datagen.probe import best_index, direction_score, probe, sweep
from clutterbench.datagen.sim import RULE1_PULL, PullConfig, Sim, MovementThresholds
from clutterbench.datagen.step import pull_config, retrieve

from scenes import book_leaning_on_wide_box, settled_spec

TH = MovementThresholds()
TILTED_Y = hemisphere_directions(9)[2]  # 45 deg up, towards +y: along the box's long face


@pytest.fixture(scope="module")
def book():
    return settled_spec(*book_leaning_on_wide_box())


def test_removal_not_the_pull_topples_the_book(book):
    geoms = book.geometries()
    held = probe(geoms, book.poses, 0, TILTED_Y, pull=RULE1_PULL)  # rule 1: measured while the box is still held
    assert not TH.moved(held.translation, held.rotation)[1], "after a 20 cm pull the box still holds the book up"
    r = probe(geoms, book.poses, 0, TILTED_Y)
    assert TH.moved(r.translation, r.rotation)[1], "taken away, the box leaves the book to fall"
    assert r.distance > 0.2, "the pull goes on while the book still touches the box"
    # the episode's step says the same: it is the same rollout, bit for bit
    env = RetrievalEnv(book, target=1)
    live = env.probe(0, TILTED_Y)
    step = env.step(Action(0, TILTED_Y))
    assert step.moved == [1] and step.translation[1] == live.translation[1] and step.rotation[1] == live.rotation[1]


def test_the_labels_are_the_first_step_of_the_episode_bit_for_bit(book):
    """An episode starts at the recorded poses the labels were probed from (no settle first), so
    every label of the sweep is exactly what the episode's first step does."""
    dirs = hemisphere_directions(9)
    sw = sweep(book.geometries(), book.poses, dirs)
    for i in range(len(book.objects)):
        for k, d in enumerate(dirs):
            env = RetrievalEnv(book, target=1)
            assert np.array_equal(env.poses(), book.poses), "the episode starts at the recorded poses"
            step = env.step(Action(i, d))
            others = np.arange(len(book.objects)) != i
            assert np.array_equal(np.asarray(step.translation, float)[others], sw.translation[i, k][others]), (i, k)
            assert np.array_equal(np.asarray(step.rotation, float)[others], sw.rotation[i, k][others]), (i, k)
            assert step.moved == np.flatnonzero(sw.moved[i, k]).tolist(), (i, k)


def test_ground_truth_has_the_edge_the_episode_shows(book):
    sw = sweep(book.geometries(), book.poses, hemisphere_directions(9))
    assert sw.moved[0, 2, 1], "retrieving the box along the tilted +y direction moves the book"
    assert sw.support_graph()[0, 1]
    assert not sw.support_graph()[1, 0], "the book can go without moving the box"


def test_pull_stops_once_clear():
    from scenes import stack_of_boxes

    spec = settled_spec(*stack_of_boxes())
    sim = Sim.from_poses(spec.geometries(), spec.poses)
    r = retrieve(sim, 3, np.array([0.0, 0.0, 1.0]))  # the lone box touches nobody
    assert r.distance == pytest.approx(0.2)
    assert not sim.present[3] and np.isnan(r.after[3]).all()
    sim = Sim.from_poses(spec.geometries(), spec.poses)
    r = retrieve(sim, 1, np.array([0.0, 0.0, 1.0]))  # the top box rides on the middle one the whole way
    assert r.distance == pytest.approx(PullConfig().max_distance)


def test_best_direction_moves_fewest_objects_first():
    # direction 0 moves objects 1 and 2 by 12 mm each; direction 1 moves object 1 by 46 mm
    tr = np.array([[0.0, 0.012, 0.012], [0.0, 0.046, 0.0]])
    ro = np.zeros_like(tr)
    assert direction_score(tr[0], TH) > direction_score(tr[1], TH), "the score alone prefers two small moves"
    assert best_index(tr, ro, TH, rule=1) == 0
    assert best_index(tr, ro, TH) == 1, "rule 2: one object moved beats two"
    # ties in the count go to the least disturbance, exact ties to the first direction ("up")
    tr2 = np.array([[0.0, 0.02, 0.0], [0.0, 0.015, 0.0], [0.0, 0.015, 0.0]])
    assert best_index(tr2, np.zeros_like(tr2), TH) == 1
    batch = np.stack([tr, tr2[:2]])
    assert best_index(batch, np.zeros_like(batch), TH).tolist() == [1, 1]


def test_label_rules_and_pull_validation():
    assert pull_config(1) == RULE1_PULL and RULE1_PULL.measured_held
    assert set(RULE1_PULL.to_json()) == {"distance", "steps", "hold"}, "rule 1 manifests keep the fields they had"
    assert not pull_config(2).measured_held and "settle" in pull_config(2).to_json()
    with pytest.raises(ValueError, match="unknown label rule 3"):
        pull_config(3)
    with pytest.raises(ValueError, match="max_distance 0.1 m must be at least distance 0.2 m"):
        PullConfig(max_distance=0.1).validate()
    from clutterbench.datagen.episode import EpisodeConfig

    with pytest.raises(ValueError, match="takes the retrieved object away"):
        RetrievalEnv(settled_spec(*book_leaning_on_wide_box()), 1, EpisodeConfig(pull=RULE1_PULL))
