"""Spherical two-view geometry and ray triangulation on synthetic scenes (points all around the sphere)."""

from __future__ import annotations

import math

import numpy as np
import pycolmap
import pytest

from edm_sfm.geometry import (
    RelativePose,
    choose_by_cheirality,
    decompose_essential,
    direction_angle_deg,
    epipolar_angular_error,
    essential_from_pose,
    relative_pose,
    rotation_angle_deg,
    rotation_from_axis_angle,
    triangulate_angular,
    triangulate_midpoint,
    triangulate_rays,
    triangulation_angle_deg,
)
from edm_sfm.sphere import angle_between, unit


def add_noise(b, sigma_deg, rng):
    """Move each bearing by a Gaussian tangent offset (sigma per axis, degrees) along the sphere."""
    v = rng.normal(size=b.shape) * math.radians(sigma_deg)
    v -= np.sum(v * b, axis=-1, keepdims=True) * b
    a = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.cos(a) * b + np.sinc(a / np.pi) * v


def random_pose(rng, max_angle_deg=60.0, t_range=(0.3, 2.0)):
    R = rotation_from_axis_angle(unit(rng.normal(size=3)) * math.radians(rng.uniform(5.0, max_angle_deg)))
    t = unit(rng.normal(size=3)) * rng.uniform(*t_range)
    return R, t


def scene(seed, n=3000, outliers=0.3, noise_deg=0.05, pure_rotation=False):
    """Points with uniform directions (half of them have z < 0) at 1-8 m; bearings of two cameras."""
    rng = np.random.default_rng(seed)
    X = unit(rng.normal(size=(n, 3))) * rng.uniform(1.0, 8.0, (n, 1))
    R, t = random_pose(rng)
    if pure_rotation:
        t = np.zeros(3)
    ba = add_noise(unit(X), noise_deg, rng)
    bb = add_noise(unit(X @ R.T + t), noise_deg, rng)
    out = rng.random(n) < outliers
    bb[out] = unit(rng.normal(size=(int(out.sum()), 3)))
    return ba, bb, R, t, ~out, X


# --- relative pose ---------------------------------------------------------------------------


def test_essential_convention_matches_pycolmap():
    rng = np.random.default_rng(0)
    R, t = random_pose(rng)
    t = unit(t)
    ours = essential_from_pose(R, t)
    theirs = pycolmap.essential_matrix_from_pose(pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
    assert np.allclose(ours, theirs, atol=1e-12)
    X = unit(rng.normal(size=(50, 3))) * 3.0
    ba, bb = unit(X), unit(X @ R.T + t)
    assert np.max(epipolar_angular_error(ours, ba, bb)) < 1e-12


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_relative_pose_with_outliers_all_around_the_sphere(seed):
    ba, bb, R, t, inlier, X = scene(seed)
    assert np.mean(X[:, 2] < 0) > 0.4  # half the points are behind the image centre
    pose = relative_pose(ba, bb)
    assert pose.status == "ok"
    assert rotation_angle_deg(R, pose.rotation) < 0.1
    assert direction_angle_deg(t, pose.translation) < 0.2
    assert abs(np.linalg.norm(pose.translation) - 1.0) < 1e-12
    recall = np.mean(pose.inliers[inlier])
    assert recall > 0.97
    assert np.mean(pose.inliers[inlier & (X[:, 2] < 0)]) > 0.97  # z <= 0 is never rejected
    assert np.sum(pose.inliers & ~inlier) < 0.02 * np.sum(~inlier)
    assert pose.num_inliers == int(pose.inliers.sum())


def test_relative_pose_with_sixty_percent_outliers():
    ba, bb, R, t, inlier, _ = scene(31, n=3000, outliers=0.6)
    pose = relative_pose(ba, bb)
    assert pose.status == "ok"
    assert rotation_angle_deg(R, pose.rotation) < 0.1 and direction_angle_deg(t, pose.translation) < 0.2
    assert np.mean(pose.inliers[inlier]) > 0.97 and np.sum(pose.inliers & ~inlier) < 0.02 * np.sum(~inlier)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_relative_pose_of_a_weak_pair_three_quarters_wrong(seed):
    """120 matches, 75 % of them wrong (a white-walled pair): the 5-point solver (the default) finds the pose;
    the 8-point one with the same iteration cap needs ~0.25^-8 = 65 000 samples for one clean one."""
    ba, bb, R, t, inlier, _ = scene(100 + seed, n=120, outliers=0.75)
    pose = relative_pose(ba, bb)
    assert pose.status == "ok"
    assert rotation_angle_deg(R, pose.rotation) < 0.5 and direction_angle_deg(t, pose.translation) < 2.0
    assert np.mean(pose.inliers[inlier]) > 0.9


def test_the_eight_point_solver_is_still_there():
    ba, bb, R, t, _, _ = scene(7, n=500, outliers=0.3)
    pose = relative_pose(ba, bb, solver="eight-point")
    assert pose.status == "ok"
    assert rotation_angle_deg(R, pose.rotation) < 0.1 and direction_angle_deg(t, pose.translation) < 0.2


def test_relative_pose_accepts_any_length_is_deterministic_and_converts_to_rigid3d():
    ba, bb, R, t, _, X = scene(7, n=1500)
    rng = np.random.default_rng(1)
    p1 = relative_pose(ba, bb, seed=3)
    p2 = relative_pose(ba * rng.uniform(0.1, 10.0, (len(ba), 1)), bb * 5.0, seed=3)
    assert np.allclose(p1.rotation, p2.rotation, atol=1e-9) and np.array_equal(p1.inliers, p2.inliers)
    rigid = p1.cam_b_from_cam_a()
    assert isinstance(rigid, pycolmap.Rigid3d)
    assert np.allclose(rigid.rotation.matrix(), p1.rotation, atol=1e-9)
    x_b = rigid * X[0]
    assert np.allclose(x_b, p1.rotation @ X[0] + p1.translation)


def test_relative_pose_exact_minimal_and_configurable_threshold():
    ba, bb, R, t, _, _ = scene(11, n=8, outliers=0.0, noise_deg=0.0)
    pose = relative_pose(ba, bb, min_inliers=8)
    assert pose.status == "ok" and pose.num_inliers == 8
    assert rotation_angle_deg(R, pose.rotation) < 1e-6 and direction_angle_deg(t, pose.translation) < 1e-6
    # 0.3° noise: a 0.1° threshold keeps far fewer inliers than 1.5°, both stay accurate
    ba, bb, R, t, inlier, _ = scene(12, n=2000, noise_deg=0.3)
    tight, loose = relative_pose(ba, bb, max_error_deg=0.1), relative_pose(ba, bb, max_error_deg=1.5)
    assert tight.num_inliers < 0.6 * loose.num_inliers
    assert np.mean(loose.inliers[inlier]) > 0.97
    assert rotation_angle_deg(R, loose.rotation) < 0.2 and direction_angle_deg(t, loose.translation) < 0.5


@pytest.mark.parametrize("noise_deg", [0.0, 0.05, 0.15])
def test_pure_rotation(noise_deg):
    ba, bb, R, _, inlier, _ = scene(21, n=3000, noise_deg=noise_deg, pure_rotation=True)
    pose = relative_pose(ba, bb)
    assert pose.status == "pure_rotation"
    assert rotation_angle_deg(R, pose.rotation) < 0.1
    assert np.array_equal(pose.translation, np.zeros(3))
    # rotation residuals are 2-D: with sigma = 0.15° per axis and bearing, ~94 % fall below 0.5°
    assert (np.mean(pose.inliers[inlier]) > (0.9 if noise_deg > 0.1 else 0.97)
            and np.sum(pose.inliers & ~inlier) < 0.01 * np.sum(~inlier))


def _assert_failed(pose: RelativePose, n: int):
    assert pose.status == "failed"
    assert np.array_equal(pose.rotation, np.eye(3)) and np.array_equal(pose.translation, np.zeros(3))
    assert pose.inliers.shape == (n,) and not pose.inliers.any()


@pytest.mark.parametrize("n", [0, 1, 5, 7])
def test_too_few_points_fail(n):
    ba, bb, *_ = scene(3, n=max(n, 1), outliers=0.0)
    _assert_failed(relative_pose(ba[:n], bb[:n]), n)


@pytest.mark.parametrize("n", [30, 400, 6000])
def test_all_outliers_fail(n):
    rng = np.random.default_rng(n)
    _assert_failed(relative_pose(unit(rng.normal(size=(n, 3))), unit(rng.normal(size=(n, 3)))), n)


def test_nan_and_degenerate_inputs():
    ba, bb, R, t, inlier, _ = scene(5, n=600)
    _assert_failed(relative_pose(np.full_like(ba, np.nan), bb), 600)
    _assert_failed(relative_pose(np.zeros_like(ba), bb), 600)
    same = np.tile([[0.0, 0.0, 1.0]], (100, 1))
    _assert_failed(relative_pose(same, same), 100)
    _assert_failed(relative_pose(same, np.tile([[0.0, 1.0, 0.0]], (100, 1))), 100)
    # some invalid rows: they are never inliers and the rest still solves
    ba2, bb2 = ba.copy(), bb.copy()
    ba2[::4] = np.nan
    bb2[1::9] = np.inf
    bb2[2] = 0.0
    pose = relative_pose(ba2, bb2)
    assert pose.status == "ok"
    assert not pose.inliers[::4].any() and not pose.inliers[1::9].any() and not pose.inliers[2]
    assert rotation_angle_deg(R, pose.rotation) < 0.1 and direction_angle_deg(t, pose.translation) < 0.3
    with pytest.raises(ValueError):
        relative_pose(ba, bb[:-1])


def test_cheirality_rejects_the_twisted_pair_and_the_flipped_baseline():
    ba, bb, R, t_true, _, X = scene(8, n=1000, outliers=0.0, noise_deg=0.0)
    t = unit(t_true)
    E = essential_from_pose(R, t)
    R_est, t_est, counts = choose_by_cheirality(E, ba, bb)
    assert rotation_angle_deg(R, R_est) < 1e-6 and direction_angle_deg(t, t_est) < 1e-6
    assert max(counts) == 1000 and sorted(counts)[-2] == 0
    twisted = (2.0 * np.outer(t, t) - np.eye(3)) @ R  # the other rotation of the same E
    assert any(rotation_angle_deg(twisted, Rc) < 1e-6 for Rc, _ in decompose_essential(E))
    for R_bad, t_bad in [(twisted, t), (twisted, -t), (R, -t)]:
        _, da, db = triangulate_midpoint(ba, bb, R_bad, t_bad)
        assert np.sum((da > 0) & (db > 0)) == 0
    # the solver's answer puts the points in front of both rays, with the true depths
    pose = relative_pose(ba, bb)
    _, da, db = triangulate_midpoint(ba, bb, pose.rotation, pose.translation)
    assert np.all(da > 0) and np.all(db > 0)
    assert np.allclose(da * np.linalg.norm(t_true), np.linalg.norm(X, axis=1), rtol=1e-6)


# --- triangulation ---------------------------------------------------------------------------


def test_midpoint_exact_behind_the_image_centre():
    rng = np.random.default_rng(0)
    X = unit(rng.normal(size=(500, 3))) * rng.uniform(1.0, 8.0, (500, 1))
    X[:100, 2] = -np.abs(X[:100, 2])  # at least 100 points behind
    R, t = random_pose(rng)
    Xb = X @ R.T + t
    pts, da, db = triangulate_midpoint(unit(X) * 3.0, unit(Xb), R, t)
    assert np.allclose(pts, X, atol=1e-9)
    assert np.allclose(da, np.linalg.norm(X, axis=1)) and np.allclose(db, np.linalg.norm(Xb, axis=1))
    # a point behind B's bearing gets a negative depth along that bearing
    _, _, db_neg = triangulate_midpoint(unit(X[:5]), -unit(Xb[:5]), R, t)
    assert np.all(db_neg < 0)
    # pure rotation: no depth
    pts0, da0, _ = triangulate_midpoint(unit(X[:5]), unit(X[:5] @ R.T), R, np.zeros(3))
    assert np.all(np.isnan(pts0)) and np.all(da0 == 0)


def _cameras(rng, m):
    centers = rng.normal(size=(m, 3)) * 0.5
    rotations = [rotation_from_axis_angle(rng.normal(size=3)) for _ in range(m)]
    return centers, rotations


def _rays(X, centers, rotations, noise_deg, rng):
    """World-frame ray directions (P, M, 3) through noisy camera bearings."""
    dirs = []
    for c, R in zip(centers, rotations):
        b = unit((X - c) @ R.T)  # bearings in the camera, R = cam_from_world rotation
        dirs.append(add_noise(b, noise_deg, rng) @ R)
    return np.stack(dirs, axis=1)


def test_multiview_triangulation_exact_and_noisy():
    rng = np.random.default_rng(4)
    centers, rotations = _cameras(rng, 4)
    X = unit(rng.normal(size=(400, 3))) * rng.uniform(1.5, 8.0, (400, 1))
    exact = _rays(X, centers, rotations, 0.0, rng)
    assert np.allclose(triangulate_rays(centers, exact), X, atol=1e-9)
    assert np.allclose(triangulate_angular(centers, exact), X, atol=1e-9)
    single = triangulate_rays(centers, exact[7])
    assert single.shape == (3,) and np.allclose(single, X[7])

    noisy = _rays(X, centers, rotations, 0.1, rng)
    mid = triangulate_rays(centers, noisy)
    ang = triangulate_angular(centers, noisy)

    def cost(P):
        return np.sum(angle_between(P[:, None, :] - centers, noisy) ** 2, axis=1)

    assert np.all(cost(ang) <= cost(mid) * (1 + 1e-9))  # angular-optimal beats the midpoint's own angles
    assert np.mean(cost(ang)) < np.mean(cost(mid))

    def gradient(P, h=1e-5):
        return np.stack([(cost(P + h * e) - cost(P - h * e)) / (2 * h) for e in np.eye(3)], axis=1)

    g_ang, g_mid = np.linalg.norm(gradient(ang), axis=1), np.linalg.norm(gradient(mid), axis=1)
    assert np.all(g_ang < 1e-3 * g_mid)  # a stationary point of the summed squared angles
    rel = np.linalg.norm(ang - X, axis=1) / np.linalg.norm(X, axis=1)
    assert np.median(rel) < 0.01


def test_two_view_angular_triangulation_behind():
    rng = np.random.default_rng(9)
    R, t = random_pose(rng)
    X = unit(rng.normal(size=(300, 3))) * rng.uniform(1.0, 8.0, (300, 1))
    X[:, 2] = -np.abs(X[:, 2])  # all behind camera A's image centre
    ba, bb = add_noise(unit(X), 0.05, rng), add_noise(unit(X @ R.T + t), 0.05, rng)
    centers = np.stack([np.zeros(3), -R.T @ t])
    dirs = np.stack([ba, bb @ R], axis=1)
    pts = triangulate_angular(centers, dirs)
    assert np.all(pts[X[:, 2] < -0.5, 2] < 0)
    good = triangulation_angle_deg(X, centers) > 5.0
    rel = np.linalg.norm(pts - X, axis=1) / np.linalg.norm(X, axis=1)
    assert good.sum() > 100 and np.max(rel[good]) < 0.02


def test_triangulation_degenerate_and_angle():
    centers = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    parallel = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    assert np.all(np.isnan(triangulate_rays(centers, parallel)))
    assert np.all(np.isnan(triangulate_angular(centers, parallel)))
    pt = np.array([0.5, 0.0, 0.5])
    assert triangulation_angle_deg(pt, centers) == pytest.approx(90.0)
    assert triangulation_angle_deg(np.array([0.5, 0.0, -0.5]), centers) == pytest.approx(90.0)
    batch = triangulation_angle_deg(np.array([pt, [0.5, 0.0, 1e6]]), centers)
    assert batch.shape == (2,) and batch[1] < 1e-4


def test_metric_helpers():
    R = rotation_from_axis_angle(np.array([0.0, 0.0, math.radians(30.0)]))
    assert rotation_angle_deg(np.eye(3), R) == pytest.approx(30.0)
    assert rotation_angle_deg(R, R) == pytest.approx(0.0, abs=1e-9)
    assert rotation_angle_deg(np.eye(3),
                              rotation_from_axis_angle(np.array([math.pi, 0.0, 0.0]))) == pytest.approx(180.0)
    small = rotation_from_axis_angle(np.array([1e-7, 0.0, 0.0]))
    assert rotation_angle_deg(np.eye(3), small) == pytest.approx(math.degrees(1e-7), rel=1e-6)
    assert direction_angle_deg([1, 0, 0], [0, 2, 0]) == pytest.approx(90.0)
    assert direction_angle_deg([1, 0, 0], [-3, 0, 0]) == pytest.approx(180.0)
    assert math.isnan(direction_angle_deg([1, 0, 0], [0, 0, 0]))
