"""Relative pose of two panoramas whose gravity is known: a turn about the vertical and a baseline (3 DoF).

With both cameras levelled (their bearings turned so that gravity is +y, :func:`levelling`), the rotation is a
yaw ``Ry(θ)`` and the epipolar constraint of a match (a, b) reads ``t · (Ry(θ) a × b) = 0``: ``t`` is
perpendicular to every ``c_i(θ) = Ry(θ) a_i × b_i``. Three matches fix the pose: the three ``c_i`` must be
coplanar, ``det[c_1, c_2, c_3](θ) = 0``. Each ``c_i`` is ``cos θ P_i + sin θ Q_i + W_i``, so with ``z = e^{iθ}``
the determinant times ``z³`` is a polynomial of degree 6 in ``z``; its roots on the unit circle are the yaws, and
``t`` is the direction perpendicular to two of the ``c_i``. This minimal solver runs in a RANSAC; the winner is
refined on its inliers (the yaw by a 1-D search, ``t`` by least squares).

Why: a pair seen through a doorway shares one small patch of wall, and a free 5-DoF pose from it is
ill-conditioned: on the rendered empty homes its rotation error was mostly tilt (5-8°). Levelled by each
panorama's own gravity (:mod:`edm_sfm.geometry.gravity`), the tilt is no longer free (README, "Real 360°
captures").
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar

from edm_sfm.geometry.two_view import RelativePose, _failed, _final_inliers, _parallax, epipolar_sin2
from edm_sfm.geometry.ransac import iterations_needed
from edm_sfm.geometry.so3 import rotation_from_axis_angle, skew
from edm_sfm.sphere import rotation_about_y, unit, unit_masked

Y = np.array([0.0, 1.0, 0.0])


def levelling(down: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the camera-frame gravity ``down`` to +y (the levelled frame's down)."""
    down = unit(np.asarray(down, dtype=np.float64))
    axis = np.cross(down, Y)
    s, c = float(np.linalg.norm(axis)), float(down @ Y)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return rotation_from_axis_angle(axis / s * math.atan2(s, c))


def _parts(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``c(θ) = cos θ P + sin θ Q + W`` for levelled matches (a, b) (N, 3) each: P, Q, W (N, 3)."""
    u = np.stack([a[:, 0], np.zeros(len(a)), a[:, 2]], axis=1)  # Ry(θ) a = cos θ u + sin θ v + w
    v = np.stack([a[:, 2], np.zeros(len(a)), -a[:, 0]], axis=1)
    w = np.stack([np.zeros(len(a)), a[:, 1], np.zeros(len(a))], axis=1)
    return np.cross(u, b), np.cross(v, b), np.cross(w, b)


def minimal_yaws(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The yaws θ (radians) of the upright poses that three levelled matches (3, 3) allow (up to 6)."""
    P, Q, W = _parts(a, b)
    roots_of_unity = np.exp(2j * np.pi * np.arange(7) / 7)
    A, B = (P - 1j * Q) / 2.0, (P + 1j * Q) / 2.0  # c(z) = z A + W + B / z
    values = [z ** 3 * np.linalg.det((z * A + W + B / z).T) for z in roots_of_unity]
    coefficients = np.fft.fft(values) / 7.0  # of z^0 .. z^6
    roots = np.roots(coefficients[::-1])
    roots = roots[np.abs(np.abs(roots) - 1.0) < 1e-6]
    return np.angle(roots)


def _pose_of_yaw(theta: float, P: np.ndarray, Q: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The yaw's rotation and the baseline most perpendicular to its ``c_i`` (least squares)."""
    c = unit(math.cos(theta) * P + math.sin(theta) * Q + W)
    t = np.linalg.eigh(c.T @ c)[1][:, 0]
    return rotation_about_y(theta), t


def upright_relative_pose(bearings_a: np.ndarray, bearings_b: np.ndarray, down_a: np.ndarray, down_b: np.ndarray,
                          max_error_deg: float = 0.5, min_inliers: int = 15, iterations: int = 2000,
                          seed: int = 0) -> RelativePose:
    """Relative pose ``X_b = R X_a + t`` of two cameras with known gravity (``down_*``, camera frames), in the
    cameras' own frames, from bearing matches (N, 3): RANSAC over :func:`minimal_yaws`, refined; the inliers as
    :func:`~edm_sfm.geometry.two_view.relative_pose` counts them. "failed" with fewer than ``min_inliers``."""
    a_all, valid_a = unit_masked(np.asarray(bearings_a, dtype=np.float64).reshape(-1, 3))
    b_all, valid_b = unit_masked(np.asarray(bearings_b, dtype=np.float64).reshape(-1, 3))
    n_all = len(a_all)
    valid = np.flatnonzero(valid_a & valid_b)
    if len(valid) < 3:
        return _failed(n_all, reason="fewer than 3 valid correspondences")
    level_a, level_b = levelling(down_a), levelling(down_b)
    a, b = a_all[valid] @ level_a.T, b_all[valid] @ level_b.T
    thr = math.radians(max_error_deg)
    thr2 = math.sin(thr) ** 2
    P, Q, W = _parts(a, b)
    rng = np.random.default_rng(seed)
    best_score, best = len(a) * thr2, None  # MSAC: the truncated squared residuals, lower is better
    needed, k = iterations, 0
    while k < min(needed, iterations):
        k += 1
        sample = rng.choice(len(a), 3, replace=False)
        for theta in minimal_yaws(a[sample], b[sample]):
            R, t = _pose_of_yaw(theta, P[sample], Q[sample], W[sample])
            residuals = epipolar_sin2(skew(t) @ R, a, b)  # blind to the baseline's sign: chosen below
            value = float(np.minimum(residuals, thr2).sum())
            if value < best_score:
                best_score, best = value, (theta, t)
                needed = iterations_needed(float((residuals < thr2).mean()), 3, 0.9999)
    if best is None:
        return _failed(n_all, reason="too few inliers", solver="upright")
    theta, t = best
    for _ in range(5):  # refine: the inliers, the yaw on them (1-D), the baseline by least squares
        inl = epipolar_sin2(skew(t) @ rotation_about_y(theta), a, b) < thr2
        if inl.sum() < 3:
            break

        def cost(x: float, inl: np.ndarray = inl) -> float:
            R, t = _pose_of_yaw(x, P[inl], Q[inl], W[inl])
            return float(epipolar_sin2(skew(t) @ R, a[inl], b[inl]).sum())

        theta = float(minimize_scalar(cost, bounds=(theta - 0.1, theta + 0.1), method="bounded",
                                      options={"xatol": 1e-7}).x)
        _, t = _pose_of_yaw(theta, P[inl], Q[inl], W[inl])
    R = rotation_about_y(theta)
    t = max((t, -t), key=lambda s: _final_inliers(R, s, a, b, thr2, thr).sum())  # the side the points are on
    best_mask = _final_inliers(R, t, a, b, thr2, thr)
    rotation = level_b.T @ R @ level_a
    translation = unit(level_b.T @ t)
    inliers = np.zeros(n_all, bool)
    inliers[valid[best_mask]] = True
    if inliers.sum() < min_inliers:
        return _failed(n_all, reason="too few inliers", solver="upright")
    if best_mask.any() and math.degrees(float(np.median(_parallax(R, a[best_mask], b[best_mask])))) < max_error_deg:
        # a pure rotation fits any baseline: no upright pose to give (relative_pose's rotation-only model is it)
        return _failed(n_all, reason="too little parallax", solver="upright")
    return RelativePose(rotation, translation, inliers, "ok", {"solver": "upright", "yaw_deg": math.degrees(theta)})
