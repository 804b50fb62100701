"""Labels must say what physics says on scenes whose answer is known."""

import numpy as np

from clutterbench.common.directions import hemisphere_directions
from clutterbench.datagen.probe import sweep

from scenes import board_bridging_two_boxes, book_leaning_on_box, plate_in_bowl, settled_spec, side_by_side

DIRS = hemisphere_directions(9)


def support(scene):
    spec = settled_spec(*scene())
    return spec, sweep(spec.geometries(), spec.poses, DIRS).support_graph()


def test_plate_in_bowl():
    spec, g = support(plate_in_bowl)
    assert spec.poses[1, 2] < 0.03, "the plate rests inside the bowl, not on a filled hull"
    assert g[0, 1], "the bowl supports the plate"
    assert not g[1, 0], "taking the plate out leaves the bowl"


def test_book_leaning_on_box():
    spec, g = support(book_leaning_on_box)
    tilt = 2 * np.arccos(min(1.0, abs(spec.poses[1, 3])))
    assert np.deg2rad(5) < tilt < np.deg2rad(40), f"the book should still lean after settling (tilt {np.rad2deg(tilt):.1f} deg)"
    assert g[0, 1], "the box holds the leaning book up"
    assert not g[1, 0], "the book can be taken away without moving the box"


def test_board_bridging_two_boxes():
    spec, g = support(board_bridging_two_boxes)
    assert g[0, 2] and g[1, 2], "each box supports the board"
    assert not g[2, 0] and not g[2, 1], "the board supports neither box"
    assert not g[0, 1] and not g[1, 0]


def test_side_by_side_touching_objects_do_not_support_each_other():
    spec, g = support(side_by_side)
    assert not g.any()
