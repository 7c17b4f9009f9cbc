"""Depth for every pixel of panorama A from a dense warp A -> B and the known relative pose.

Each pixel's bearing in A and its matched bearing in B are triangulated on rays (midpoint, valid all
around the sphere); a depth is kept where the match is certain, both depths are positive, the rays
meet at a useful angle, and the point reprojects onto both bearings within an angular tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry import triangulate_midpoint
from ..geometry.poses import camera_center
from ..sphere import angle_between, bearing_grid, grid_to_bearing


@dataclass
class PairDepth:
    """Depth of A's pixels from one pair: metres (model units) along A's rays, 0 where rejected."""

    depth: np.ndarray  # (H, W) float32
    confidence: np.ndarray  # (H, W) float32 in [0, 1], 0 where rejected
    angle_deg: np.ndarray  # (H, W) float32 triangulation angle

    @property
    def valid(self) -> np.ndarray:
        return self.depth > 0


def depth_from_warp(
    flow: np.ndarray,
    certainty: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    min_certainty: float = 0.5,
    min_angle_deg: float = 1.0,
    max_error_deg: float = 0.5,
) -> PairDepth:
    """Triangulate a dense warp.

    ``flow`` (H, W, 2): for every pixel centre of A, the network-grid coordinate of its match in B
    (:mod:`edm_sfm.sphere`); ``certainty`` (H, W) in [0, 1]; ``rotation``, ``translation``: cam_b_from_cam_a.
    """
    height, width = certainty.shape
    bearings_a = bearing_grid(width, height).reshape(-1, 3)
    bearings_b = grid_to_bearing(np.asarray(flow, dtype=np.float64)).reshape(-1, 3)
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    points_a, depth_a, depth_b = triangulate_midpoint(bearings_a, bearings_b, rotation, translation)
    ok = np.isfinite(points_a).all(axis=1) & (depth_a > 0) & (depth_b > 0)
    points_a = np.where(ok[:, None], points_a, 1.0)  # placeholders keep the arithmetic finite
    points_b = points_a @ rotation.T + translation
    centre_b = camera_center(rotation, translation)
    angle = angle_between(points_a, points_a - centre_b)  # the rays' angle at the point
    error = np.maximum(angle_between(points_a, bearings_a), angle_between(points_b, bearings_b))
    keep = (
        ok
        & (np.asarray(certainty).reshape(-1) >= min_certainty)
        & (angle >= math.radians(min_angle_deg))
        & (error <= math.radians(max_error_deg))
    )
    depth = np.where(keep, np.linalg.norm(points_a, axis=1), 0.0)
    confidence = np.where(keep, np.asarray(certainty).reshape(-1), 0.0)
    shape = (height, width)
    return PairDepth(
        depth.reshape(shape).astype(np.float32),
        confidence.reshape(shape).astype(np.float32),
        np.degrees(angle).reshape(shape).astype(np.float32),
    )
