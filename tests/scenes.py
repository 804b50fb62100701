"""Hand-built scenes with known physics, for tests."""

from __future__ import annotations

import numpy as np

from clutterbench.datagen.objects import ObjectSpec, build_geometry


def box(x, y, z, size, yaw=0.0):
    """(spec, pose) of a box whose centre is at (x, y, z)."""
    q = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    return ObjectSpec("box", {"size": list(size)}), np.array([x, y, z, *q])


def stack_of_boxes():
    """Three boxes stacked bottom (0) -> middle (1) -> top (2), and a lone box (3) far away."""
    items = [box(0.0, 0.0, 0.02, (0.10, 0.10, 0.04)), box(0.0, 0.0, 0.06, (0.08, 0.08, 0.04)),
             box(0.0, 0.0, 0.10, (0.06, 0.06, 0.04)), box(0.2, 0.15, 0.02, (0.06, 0.06, 0.04))]
    return [s for s, _ in items], np.stack([p for _, p in items])


def settled_spec(objects, poses, seed=0):
    """A ClutterSpec whose poses have come to rest in a fresh scene (as the generator records them)."""
    from clutterbench.datagen.clutter import ClutterSpec
    from clutterbench.datagen.sim import Sim

    geoms = [build_geometry(o) for o in objects]
    sim = Sim.from_poses(geoms, poses)
    sim.settle(max_steps=600)
    return ClutterSpec(scenario="handmade", seed=seed, objects=list(objects), poses=sim.poses())
