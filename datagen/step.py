"""The one retrieval step: pull, hold, take away, settle, measure.

Probes (training labels, the ground-truth support graph, certificates, the oracle and the
evaluator's checks) and the evaluator's live episode steps all run this function, so a label says
what an episode does (DESIGN.md §6). The measurement is a per-object path length over two
segments, before -> held (after the pull and hold, the object still held) and held -> after (the
object taken away and the scene settled), with positions read as if the table top went on past its
edges (centres clamped to z >= 0): an object knocked off the table counts its slide and its drop to
the table's level, not its free fall (there is no floor).

Label rule 1 (datasets before 1.0.0, ``PullConfig.settle == 0``) measured while the object was
still held and did not take it away; it is kept so those datasets regenerate byte for byte.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Generator

import numpy as np

from .sim import PHYSX_DEFAULTS, RULE1_PULL, PhysicsConfig, PullConfig, Sim, pose_change

LABEL_RULES = {
    1: "measured while the pulled object is still held; best direction = highest score",
    2: "pull until clear of the neighbours, hold, take away, settle, measure; best direction = fewest objects "
       "moved, then the least displacement",
}
LABEL_RULE = 2  # what new datasets use


def pull_config(rule: int, physics: PhysicsConfig = PHYSX_DEFAULTS) -> PullConfig:
    """The retrieval of a label rule (:data:`LABEL_RULES`) in a scene of ``physics``."""
    if rule not in LABEL_RULES:
        raise ValueError(f"unknown label rule {rule!r}; expected one of {', '.join(map(str, LABEL_RULES))}")
    if rule == 1:
        if not physics.is_default:
            raise ValueError(f"label rule 1 (datasets before 1.0.0) ran PhysX's default physics only "
                             f"(contact offset {PHYSX_DEFAULTS.contact_offset} m, {PHYSX_DEFAULTS.solver_iterations} "
                             f"solver iterations), got {physics}")
        return RULE1_PULL
    return PullConfig(physics=physics)


@dataclasses.dataclass
class Retrieval:
    """Poses (n,7) of one retrieval step: ``before``, ``held`` (after the pull and the hold, the
    object still held) and ``after`` (taken away and settled; NaN rows for objects not present);
    ``distance``: m the object was pulled."""

    before: np.ndarray
    held: np.ndarray
    after: np.ndarray
    distance: float

    def change(self, measured_held: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(n,) translation path length (m) and rotation (rad) of every object over the step;
        ``measured_held``: label rule 1 (before -> held only, no table-level clamp)."""
        if measured_held:
            return pose_change(self.before, self.held)
        dt1, dr1 = pose_change(*_on_table_level(self.before, self.held))
        dt2, dr2 = pose_change(*_on_table_level(self.held, self.after))
        return dt1 + dt2, dr1 + dr2


def retrieve(sim: Sim, k: int, direction: np.ndarray, pull: PullConfig = PullConfig()) -> Retrieval:
    """Object k pulled kinematically along ``direction`` (until clear), held, taken away, settled."""
    return sim.run(retrieve_program(sim, k, direction, pull))


def retrieve_program(sim: Sim, k: int, direction: np.ndarray, pull: PullConfig = PullConfig()) -> Generator[None, None, Retrieval]:
    """:func:`retrieve` as a step program (it yields once per physics step; see :meth:`Sim.run`)."""
    before = sim.poses()
    distance = yield from sim.pull_program(k, direction, pull)
    if pull.measured_held:
        held = sim.poses()
        return Retrieval(before, held, held, distance)
    after = yield from settle_program(sim, before, k, True, pull)
    return dataclasses.replace(after, distance=distance)


def settle_after(sim: Sim, before: np.ndarray, k: int, taken: bool, pull: PullConfig = PullConfig()) -> Retrieval:
    """The end of every step (after a kinematic pull, or the gripper's motion): object k taken away
    when ``taken``, then the scene settles."""
    return sim.run(settle_program(sim, before, k, taken, pull))


def settle_program(sim: Sim, before: np.ndarray, k: int, taken: bool, pull: PullConfig) -> Generator[None, None, Retrieval]:
    held = sim.poses()
    if taken:
        sim.remove(k)
    for _ in range(pull.settle):
        yield
    return Retrieval(before, held, sim.poses(), 0.0)


def _on_table_level(*poses: np.ndarray) -> list[np.ndarray]:
    out = [p.copy() for p in poses]
    for p in out:
        p[:, 2] = np.where(np.isfinite(p[:, 2]), np.maximum(p[:, 2], 0.0), p[:, 2])
    return out
