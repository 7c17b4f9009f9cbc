"""The ERP convention (edm_sfm.sphere, the README's "The convention") against pycolmap's EQUIRECTANGULAR camera, and
image resampling."""

import math

import numpy as np
import pycolmap
import pytest
import torch

from edm_sfm import sphere

W, H = 1024, 512


@pytest.fixture
def camera():
    return pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.EQUIRECTANGULAR, 0, W, H)


def random_pixels(n=2000, seed=0):
    uv = np.random.default_rng(seed).uniform([0, 0], [W, H], (n, 2))
    # the seam, the poles and the corners
    special = [[0.0, 256.0], [W, 256.0], [1e-7, 1e-7], [W - 1e-7, H - 1e-7], [512.0, 0.0], [512.0, H], [0.5, 0.5]]
    return np.concatenate([uv, special])


def test_pixel_to_bearing_matches_pycolmap(camera):
    uv = random_pixels()
    assert np.abs(sphere.pixel_to_bearing(uv, W, H) - camera.cam_ray_from_img(uv)).max() < 1e-9


def test_bearing_to_pixel_matches_pycolmap(camera):
    uv = random_pixels()[:-7]  # away from the exact seam where u = 0 and u = W are the same place
    bearings = camera.cam_ray_from_img(uv)
    ours = sphere.bearing_to_pixel(bearings, W, H)
    theirs = camera.img_from_cam(bearings)
    du = sphere.wrap_difference(ours[:, 0] - theirs[:, 0], W)
    assert np.abs(du).max() < 1e-9 and np.abs(ours[:, 1] - theirs[:, 1]).max() < 1e-9
    assert np.abs(sphere.wrap_difference(ours[:, 0] - uv[:, 0], W)).max() < 1e-9


def test_axes_follow_the_convention():
    # image centre looks along +z, the right quarter along +x, the top row up (-y)
    b = sphere.pixel_to_bearing(np.array([[W / 2, H / 2], [3 * W / 4, H / 2], [W / 2, 0.0]]), W, H)
    np.testing.assert_allclose(b, [[0, 0, 1], [1, 0, 0], [0, -1, 0]], atol=1e-12)


def test_torch_and_numpy_agree():
    uv = random_pixels(500)
    ref = sphere.pixel_to_bearing(uv, W, H)
    out = sphere.pixel_to_bearing(torch.from_numpy(uv), W, H)
    assert isinstance(out, torch.Tensor)
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-12)
    grid = sphere.bearing_to_grid(torch.from_numpy(ref))
    np.testing.assert_allclose(sphere.grid_to_bearing(grid).numpy(), ref, atol=1e-9)
    np.testing.assert_allclose(grid.numpy(), sphere.pixel_to_grid(uv, W, H), atol=1e-9)


def test_grid_pixel_roundtrip_and_seam_wrap():
    uv = random_pixels(200)
    np.testing.assert_allclose(sphere.grid_to_pixel(sphere.pixel_to_grid(uv, W, H), W, H), uv, atol=1e-9)
    d = sphere.wrap_difference(np.array([1.9, -1.9, 0.3, 1.0, -1.0]), 2.0)
    np.testing.assert_allclose(d, [-0.1, 0.1, 0.3, 1.0, 1.0], atol=1e-12)


def test_angle_between_is_exact_for_small_angles():
    a = np.array([0.0, 0.0, 1.0])
    b = sphere.angles_to_bearing(np.array(1e-8), np.array(0.0))
    assert abs(sphere.angle_between(a, b) - 1e-8) < 1e-15


def test_roll_azimuth_is_exact_and_updates_the_pose():
    rng = np.random.default_rng(1)
    image = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    rolled, rotation = sphere.roll_azimuth(image, 100)
    np.testing.assert_array_equal(rolled[:, 100:], image[:, :-100])
    # the bearing of pixel (i, j) in the old image is the bearing of pixel (i + 100, j) in the new one
    uv = rng.uniform([0, 0], [W - 100, H], (100, 2))
    old = sphere.pixel_to_bearing(uv, W, H)
    new = sphere.pixel_to_bearing(uv + [100, 0], W, H)
    np.testing.assert_allclose(old @ rotation.T, new, atol=1e-12)


def test_rotate_erp_matches_the_rotation():
    rng = np.random.default_rng(2)
    image = (rng.random((64, 128)) * 255).astype(np.uint8)
    image = np.kron(image, np.ones((4, 4), np.uint8))  # 256x512 of flat 4x4 blocks
    new_from_old = sphere.look_rotation(0.7, 0.3, -0.2)
    rotated = sphere.rotate_erp(image, new_from_old, interpolation=0)  # nearest
    back = sphere.rotate_erp(rotated, new_from_old.T, interpolation=0)
    assert np.mean(back[64:192] == image[64:192]) > 0.95  # two nearest-neighbour resamplings, away from the poles
    # a pixel seen along bearing b in the old image is seen along R b in the new one
    uv_old = np.array([[100.5, 80.5], [400.5, 200.5]])
    uv_new = sphere.bearing_to_pixel(sphere.pixel_to_bearing(uv_old, 512, 256) @ new_from_old.T, 512, 256)
    for (uo, vo), (un, vn) in zip(uv_old, uv_new):
        assert rotated[int(vn), int(un) % 512] == image[int(vo), int(uo)]


def test_pinhole_and_cubemap_views():
    image = np.zeros((H, W, 3), np.uint8)
    image[:, 3 * W // 4 - 5: 3 * W // 4 + 5] = 255  # a bright meridian at longitude +90 deg (+x)
    faces = sphere.cubemap_views(image, face_size=64)
    assert set(faces) == {"front", "right", "back", "left", "up", "down"}
    right, rotation = faces["right"]
    assert right[:, 31:33].mean() > 200 and right[:, :10].mean() < 10
    np.testing.assert_allclose(rotation @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    down, _ = faces["down"]
    view, K = sphere.pinhole_view(image, sphere.look_rotation(math.pi / 2), (80, 40), fov_deg=60)
    assert view.shape == (40, 80, 3) and K[0, 0] == pytest.approx(40 / math.tan(math.radians(30)))
    np.testing.assert_allclose(sphere.look_rotation(0, math.pi / 2) @ [0, 0, 1], [0, 1, 0], atol=1e-12)
