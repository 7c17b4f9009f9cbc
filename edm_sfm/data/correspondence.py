"""Ground-truth dense correspondences of ERP pairs from depth and poses (the paper's certainty rule).

Pixel (i, j) of A is lifted along its bearing by its depth (metres along the ray), moved into B's camera
frame and projected: its match is the network-grid coordinate (:mod:`edm_sfm.sphere`) of that bearing in B. It is
*certain* where A and B both have depth and B sees the same surface there:
``|D_A->B - D_B| / D_B < 0.05`` with ``D_A->B`` the lifted point's distance from B and ``D_B`` B's depth at
the projection (nearest pixel).

Overlap of A in B: the fraction of A's valid-depth pixels (depth > 0) whose match is certain. The overlap of a
pair is the **minimum** of the two directions (a pair is only as good as its weaker side); see :func:`overlap`.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from edm_sfm import sphere
from edm_sfm.geometry.poses import relative_motion

DEPTH_TOLERANCE = 0.05  # relative depth consistency of the paper


@functools.lru_cache(maxsize=8)
def _grids(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Cached float32 unit bearings (H, W, 3) and network-grid coordinates (H, W, 2) of the pixel centres."""
    bearings = sphere.bearing_grid(width, height).astype(np.float32)
    grid = sphere.pixel_to_grid(sphere.pixel_grid(width, height), width, height).astype(np.float32)
    bearings.setflags(write=False)
    grid.setflags(write=False)
    return bearings, grid


def _sample_nearest(image: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Nearest-pixel lookup of an ERP image (H, W) at network-grid coordinates (..., 2), wrapping in azimuth."""
    height, width = image.shape[:2]
    col = np.floor((grid[..., 0] + 1.0) * (width / 2.0)).astype(np.int64) % width
    row = np.clip(np.floor((grid[..., 1] + 1.0) * (height / 2.0)).astype(np.int64), 0, height - 1)
    return image[row, col]


def gt_warp(depth_a: np.ndarray, depth_b: np.ndarray, cam_a_from_world: Any, cam_b_from_world: Any,
            tolerance: float = DEPTH_TOLERANCE) -> tuple[np.ndarray, np.ndarray]:
    """Dense ground truth A -> B.

    ``depth_a`` (H, W) and ``depth_b`` (H', W') are metres along the ray (0 = no surface); poses are
    cam_from_world (any form of :func:`edm_sfm.geometry.poses.as_rt`). Returns ``flow_a_in_b`` float32
    (H, W, 2): the network-grid coordinate in B of every pixel centre of A (where A has no depth: the pixel's own
    grid coordinate, a finite placeholder), and ``certainty`` bool (H, W) by the depth-consistency rule.
    """
    depth_a = np.asarray(depth_a, np.float32)
    depth_b = np.asarray(depth_b, np.float32)
    height, width = depth_a.shape
    R, t = relative_motion(cam_a_from_world, cam_b_from_world)
    bearings, own = _grids(width, height)
    points_b = (bearings * depth_a[..., None]) @ R.T.astype(np.float32) + t.astype(np.float32)
    valid_a = depth_a > 0
    with np.errstate(invalid="ignore"):  # depth 0 under a pure rotation: a point at B's centre, no direction
        grid_b = sphere.bearing_to_grid(points_b).astype(np.float32)
    grid_b = np.where(valid_a[..., None], grid_b, own)  # no surface: a finite stand-in
    range_b = np.linalg.norm(points_b, axis=-1)
    sampled = _sample_nearest(depth_b, grid_b)
    with np.errstate(divide="ignore", invalid="ignore"):
        certain = valid_a & (sampled > 0) & (np.abs(range_b - sampled) < tolerance * sampled)
    return grid_b.astype(np.float32), certain


def overlap_one_way(depth_a: np.ndarray, depth_b: np.ndarray, cam_a_from_world: Any, cam_b_from_world: Any) -> float:
    """Fraction of A's valid-depth pixels whose GT match in B is certain (0 if A has no depth)."""
    _, certain = gt_warp(depth_a, depth_b, cam_a_from_world, cam_b_from_world)
    valid = int((np.asarray(depth_a) > 0).sum())
    return float(certain.sum()) / valid if valid else 0.0


def overlap(depth_a: np.ndarray, depth_b: np.ndarray, cam_a_from_world: Any, cam_b_from_world: Any,
            reduce: str = "min") -> float:
    """Overlap of a pair: ``min`` (default) or ``mean`` of :func:`overlap_one_way` A->B and B->A."""
    ab = overlap_one_way(depth_a, depth_b, cam_a_from_world, cam_b_from_world)
    ba = overlap_one_way(depth_b, depth_a, cam_b_from_world, cam_a_from_world)
    if reduce == "min":
        return min(ab, ba)
    if reduce == "mean":
        return 0.5 * (ab + ba)
    raise ValueError(f"reduce must be 'min' or 'mean', not {reduce!r}")


def warp_image(image_b: np.ndarray, flow_a_in_b: np.ndarray) -> np.ndarray:
    """Bilinearly sample image B (H', W'[, C]) at A's matches (H, W, 2) (network grid), wrapping in azimuth."""
    import cv2

    height, width = image_b.shape[:2]
    pad = 2
    padded = np.concatenate([image_b[:, -pad:], image_b, image_b[:, :pad]], axis=1)
    uv = sphere.grid_to_pixel(flow_a_in_b, width, height)
    map_x = (uv[..., 0] - 0.5 + pad).astype(np.float32)
    map_y = (uv[..., 1] - 0.5).astype(np.float32)
    return cv2.remap(np.ascontiguousarray(padded), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
