"""Probe jobs stepped in lockstep: the batched code path of the GPU design (DESIGN.md §2, "A GPU path").

Each job (object i pulled along direction d) runs in its own fresh copy of the clutter, a
*sub-scene*, through the same step program as a single probe
(:func:`clutterbench.datagen.step.retrieve_program`: pull until clear, hold, take away, settle).
The driver advances every unfinished job by one physics step per tick, so jobs of different
lengths (a pull extended while a neighbour still touches) finish at their own tick and the others
go on. On the CPU every sub-scene is a SAPIEN scene of its own and the batch returns exactly the
bytes of :func:`clutterbench.datagen.probe.probe`, job by job (tests/datagen/test_batch.py). A GPU
backend steps all sub-scenes of one ``PhysxGpuSystem`` in one call at each tick instead; the
programs, and so the schedule of targets and removals, stay the same. That backend is designed,
not built: no GPU was lent while it was written (DESIGN.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .objects import ObjectGeometry
from .probe import ProbeResult, probe_result
from .sim import PullConfig, Sim
from .step import retrieve_program


def probe_batch(geoms: list[ObjectGeometry], poses: np.ndarray, jobs: Sequence[tuple[int, np.ndarray]],
                present: np.ndarray | None = None, pull: PullConfig = PullConfig()) -> list[ProbeResult]:
    """The probes of ``jobs`` ((object, direction) pairs) on one clutter, stepped in lockstep, one
    sub-scene each; the results in job order."""
    scenes = [Sim.from_poses(geoms, poses, present, pull.physics) for _ in jobs]
    programs = [retrieve_program(sim, int(i), np.asarray(d, np.float64), pull) for sim, (i, d) in zip(scenes, jobs)]
    results: list = [None] * len(jobs)
    active = list(range(len(jobs)))
    while active:
        stepping = []
        for j in active:  # each job sets its targets (or takes its object away) for this tick
            try:
                next(programs[j])
                stepping.append(j)
            except StopIteration as done:
                results[j] = probe_result(done.value, int(jobs[j][0]), present, pull)
        for j in stepping:  # the tick: one physics step of every unfinished sub-scene
            scenes[j].step_awake()
        active = stepping
    return results
