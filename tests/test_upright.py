"""The upright relative pose (edm_sfm.geometry.upright): known gravity, a yaw and a baseline from 3 matches."""

import math

import numpy as np

from edm_sfm.geometry import relative_pose, rotation_angle_deg
from edm_sfm.geometry.two_view import direction_angle_deg
from edm_sfm.geometry.upright import levelling, minimal_yaws, upright_relative_pose
from edm_sfm.sphere import look_rotation, rotation_about_y, unit


def test_levelling_takes_gravity_to_the_y_axis():
    down = unit(np.array([0.05, 0.99, -0.08]))
    L = levelling(down)
    assert np.allclose(L @ down, [0, 1, 0]) and np.allclose(L @ L.T, np.eye(3))
    assert np.allclose(levelling(np.array([0.0, 1.0, 0.0])), np.eye(3))


def test_three_exact_matches_give_the_yaw():
    rng = np.random.default_rng(0)
    yaw, t = 0.8, unit(np.array([0.6, 0.05, -0.4]))
    points = rng.uniform(-3, 3, (3, 3)) + np.array([0, 0, 4.0])
    a = unit(points)
    b = unit(points @ rotation_about_y(yaw).T + t)
    yaws = minimal_yaws(a, b)
    assert len(yaws) >= 1 and np.min(np.abs(np.angle(np.exp(1j * (yaws - yaw))))) < 1e-6


def _tilted_patch_pair(rng: np.random.Generator):
    """Two cameras 3 m apart, tilted 2-4° in different directions, that share one wall corner 4 m away, 1 m each
    side (seen through a doorway), with 0.03° noise and 30 % wrong matches; returns bearings, each camera's
    gravity and the truth."""
    world_from_a = look_rotation(0.3, math.radians(3.0), math.radians(-2.0))
    world_from_b = look_rotation(-0.9, math.radians(-1.5), math.radians(3.5))
    centre_a, centre_b = np.zeros(3), np.array([3.0, 0.0, 0.5])
    # a wall corner (a planar patch alone leaves the pose ambiguous, for any solver)
    wall = np.column_stack([rng.uniform(1.0, 2.0, 75), rng.uniform(-0.6, 0.4, 75), np.full(75, 4.0)])
    side = np.column_stack([np.full(75, 2.0), rng.uniform(-0.6, 0.4, 75), rng.uniform(3.0, 4.0, 75)])
    patch = np.concatenate([wall, side])
    a = unit((patch - centre_a) @ world_from_a)
    b = unit((patch - centre_b) @ world_from_b)
    noise = math.radians(0.03)
    a, b = unit(a + rng.normal(0, noise, a.shape)), unit(b + rng.normal(0, noise, b.shape))
    wrong = rng.random(len(b)) < 0.3
    b[wrong] = unit(rng.normal(size=(wrong.sum(), 3)))
    R = world_from_b.T @ world_from_a
    t = world_from_b.T @ (centre_a - centre_b)
    down = np.array([0.0, 1.0, 0.0])
    return a, b, world_from_a.T @ down, world_from_b.T @ down, R, unit(t)


def test_a_doorway_patch_with_known_gravity_gives_the_pose():
    """Two tilted cameras that share one wall corner, 30 % wrong matches: with both cameras' gravity the upright
    solver's pose (back in the cameras' own frames) is within 1° and its inliers are the right matches."""
    for seed in range(1, 6):
        a, b, down_a, down_b, R, t = _tilted_patch_pair(np.random.default_rng(seed))
        pose = upright_relative_pose(a, b, down_a, down_b, max_error_deg=0.2)
        assert pose.status == "ok"
        assert rotation_angle_deg(pose.rotation, R) < 1.0 and direction_angle_deg(pose.translation, t) < 1.0
        truth = relative_pose(a, b, max_error_deg=0.2)
        assert abs(pose.num_inliers - truth.num_inliers) <= 3


def test_random_matches_give_no_upright_pose():
    rng = np.random.default_rng(2)
    a, b = unit(rng.normal(size=(40, 3))), unit(rng.normal(size=(40, 3)))
    assert upright_relative_pose(a, b, np.array([0, 1.0, 0]), np.array([0, 1.0, 0]), 0.2).status == "failed"


def test_a_pair_with_few_right_matches_verifies_with_both_gravities_and_not_without():
    """30 right matches among 400 (a weak pair): the free 5-point RANSAC does not find them (a 5-sample of
    inliers is too rare), so the pair fails; given both panoramas' gravity the upright pose (3-samples) is found,
    verified on the same bars with its own chance level, and right. Shuffled matches fail either way."""
    from edm_sfm.geometry.verify import verify_matches

    rng = np.random.default_rng(1)
    world_from_a = look_rotation(0.3, math.radians(3.0), math.radians(-2.0))
    world_from_b = look_rotation(-0.9, math.radians(-1.5), math.radians(3.5))
    centre_b = np.array([1.5, 0.0, 0.5])
    points = rng.uniform([-3, -1.2, -2.5], [3, 1.4, 2.5], (30, 3))  # on the walls, floor and ceiling of a room
    face = rng.integers(0, 3, 30)
    points[np.arange(30), face] = np.sign(points[np.arange(30), face]) * np.array([3, 1.4, 2.5])[face]
    a, b = unit(points @ world_from_a), unit((points - centre_b) @ world_from_b)
    noise = math.radians(0.03)
    a, b = unit(a + rng.normal(0, noise, a.shape)), unit(b + rng.normal(0, noise, b.shape))
    a = np.concatenate([a, unit(rng.normal(size=(400, 3)))])
    b = np.concatenate([b, unit(rng.normal(size=(400, 3)))])
    down = np.array([0.0, 1.0, 0.0])
    gravity = (world_from_a.T @ down, world_from_b.T @ down)
    assert not verify_matches(a, b, None, 0.2)[1].accepted
    pose, verdict = verify_matches(a, b, None, 0.2, gravity=gravity)
    assert verdict.accepted and verdict.stats["solver"] == "upright", verdict.reason
    assert rotation_angle_deg(pose.rotation, world_from_b.T @ world_from_a) < 0.3
    assert direction_angle_deg(pose.translation, world_from_b.T @ -centre_b) < 1.0
    shuffled = b[rng.permutation(len(b))]
    assert not verify_matches(a, shuffled, None, 0.2, gravity=gravity)[1].accepted
