"""A panorama's gravity from its vertical lines (edm_sfm.geometry.gravity) on rendered rooms with known tilts."""

import math

import numpy as np
import pytest

from edm_sfm.data.render import render_erp
from edm_sfm.data.sample import sample_scene
from edm_sfm.geometry.gravity import estimate_gravity
from edm_sfm.geometry.poses import pose_from_center
from edm_sfm.sphere import look_rotation


@pytest.fixture(scope="module")
def room():
    return sample_scene(0)


@pytest.mark.parametrize("tilt_deg, azimuth", [(0.0, 0.0), (4.0, 0.7), (2.5, 2.5)])
def test_the_gravity_of_a_tilted_camera_comes_from_the_room_s_vertical_edges(room, tilt_deg, azimuth):
    """The sample room (walls, door and window frames, furniture) seen from a camera tilted by ``tilt_deg``:
    gravity within 0.6° of the truth at 1024x512."""
    tilt = math.radians(tilt_deg)
    world_from_cam = look_rotation(1.1, tilt * math.cos(azimuth), tilt * math.sin(azimuth))
    R, t = pose_from_center(world_from_cam.T, np.array([0.4, -1.5, -0.3]))
    rgb, _ = render_erp(room, R, t, 1024, 512, supersample=1, shadows=False)
    gravity = estimate_gravity(rgb)
    true_down = R @ np.array([0.0, 1.0, 0.0])
    assert gravity is not None and gravity.segments >= 12
    assert math.degrees(math.acos(min(1.0, float(gravity.down @ true_down)))) < 0.6
    assert abs(gravity.tilt_deg - tilt_deg) < 0.6


def test_no_lines_no_gravity():
    rgb = np.random.default_rng(0).integers(0, 255, (256, 512, 3), dtype=np.uint8)
    assert estimate_gravity(rgb) is None
