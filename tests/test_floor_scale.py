"""A baseline's length from the camera's height above the floor (edm_sfm.sfm.floor_scale, resection's last resort)."""

import numpy as np

from edm_sfm import sphere
from edm_sfm.geometry.poses import camera_center, pose_from_center
from edm_sfm.sfm.floor_scale import FloorOptions, floor_height, model_camera_height
from edm_sfm.sfm.resection import ResectionOptions, pose_from_floor
from edm_sfm.sfm.tracks import Tracks
from edm_sfm.sfm.view_graph import Edge, ViewGraph

HEIGHT = 1.45  # camera above the floor (y down: the floor is y = HEIGHT in the world, cameras at y = 0)


def _room(rng: np.random.Generator, n_floor: int = 150, n_wall: int = 60) -> np.ndarray:
    """Points on the floor of a 6 x 5 m room and on its walls (which must not pass for floor)."""
    floor = np.column_stack([rng.uniform(-3, 3, n_floor), np.full(n_floor, HEIGHT), rng.uniform(-2.5, 2.5, n_floor)])
    wall = np.column_stack([np.full(n_wall, 3.0), rng.uniform(-1.0, HEIGHT - 0.05, n_wall),
                            rng.uniform(-2.5, 2.5, n_wall)])
    return np.concatenate([floor, wall])


def test_floor_height_of_a_tilted_camera_among_wall_points():
    rng = np.random.default_rng(0)
    tilt = sphere.look_rotation(0.3, np.radians(3.0), np.radians(-2.0))  # cam_from_world, 3-4° off upright
    seen = (_room(rng) - np.array([0.4, 0.0, -0.3])) @ tilt.T
    assert abs(floor_height(seen, FloorOptions()) - HEIGHT) < 0.01
    assert floor_height(seen[seen[:, 1] < 0], FloorOptions()) is None  # only what is above the camera: no floor


def test_a_table_top_is_not_taken_for_the_floor():
    """The floor is the lowest surface: a table top holding more of the points seen below than the floor is no
    candidate (the fit abstains); with the floor in the majority, the floor."""
    rng = np.random.default_rng(2)

    def slab(n: int, depth: float, half: float) -> np.ndarray:
        return np.column_stack([rng.uniform(-half, half, n), np.full(n, depth), rng.uniform(-half, half, n)])

    table = slab(160, 0.75, 0.9)  # a table top 0.7 m under the camera, right below it
    assert floor_height(np.concatenate([table, slab(140, HEIGHT, 3.0)]), FloorOptions()) is None
    assert abs(floor_height(np.concatenate([slab(100, 0.75, 0.9), slab(200, HEIGHT, 3.0)]), FloorOptions())
               - HEIGHT) < 0.01
    assert abs(floor_height(table, FloorOptions()) - 0.75) < 0.01  # nothing below it: it is the lowest surface


def test_a_chain_end_is_placed_from_one_pair_and_the_camera_height():
    """Image 1 is joined to the model only by its pair with image 0 (posed), whose matches share no track: its
    centre lies along the pair's baseline from image 0, at the length the camera's height gives."""
    rng = np.random.default_rng(1)
    size = (1024, 512)
    pose_0 = (sphere.look_rotation(0.2), np.zeros(3))
    rotation_1 = sphere.look_rotation(1.1, np.radians(1.0))
    centre_1 = np.array([1.6, 0.0, 0.9])  # 1.84 m away, the same height
    pose_1 = pose_from_center(rotation_1, centre_1)
    points = _room(rng)
    pixels = [sphere.bearing_to_pixel(points @ R.T + t, *size) for R, t in (pose_0, pose_1)]
    rotation = rotation_1 @ pose_0[0].T  # x_1 = R x_0 + t
    translation = pose_1[1] - rotation @ pose_0[1]
    edge = Edge(0, 1, rotation, translation / np.linalg.norm(translation),
                np.stack([np.arange(len(points))] * 2, axis=1).astype(np.uint32))
    full = ViewGraph(names={0: "a", 1: "b"}, sizes={0: size, 1: size}, keypoints={0: pixels[0], 1: pixels[1]},
                     edges={(0, 1): edge})
    pose = pose_from_floor(1, full, {0: pose_0}, rotation_1, HEIGHT, ResectionOptions())
    assert pose is not None and np.linalg.norm(camera_center(*pose) - centre_1) < 0.02
    assert pose_from_floor(1, full, {0: pose_0}, rotation_1, None, ResectionOptions()) is None  # no height known
    # the model's height from its points seen by two posed cameras (tracks of two observations each)
    n = len(points)
    tracks = Tracks(track=np.tile(np.arange(n), 2), image=np.repeat([0, 1], n), keypoint=np.tile(np.arange(n), 2),
                    bearing=np.zeros((2 * n, 3)), active=np.ones(2 * n, bool), points=points)
    assert abs(model_camera_height(tracks, {0: pose_0, 1: pose_1}, FloorOptions()) - HEIGHT) < 0.01
