"""The batched code path (datagen/batch.py): jobs stepped in lockstep give the single probes' bytes."""

import numpy as np

from clutterbench.common.directions import hemisphere_directions
from clutterbench.datagen.batch import probe_batch
from clutterbench.datagen.probe import probe
from clutterbench.datagen.sim import RULE1_PULL, PhysicsConfig, PullConfig

from scenes import book_leaning_on_box, settled_spec, stack_of_boxes


def _same(a, b):
    return a.translation.tobytes() == b.translation.tobytes() and a.rotation.tobytes() == b.rotation.tobytes() \
        and a.distance == b.distance


def test_lockstep_jobs_of_different_lengths_give_each_single_probe_bit_for_bit():
    spec = settled_spec(*stack_of_boxes())
    geoms = spec.geometries()
    dirs = hemisphere_directions(5)
    jobs = [(i, d) for i in range(len(geoms)) for d in dirs]
    present = np.ones(len(geoms), bool)
    present[3] = False  # an episode's later state: one object already gone
    for pull in (PullConfig(), PullConfig(physics=PhysicsConfig(contact_offset=0.006)), RULE1_PULL):
        live = [(i, d) for i, d in jobs if present[i]]
        batch = probe_batch(geoms, spec.poses, live, present, pull)
        single = [probe(geoms, spec.poses, i, d, present, pull) for i, d in live]
        assert all(_same(a, b) for a, b in zip(batch, single)), pull
    # the jobs really are of different lengths: some pulls are extended while a neighbour still touches
    distances = {r.distance for r in probe_batch(geoms, spec.poses, jobs)}
    assert len(distances) > 1 and min(distances) == PullConfig().distance


def test_lockstep_keeps_the_removal_that_topples_a_neighbour():
    spec = settled_spec(*book_leaning_on_box())
    geoms = spec.geometries()
    jobs = [(0, d) for d in hemisphere_directions(5)]
    batch = probe_batch(geoms, spec.poses, jobs)
    assert all(_same(a, probe(geoms, spec.poses, i, d)) for a, (i, d) in zip(batch, jobs))
    assert max(r.translation[1] for r in batch) > 0.01  # the book falls when its box goes
