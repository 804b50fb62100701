"""The floating gripper grasps and lifts with real contacts, and its disturbances are real."""

import numpy as np

from clutterbench.datagen.grasp_candidates import grasp_frame, sample_grasps
from clutterbench.datagen.gripper import grasp_rollout

from scenes import box, settled_spec, stack_of_boxes

DOWN = np.array([0.0, 0.0, -1.0])


def top_point(spec, k):
    half_height = spec.objects[k].params["size"][2] / 2
    return spec.poses[k, :3] + [0.0, 0.0, half_height]


def test_grasp_lifts_the_top_box_and_leaves_the_rest():
    """The planner's candidate (gripper 3: the pads stop above the rim of the wider box below, which
    the observation shows between them) lifts the top box alone; the same grasp with the pads at
    their full depth pinches that rim and brings the middle box up too."""
    import dataclasses

    from clutterbench.datagen.grasp_candidates import pile_grasps
    from clutterbench.datagen.gripper import GRASPS
    from clutterbench.datagen.observe import observe

    spec = settled_spec(*stack_of_boxes())
    geoms = spec.geometries()
    obs = observe("raycast", geoms, spec.poses, num_points=4096, seed=0)
    (c, hits), = pile_grasps(obs.points, obs.labels, 2, 1, GRASPS[3])
    assert hits == 0 and c.point[2] > top_point(spec, 2)[2]  # moved back from the top face
    r = grasp_rollout(geoms, spec.poses, 2, c.point, c.rotation, opening=c.opening)
    assert r.success and r.lifted > 0.15 and not r.moved.any(), r.reason
    (deep, _), = pile_grasps(obs.points, obs.labels, 2, 1, dataclasses.replace(GRASPS[3], fit_depth=False))
    r = grasp_rollout(geoms, spec.poses, 2, deep.point, deep.rotation, opening=deep.opening)
    assert r.moved[1], "the full-depth pads should pinch the middle box's rim"


def test_grasping_a_covered_box_fails_and_disturbs_the_one_on_top():
    spec = settled_spec(*stack_of_boxes())
    r = grasp_rollout(spec.geometries(), spec.poses, 1, top_point(spec, 1), grasp_frame(DOWN, 0.0))
    assert not r.success or r.moved[2], "fingers cannot reach the middle box's sides without touching the top box"


def test_lone_box_side_grasp_and_yaw():
    objs, poses = zip(*[box(0, 0, 0.025, (0.05, 0.05, 0.05))])
    spec = settled_spec(objs, np.stack(poses))
    g = spec.geometries()
    for yaw in (0.0, np.pi / 4, np.pi / 2):
        r = grasp_rollout(g, spec.poses, 0, top_point(spec, 0), grasp_frame(DOWN, yaw))
        assert r.success, f"top-down grasp with yaw {yaw:.2f} failed: {r.reason}"


def test_sampled_grasps_are_deterministic_and_on_the_object():
    pts = np.random.default_rng(0).uniform(-0.03, 0.03, size=(500, 3))
    a = sample_grasps(pts, 5, np.random.default_rng(1))
    b = sample_grasps(pts, 5, np.random.default_rng(1))
    assert all(np.array_equal(p, q) and np.array_equal(r, s) for (p, r), (q, s) in zip(a, b))
    for p, r in a:
        assert any(np.allclose(p, x) for x in pts)
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-9) and r[2, 2] < -0.7  # approach from above


def test_aligned_candidates_close_across_the_narrow_axis():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.1, -0.02, 0.0], [0.1, 0.02, 0.03], size=(800, 3))  # long along x, narrow along y
    grasps = sample_grasps(pts, 6, np.random.default_rng(3))
    for k, (_, r) in enumerate(grasps):
        if k % 2 == 0:
            opening = r[:, 1]
            assert abs(opening[1]) > 0.8, f"candidate {k} opens along {np.round(opening, 2)}, not across y"


def test_a_leaning_slab_is_grasped_along_its_face_normal_with_both_pads_at_one_height():
    """Gripper 3's pile candidates of a slab tilted 30 deg: first the grasp along the face's normal,
    centred on the object's points and closing along the face's level line (both pads at one
    height), where a top-down grasp would meet its two edges centimetres apart; without the rule
    (grippers 1 and 2) the top-down grasp comes first."""
    from clutterbench.datagen.grasp_candidates import pile_grasps
    from clutterbench.datagen.gripper import GRASPS

    rng = np.random.default_rng(0)
    t = np.radians(30.0)
    uv = rng.uniform([-0.11, -0.07], [0.11, 0.07], size=(600, 2))  # a 22 x 14 cm face, tilted about its short (y) side
    own = np.stack([uv[:, 0] * np.cos(t), uv[:, 1], 0.07 + uv[:, 0] * np.sin(t)], axis=1)
    labels = np.zeros(len(own), np.int32)
    (c3, hits), *_ = pile_grasps(own, labels, 0, 4, GRASPS[3])
    assert hits == 0 and c3.kind == "normal-level"
    assert abs(c3.rotation[2, 1]) < 1e-6  # the opening axis is level
    assert np.allclose(c3.rotation[:, 2], [np.sin(t), 0.0, -np.cos(t)], atol=0.05)  # along the face's inward normal
    assert np.allclose(c3.point[:2], own.mean(0)[:2], atol=0.01) and c3.width < 0.16
    import dataclasses

    (old, _), *_ = pile_grasps(own, labels, 0, 4, dataclasses.replace(GRASPS[3], normal_first=False))
    assert old.kind == "top"


def test_the_guarded_approach_stops_on_a_neighbour_under_a_finger():
    """Gripper 4's wrist stops where a finger lands on a low box beside the grasped one (the contact
    pushes the hand back) and the neighbour stays put; gripper 3 drives that finger on into it."""
    from clutterbench.datagen.grasp_candidates import frame_with_opening
    from clutterbench.datagen.gripper import GRASPS, execute_grasp
    from clutterbench.datagen.sim import Sim

    items = [box(0.0, 0.0, 0.02, (0.06, 0.06, 0.04)), box(0.0, 0.075, 0.01, (0.08, 0.06, 0.02))]
    spec = settled_spec([s for s, _ in items], np.stack([p for _, p in items]))
    rot = frame_with_opening(DOWN, np.array([0.0, 1.0, 0.0]))
    shift = {}
    for v in (3, 4):
        sim = Sim.from_poses(spec.geometries(), spec.poses, physics=GRASPS[v].retrieve.physics)
        before = sim.poses()
        out = execute_grasp(sim, 0, top_point(spec, 0), rot, np.array([0.0, 0.0, 1.0]), GRASPS[v], opening=0.1)
        assert out.success, (v, out.reason)
        shift[v] = float(np.linalg.norm(sim.poses()[1, :3] - before[1, :3]))
        assert ("guarded_at" in out.trace) == (v == 4)
    assert shift[4] < 5e-4 < 2e-3 < shift[3], shift


def test_a_finger_landing_on_the_object_moves_out_and_the_grasp_holds():
    """A grasp centred 3.5 cm off a 10 cm box (its far side hidden, the observed extent short): one
    finger lands on the box's top. Gripper 5 feels the box push back, moves that finger out and
    holds it; gripper 3 drives on and closes above it."""
    from clutterbench.datagen.grasp_candidates import frame_with_opening
    from clutterbench.datagen.gripper import GRASPS, execute_grasp
    from clutterbench.datagen.sim import Sim

    objs, poses = zip(*[box(0.0, 0.0, 0.03, (0.06, 0.10, 0.06))])
    spec = settled_spec(objs, np.stack(poses))
    rot = frame_with_opening(DOWN, np.array([0.0, 1.0, 0.0]))
    point = top_point(spec, 0) + [0.0, 0.035, 0.0]
    held = {}
    for v in (3, 5):
        sim = Sim.from_poses(spec.geometries(), spec.poses, physics=GRASPS[v].retrieve.physics)
        out = execute_grasp(sim, 0, point, rot, np.array([0.0, 0.0, 1.0]), GRASPS[v], opening=0.10)
        held[v] = out.success
        assert ("widened_at" in out.trace) == (v == 5), v
    assert held == {3: False, 5: True}, held


def test_fit_depth_keeps_the_pads_down_beside_a_neighbour_under_a_finger():
    """A neighbour's points under a finger (not between the pads): gripper 3's fit_depth lifts the
    hand over them, leaving the pads on the object's top; gripper 5's leaves the pads down (the
    cloud check is to find the neighbour) and drops a candidate its back-off would leave without grip."""
    import dataclasses

    from clutterbench.datagen.grasp_candidates import Candidate, fit_depth, frame_with_opening
    from clutterbench.datagen.gripper import GRASPS

    rot = frame_with_opening(DOWN, np.array([0.0, 1.0, 0.0]))
    c = Candidate("top", np.array([0.0, 0.0, 0.06]), rot, 0.09, 0.06)
    own = np.array([[0.0, y, z] for y in np.linspace(-0.03, 0.03, 7) for z in (0.02, 0.04, 0.06)])
    beside = np.array([[0.0, 0.05, 0.055]])  # under the +y finger (pad face at 4.5 cm), 5 mm below the top
    lifted = fit_depth(c, beside, GRASPS[3], own)
    assert lifted.point[2] > 0.09  # the tips end above the neighbour: the pads hold the top 5 mm at best
    assert np.array_equal(fit_depth(c, beside, GRASPS[5], own).point, c.point)
    between = np.array([[0.0, 0.035, 0.055]])  # between the pads, near the top: no grip left above it
    assert fit_depth(c, between, GRASPS[5], own) is None
    assert fit_depth(c, between, dataclasses.replace(GRASPS[5], min_grip=0.0), own) is not None


def test_gripper_6_asks_a_thin_object_for_half_its_width_of_grip():
    """A pen (1 cm across the pads) on a box, seen from above (its upper half): the pads stop above
    the box, leaving 6 mm of grip. Gripper 5 asks 1 cm and drops the candidate; gripper 6 asks at
    most half the pen's width (5 mm) and keeps it, with the pads above the box."""
    import dataclasses

    from clutterbench.datagen.grasp_candidates import Candidate, fit_depth, frame_with_opening
    from clutterbench.datagen.gripper import FINGER_HALF, GRASPS, grasp_pads

    rot = frame_with_opening(DOWN, np.array([0.0, 1.0, 0.0]))
    top = 0.11  # the pen's top: it lies on a box whose top is 10 cm up
    c = Candidate("top", np.array([0.0, 0.0, top]), rot, 0.04, 0.01)
    own = np.array([[x, y, top - 0.005 * (1 - (y / 0.005) ** 2)] for x in np.linspace(-0.05, 0.05, 11)
                    for y in np.linspace(-0.005, 0.005, 5)])  # the upper half of a 1 cm pen along x
    box = np.array([[x, y, 0.1] for x in np.linspace(-0.05, 0.05, 11) for y in np.linspace(-0.015, 0.015, 7)])
    assert fit_depth(c, box, GRASPS[5], own) is None
    kept = fit_depth(c, box, GRASPS[6], own)
    assert kept is not None
    tips = grasp_pads(kept.point, kept.rotation, kept.opening, GRASPS[6])[0][2] - FINGER_HALF[2]
    assert 0.1 < tips < top - 0.005  # above the box, below the pen's middle
    # the rest of gripper 6 is gripper 5's: the same hand and execution (its testbed is gripper 5's)
    assert dataclasses.replace(GRASPS[6], min_grip_share=0.0, offcentre=()) == GRASPS[5]


def test_gripper_6_tries_off_centre_candidates_after_the_centred_ones():
    """A box whose middle has a tall neighbour standing over it: gripper 5 has only candidates that
    hit the cloud; gripper 6's off-centre candidates (moved along the box's major axis) are clear, and
    every centred candidate comes first in its list."""
    from clutterbench.datagen.grasp_candidates import _variants, offcentre, pile_grasps, principal_axes
    from clutterbench.datagen.gripper import GRASPS

    grid = lambda xs, ys, z: [[x, y, z] for x in xs for y in ys]
    box = grid(np.linspace(-0.12, 0.12, 49), np.linspace(-0.03, 0.03, 13), 0.05)  # a 24 x 6 cm box, 5 cm tall
    post = grid(np.linspace(-0.02, 0.02, 5), np.linspace(0.05, 0.065, 4), 0.15)  # beside its middle, 15 cm tall
    post += [[x, y, z] for x in np.linspace(-0.02, 0.02, 5) for y in (0.05, 0.065) for z in np.linspace(0.0, 0.15, 16)]
    post += [[x, -y, z] for x, y, z in post]  # and on its other side
    points = np.array(box + post)
    labels = np.array([0] * len(box) + [1] * len(post))
    g5 = pile_grasps(points, labels, 0, 4, GRASPS[5])
    assert g5 and all(hits > 0 for _, hits in g5)  # the one that hits the fewest points
    got = pile_grasps(points, labels, 0, 4, GRASPS[6])
    assert got and all(hits == 0 for _, hits in got)
    assert all(abs(c.point[0]) > 0.04 for c, _ in got)  # 20% or 35% of the 24 cm along x
    own = points[labels == 0]
    centred = _variants(own, GRASPS[6].hand, 0.03, GRASPS[6].normal_first, GRASPS[6].yaws)
    moved = offcentre(centred, own, (0.2, -0.2))
    _, _, major, _ = principal_axes(own)
    assert len(moved) == 2 * len([v for v in centred if v.kind != "side"])
    assert np.allclose(abs((moved[0].point - centred[0].point) @ major), 0.2 * 0.24)
