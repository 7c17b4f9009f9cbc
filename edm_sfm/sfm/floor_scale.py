"""The length of a baseline that no 3D point of the model fixes, from the height of the camera above the floor.

A panorama joined to the model by a single verified pair whose matches land where the model has no points (the
end of a chain of panoramas, a small room seen through one doorway) has a rotation and a baseline direction but
no baseline length: the two-view pose is known only up to scale. A 360° camera on a tripod stays at about the
same height above the floor through a capture (the data engine draws it within +-5 cm a view), and the floor is
in every panorama's lower half. So the pair's floor matches, triangulated at unit baseline, give the camera's height in
baseline units, the model's floor points give it in the model's units, and their ratio is the baseline's
length. Cameras are taken as roughly upright (their y axis, which points down, within ``max_tilt_deg`` of the
floor's normal), as tripod captures and levelled panoramas are.

Furniture can pass for the floor, so a plane with many of the points seen below lying under it is no candidate
(the floor is the lowest surface). On the six Replica 360 depth maps (real scanned rooms, 400 random depth points a
trial, 20 trials each) the fit finds the dominant lowest surface within 4 mm in four and abstains in office_0 and
room_1; without that rule it once took a surface at 0.67 m for room_1's floor (57 of its 131 points seen below lay
under that plane). The rendered empty homes it was measured on have no furniture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .tracks import Poses, Tracks


@dataclass
class FloorOptions:
    max_nadir_deg: float = 60.0  # floor points: seen within this angle of straight down
    max_tilt_deg: float = 15.0  # the fitted floor's normal within this angle of the camera's down axis
    tolerance: float = 0.03  # a floor point lies within this fraction of the height from the plane
    min_points: int = 8  # floor points on the plane, at least (and half of those seen below)
    max_under: float = 0.15  # a plane with more than this fraction of the points seen below under it is not the floor
    iterations: int = 200  # RANSAC samples of three points
    seed: int = 0


def floor_height(points: np.ndarray, options: FloorOptions) -> float | None:
    """The distance from the camera (the origin) to the floor plane fitted to ``points`` (N, 3) in its frame
    (y down): a 3-point RANSAC among the points seen within ``max_nadir_deg`` of down, a plane whose normal is
    within ``max_tilt_deg`` of the y axis, refitted on its inliers. The floor is the lowest surface, so a plane
    with more than ``max_under`` of those points beyond it (a table top, a bed) is no candidate. None with too
    few points on it."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[np.isfinite(points).all(axis=1)]
    norms = np.linalg.norm(points, axis=1)
    below = points[(norms > 0) & (points[:, 1] > math.cos(math.radians(options.max_nadir_deg)) * norms)]
    if len(below) < options.min_points:
        return None
    rng = np.random.default_rng(options.seed)
    rough = float(np.median(below[:, 1]))
    best = np.zeros(len(below), bool)
    for _ in range(options.iterations):
        a, b, c = below[rng.choice(len(below), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        length = np.linalg.norm(normal)
        if length == 0 or abs(normal[1]) / length < math.cos(math.radians(options.max_tilt_deg)):
            continue
        normal *= math.copysign(1.0 / length, normal[1])  # pointing down, away from the camera
        offset = (below - a) @ normal
        inliers = np.abs(offset) <= options.tolerance * rough
        if inliers.sum() > best.sum() and (offset > options.tolerance * rough).mean() <= options.max_under:
            best = inliers
    if best.sum() < max(options.min_points, 0.5 * len(below)):
        return None
    on = below[best]
    centre = on.mean(axis=0)
    normal = np.linalg.svd(on - centre)[2][-1]  # the least-squares plane through the inliers
    return float(abs(centre @ normal))


def model_camera_height(tracks: Tracks, poses: Poses, options: FloorOptions) -> float | None:
    """The median over posed images of :func:`floor_height` of the model's points each one observes (its own
    frame); None when no image has a floor."""
    valid = tracks.valid_tracks()
    heights = []
    for image, (rotation, translation) in poses.items():
        rows = (tracks.image == image) & tracks.active & valid[tracks.track]
        if rows.sum() < options.min_points:
            continue
        seen = tracks.points[tracks.track[rows]] @ np.asarray(rotation).T + np.asarray(translation)
        height = floor_height(seen, options)
        if height is not None:
            heights.append(height)
    return float(np.median(heights)) if heights else None
