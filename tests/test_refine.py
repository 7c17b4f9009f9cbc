"""Photometric refinement of a dense warp in 2-D (matching/refine.py) on rendered panoramas, exact warps."""

import numpy as np
import pytest

from edm_sfm import sphere
from edm_sfm.geometry.poses import relative_motion
from edm_sfm.data.render import render_erp
from edm_sfm.data.sample import sample_scene, sample_trajectory
from edm_sfm.matching.refine import refine_warp

W, H = 512, 256


@pytest.fixture(scope="module")
def pair():
    """Two rendered views and the exact warp A -> B (network grid) with where it is certain."""
    scene = sample_scene(0)
    poses = sample_trajectory(0, 10)[:2]
    (rgb_a, depth_a), (rgb_b, depth_b) = (render_erp(scene, r, t, W, H, supersample=1) for r, t in poses)
    rotation, translation = relative_motion(poses[0], poses[1])
    in_b = (sphere.bearing_grid(W, H) * depth_a[..., None]) @ rotation.T + translation
    pixels = sphere.bearing_to_pixel(in_b, W, H)
    seen = depth_b[np.clip(pixels[..., 1].astype(int), 0, H - 1), np.clip(pixels[..., 0].astype(int), 0, W - 1)]
    certain = np.abs(np.linalg.norm(in_b, axis=-1) - seen) < 0.03 * seen
    certain[:20] = certain[-20:] = False  # keep clear of the poles
    return rgb_a, rgb_b, sphere.bearing_to_grid(in_b), certain


def _pixel_error(flow, truth):
    d = sphere.grid_to_pixel(flow.astype(np.float64), W, H) - sphere.grid_to_pixel(truth, W, H)
    d[..., 0] = sphere.wrap_difference(d[..., 0], W)
    return np.linalg.norm(d, axis=-1)


def _shifted(flow, dx, dy):
    pixels = sphere.grid_to_pixel(flow, W, H) + [dx, dy]
    return sphere.pixel_to_grid(pixels, W, H)


def test_refinement_finds_a_shifted_copy_to_a_fraction_of_a_pixel(pair):
    rgb_a, _, _, _ = pair
    identity = sphere.bearing_to_grid(sphere.bearing_grid(W, H))
    result = refine_warp(_shifted(identity, 1.3, -0.8), rgb_a, rgb_a, radius=4, window=7)
    inside = np.zeros((H, W), bool)
    inside[20:-20] = True
    assert result.moved[inside].mean() > 0.8
    assert np.median(_pixel_error(result.flow, identity)[result.moved & inside]) < 0.25


def test_refinement_pulls_a_shifted_warp_back(pair):
    """A warp 2.5 px off (a smooth error, as a network makes) comes back to within a pixel across a real
    viewpoint change (0.6 m in a small room: the windows deform, which NCC ignores); seam-safe."""
    rgb_a, rgb_b, truth, certain = pair
    shifted = _shifted(truth, 2.0, -1.5)
    result = refine_warp(shifted, rgb_a, rgb_b, radius=4, window=9)
    moved = result.moved & certain
    assert moved.sum() > 0.3 * certain.sum()
    assert np.median(_pixel_error(shifted, truth)[certain]) > 2.4
    assert np.median(_pixel_error(result.flow, truth)[moved]) < 0.9
    np.testing.assert_array_equal(result.flow[~result.moved], shifted.astype(np.float32)[~result.moved])
    seam = moved.copy()
    seam[:, 8:-8] = False
    assert seam.any() and np.median(_pixel_error(result.flow, truth)[seam]) < 1.0


def test_textureless_windows_are_not_moved(pair):
    rgb_a, _, truth, _ = pair
    flat = np.full_like(rgb_a, 128)
    result = refine_warp(truth, flat, flat)
    assert not result.moved.any()
    with pytest.raises(ValueError, match="size"):
        refine_warp(truth, flat[:10], flat)
