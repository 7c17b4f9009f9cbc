"""A panorama's gravity direction, from its vertical lines.

Indoors, wall corners and door and window frames are vertical. On the sphere a straight 3D segment lies on a
great circle, and the great circles of vertical segments all pass through the vertical vanishing point (the
nadir), so their normals are perpendicular to gravity. Segments are found by OpenCV's line segment detector on
pinhole views round the horizon (where verticals look straight and nearly upright), their ends turned into
bearings (:mod:`edm_sfm.sphere`, y down); a RANSAC over pairs of normals finds the direction within
``max_tilt_deg`` of the camera's own y axis that most normals are perpendicular to, refined by least squares.

Why: two panoramas seen through a doorway share one small patch of wall, and a free two-view pose from it is
ill-conditioned; on the rendered empty homes the rotation error of such pairs was mostly tilt (5-8°). Levelled by
the true gravity, an upright (yaw + baseline) solver put 11 of 31 such cross-room pairs within 2° and 3°,
against 2 for the free pose (README, "Real 360° captures"). This module gives the gravity without the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from edm_sfm.sphere import look_rotation, pinhole_view, unit

DOWN = np.array([0.0, 1.0, 0.0])  # the camera's own down axis (y down, edm_sfm.sphere)


@dataclass
class GravityOptions:
    views: int = 8  # pinhole views round the horizon ...
    fov_deg: float = 80.0  # ... of this field of view, square, at the panorama's own resolution at the equator
    # (an upsampled view has edges along the ERP's pixel columns, which pass for upright verticals)
    min_length_deg: float = 3.0  # segments at least this long (on the sphere)
    max_tilt_deg: float = 15.0  # gravity within this angle of the camera's y axis
    max_error_deg: float = 0.5  # a segment is vertical when its great circle passes this close to the vanishing point
    min_segments: int = 12  # vertical segments needed, at least
    iterations: int = 500
    seed: int = 0


@dataclass
class Gravity:
    """``down``: the unit direction of gravity in the camera frame; ``tilt_deg``: its angle from the camera's y
    axis; ``segments``: the vertical segments that support it (and ``candidates``: all near-vertical ones)."""

    down: np.ndarray
    tilt_deg: float
    segments: int
    candidates: int


def segment_normals(rgb: np.ndarray, options: GravityOptions) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (N, 3) of the great circles of the line segments seen in views round the horizon, at least
    ``min_length_deg`` long, and their lengths (N,) in degrees."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    detector = cv2.createLineSegmentDetector()
    normals, lengths = [], []
    size = max(64, round(options.fov_deg * gray.shape[1] / 360.0))
    for k in range(options.views):
        erp_from_view = look_rotation(2.0 * math.pi * k / options.views)
        view, K = pinhole_view(gray, erp_from_view, (size, size), options.fov_deg)
        lines = detector.detect(view)[0]
        if lines is None:
            continue
        ends = lines.reshape(-1, 2, 2) + 0.5  # OpenCV's pixel centres are integers, the project's at +0.5
        rays = np.concatenate([ends, np.ones(ends.shape[:2] + (1,))], axis=-1) @ np.linalg.inv(K).T
        rays = unit(rays @ erp_from_view.T)
        cross = np.cross(rays[:, 0], rays[:, 1])
        length = np.degrees(np.arcsin(np.clip(np.linalg.norm(cross, axis=1), 0.0, 1.0)))
        keep = length >= options.min_length_deg
        normals.append(unit(cross[keep]))
        lengths.append(length[keep])
    if not normals:
        return np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(normals), np.concatenate(lengths)


def estimate_gravity(rgb: np.ndarray, options: GravityOptions | None = None) -> Gravity | None:
    """Gravity in the camera frame of the ERP panorama ``rgb`` from its vertical segments, or None when fewer than
    ``min_segments`` support one direction within ``max_tilt_deg`` of its y axis."""
    options = options or GravityOptions()
    normals, lengths = segment_normals(rgb, options)
    # a vertical segment's normal lies within max_tilt of the horizontal plane of the camera
    near = np.abs(normals @ DOWN) <= math.sin(math.radians(options.max_tilt_deg))
    candidates, weights = normals[near], lengths[near]
    if len(candidates) < options.min_segments:
        return None
    rng = np.random.default_rng(options.seed)
    bound = math.sin(math.radians(options.max_error_deg))
    best = np.zeros(len(candidates), bool)
    for _ in range(options.iterations):
        a, b = candidates[rng.choice(len(candidates), 2, replace=False)]
        down = np.cross(a, b)
        norm = np.linalg.norm(down)
        if norm < 0.2:  # two nearly parallel great circles: their crossing is ill-defined
            continue
        down *= math.copysign(1.0 / norm, down[1])
        if down[1] < math.cos(math.radians(options.max_tilt_deg)):
            continue
        inliers = np.abs(candidates @ down) <= bound
        if inliers.sum() > best.sum():
            best = inliers
    if best.sum() < options.min_segments:
        return None
    for _ in range(3):  # least squares, longer segments weighing more: the direction most perpendicular to
        # the inliers' normals, and the inliers again
        weighted = candidates[best] * np.sqrt(weights[best])[:, None]
        down = np.linalg.eigh(weighted.T @ weighted)[1][:, 0]
        down *= math.copysign(1.0, down[1])
        best = np.abs(candidates @ down) <= bound
        if best.sum() < options.min_segments:
            return None
    return Gravity(down, float(np.degrees(np.arccos(np.clip(down[1], -1.0, 1.0)))), int(best.sum()),
                   len(candidates))
