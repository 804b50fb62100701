"""The ray-cast and SAPIEN camera backends give the same labelled cloud."""

import numpy as np
import pytest

from clutterbench.datagen.clutter import generate_clutter
from clutterbench.datagen.observe import Camera, observe, vulkan_available


@pytest.fixture(scope="module")
def pile():
    c = generate_clutter("kitchen", 10_003)
    return c.geometries(), c.poses


def test_vulkan_device_is_installed():
    assert vulkan_available(), "no Vulkan device: `make vulkan` installs Mesa >= 23 lavapipe (scripts/install-vulkan.sh)"


@pytest.mark.parametrize("hide_first", [False, True])
def test_raycast_and_sapien_agree(pile, hide_first):
    geoms, poses = pile
    present = np.ones(len(geoms), bool)
    if hide_first:
        present[0] = False
    cam = Camera(width=160, height=120)
    a = observe("raycast", geoms, poses, present, cam, num_points=2048, seed=4)
    b = observe("sapien", geoms, poses, present, cam, num_points=2048, seed=4)
    assert a.points.shape == b.points.shape == (2048, 3) and a.points.dtype == b.points.dtype
    assert b.labels.dtype == a.labels.dtype
    assert np.mean(a.labels == b.labels) > 0.99
    same = a.labels == b.labels
    err = np.linalg.norm(a.points[same] - b.points[same], axis=1)
    assert np.median(err) < 1e-4 and np.percentile(err, 99) < 5e-3
    assert set(a.visible()) == set(b.visible())
    if hide_first:
        assert 0 not in b.visible()


def test_unknown_backend(pile):
    with pytest.raises(ValueError, match="unknown observation backend 'lidar'"):
        observe("lidar", *pile)


def test_depth_noise_moves_points_along_the_ray_only(pile):
    geoms, poses = pile
    cam = Camera(width=120, height=90)
    clean = observe("raycast", geoms, poses, None, cam, num_points=1000, seed=2)
    noisy = observe("raycast", geoms, poses, None, cam, num_points=1000, seed=2, depth_noise=0.002)
    assert np.array_equal(clean.labels, noisy.labels)
    d = noisy.points.astype(float) - clean.points
    ray = clean.points - np.asarray(cam.eye)
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    along = (d * ray).sum(1)
    assert 0.0015 < along.std() < 0.0025
    assert np.abs(d - along[:, None] * ray).max() < 1e-5
    again = observe("raycast", geoms, poses, None, cam, num_points=1000, seed=2, depth_noise=0.002)
    assert np.array_equal(noisy.points, again.points)


def test_multi_view_sees_what_one_view_hides():
    from clutterbench.datagen.objects import ObjectSpec, build_geometry

    # a small box right behind a tall one, as seen from the default camera (which looks along -x)
    objs = [ObjectSpec("box", {"size": [0.04, 0.2, 0.2]}), ObjectSpec("box", {"size": [0.03, 0.03, 0.03]})]
    poses = np.array([[0.0, 0, 0.1, 1, 0, 0, 0], [-0.05, 0, 0.015, 1, 0, 0, 0]], float)
    geoms = [build_geometry(o) for o in objs]
    one = observe("raycast", geoms, poses, num_points=2000, seed=1)
    two = observe("raycast", geoms, poses, num_points=2000, seed=1, views=2)
    assert 1 not in one.visible(), "the small box is hidden from the single view"
    assert 1 in two.visible() and len(two.points) == 2000
