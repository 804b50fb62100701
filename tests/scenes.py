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


def quat_y(angle):
    return [np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0]


def plate_in_bowl():
    """0: bowl on the table; 1: a small plate resting inside it."""
    bowl = ObjectSpec("bowl", {"radius": 0.08, "height": 0.05, "thickness": 0.006, "base_ratio": 0.5})
    plate = ObjectSpec("plate", {"radius": 0.045, "height": 0.012, "thickness": 0.004, "base_ratio": 0.6})
    return [bowl, plate], np.array([[0, 0, 0.025, 1, 0, 0, 0], [0, 0, 0.03, 1, 0, 0, 0]], float)


def book_leaning_on_box(lean=np.deg2rad(20.0)):
    """0: a tall box; 1: a book standing on its bottom edge, its top leaning on the box's +x face."""
    t, w, h = 0.03, 0.14, 0.18
    b = np.array([0.04 + h * np.sin(lean), 0.0, 0.001])  # the book's lowest edge on the table
    centre = b + (t / 2) * np.array([np.cos(lean), 0, np.sin(lean)]) + (h / 2) * np.array([-np.sin(lean), 0, np.cos(lean)])
    objs = [ObjectSpec("box", {"size": [0.08, 0.12, 0.18]}), ObjectSpec("book", {"size": [t, w, h]})]
    return objs, np.array([[0, 0, 0.09, 1, 0, 0, 0], [*centre, *quat_y(-lean)]], float)


def board_bridging_two_boxes():
    """0, 1: two boxes 14 cm apart; 2: a board lying across both."""
    objs = [ObjectSpec("box", {"size": [0.06, 0.06, 0.05]}), ObjectSpec("box", {"size": [0.06, 0.06, 0.05]}),
            ObjectSpec("tray", {"size": [0.22, 0.10, 0.012]})]
    return objs, np.array([[-0.07, 0, 0.025, 1, 0, 0, 0], [0.07, 0, 0.025, 1, 0, 0, 0], [0, 0, 0.0565, 1, 0, 0, 0]], float)


def side_by_side():
    """0, 1: two boxes whose faces touch; neither supports the other."""
    objs = [ObjectSpec("box", {"size": [0.06, 0.06, 0.06]}), ObjectSpec("box", {"size": [0.06, 0.06, 0.06]})]
    return objs, np.array([[0, 0, 0.03, 1, 0, 0, 0], [0.06, 0, 0.03, 1, 0, 0, 0]], float)


def book_leaning_on_wide_box(lean=np.deg2rad(15.0)):
    """0: a box 40 cm wide; 1: a book leaning on its +x face. Pulled 20 cm along the tilted +y
    direction, the box still holds the book up; taken away, the book falls."""
    t, w, h = 0.03, 0.14, 0.18
    box_size = (0.08, 0.40, 0.18)
    b = np.array([box_size[0] / 2 + h * np.sin(lean), 0.0, 0.001])
    centre = b + (t / 2) * np.array([np.cos(lean), 0, np.sin(lean)]) + (h / 2) * np.array([-np.sin(lean), 0, np.cos(lean)])
    objs = [ObjectSpec("box", {"size": list(box_size)}), ObjectSpec("book", {"size": [t, w, h]})]
    return objs, np.array([[0, 0, box_size[2] / 2, 1, 0, 0, 0], [*centre, *quat_y(-lean)]], float)


def book_tent(lean=np.deg2rad(20.0)):
    """0, 1: two books leaning on each other like a tent: each holds the other up (mutual support)."""
    t, w, h = 0.03, 0.14, 0.18
    objs, poses = [], []
    for sgn in (+1, -1):
        c = np.array([sgn * (h / 2 * np.sin(lean) + t / 2 * np.cos(lean)), 0, h / 2 * np.cos(lean) + t / 2 * np.sin(lean)])
        objs.append(ObjectSpec("book", {"size": [t, w, h]}))
        poses.append([*c, *quat_y(-sgn * lean)])
    return objs, np.array(poses, float)
