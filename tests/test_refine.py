"""Photometric refinement of sparse matches (matching/refine.py) on rendered panoramas with exact matches."""

import numpy as np
import pytest

from edm_sfm import sphere
from edm_sfm.data.correspondence import relative_pose
from edm_sfm.data.synthetic import render_erp, sample_scene, sample_trajectory
from edm_sfm.matching.refine import refine_matches

W, H = 512, 256


@pytest.fixture(scope="module")
def pair():
    scene = sample_scene(0)
    poses = sample_trajectory(0, 10)[:2]
    (rgb_a, depth_a), (rgb_b, depth_b) = (render_erp(scene, r, t, W, H, supersample=1) for r, t in poses)
    rotation, translation = relative_pose(poses[0], poses[1])
    rng = np.random.default_rng(0)
    points_a = np.stack([rng.integers(0, W, 4000), rng.integers(20, H - 20, 4000)], -1) + 0.5
    rows, cols = points_a[:, 1].astype(int), points_a[:, 0].astype(int)
    in_b = (sphere.pixel_to_bearing(points_a, W, H) * depth_a[rows, cols, None]) @ rotation.T + translation
    points_b = sphere.bearing_to_pixel(in_b, W, H)
    seen = depth_b[np.clip(points_b[:, 1].astype(int), 0, H - 1), np.clip(points_b[:, 0].astype(int), 0, W - 1)]
    visible = np.abs(np.linalg.norm(in_b, axis=1) - seen) < 0.03 * seen
    return rgb_a, rgb_b, points_a[visible], points_b[visible]


def _pixel_error(p, q):
    d = p - q
    d[:, 0] = sphere.wrap_difference(d[:, 0], W)
    return np.linalg.norm(d, axis=1)


def test_refinement_finds_a_shifted_copy_to_a_fraction_of_a_pixel(pair):
    rgb_a, _, points_a, _ = pair
    result = refine_matches(rgb_a, rgb_a, points_a, points_a + [1.3, -0.8], radius=4, window=7)
    assert result.moved.mean() > 0.8
    assert np.median(_pixel_error(result.points_b[result.moved], points_a[result.moved])) < 0.25


def test_refinement_pulls_shifted_matches_back(pair):
    """Matches shifted by (2, -1.5) px (at 640 wide: a smooth error, as a network makes) come back to within
    a pixel across a real viewpoint change (0.6 m in a small room: the windows deform, which NCC ignores)."""
    rgb_a, rgb_b, points_a, truth = pair
    shifted = truth + np.array([2.0, -1.5]) * W / 640
    shifted[:, 0] %= W
    result = refine_matches(rgb_a, rgb_b, points_a, shifted, radius=4, window=9)
    moved = result.moved
    assert moved.mean() > 0.3
    assert np.median(_pixel_error(result.points_b[moved], truth[moved])) < 0.9
    assert np.median(_pixel_error(shifted, truth)) > 1.9
    np.testing.assert_array_equal(result.points_b[~moved], shifted[~moved])
    assert (result.points_b[:, 0] >= 0).all() and (result.points_b[:, 0] < W).all()


def test_textureless_windows_are_not_moved(pair):
    rgb_a, _, points_a, truth = pair
    flat = np.full_like(rgb_a, 128)
    result = refine_matches(flat, flat, points_a, truth + 1.0)
    assert not result.moved.any() and np.array_equal(result.points_b, truth + 1.0)
