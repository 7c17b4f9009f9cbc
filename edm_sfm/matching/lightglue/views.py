"""How a detector trained on perspective photographs sees a panorama: as perspective views, or as the ERP.

``cube``: six pinhole views along the cube axes with a field of view wider than 90° (so every keypoint's
neighbourhood lies inside its view), each owning the directions nearest its axis, so that every direction
of the sphere is detected in exactly one view (no duplicates to remove). ``erp``: the panorama itself,
padded circularly across the seam (:func:`edm_sfm.sphere.seam_padded`). Both give keypoints as ERP pixels
(:mod:`edm_sfm.sphere`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...sphere import CUBE_FACES, bearing_to_pixel, look_rotation, pinhole_intrinsics, pinhole_view, pixel_grid, unit

PROJECTIONS = ("cube", "erp", "twin")


@dataclass
class View:
    """A rendered view: ``image`` (H,W,3), ``erp_from_view`` (3x3), ``K`` (3x3), ``owned`` (H,W) bool:
    the pixels whose keypoints this view reports."""

    image: np.ndarray
    erp_from_view: np.ndarray
    K: np.ndarray
    owned: np.ndarray

    def to_erp_pixels(self, points: np.ndarray, width: int, height: int) -> np.ndarray:
        """View pixels (N,2) (centres at +0.5) -> ERP pixels of a ``width`` x ``height`` panorama."""
        rays = np.c_[points, np.ones(len(points))] @ np.linalg.inv(self.K).T @ self.erp_from_view.T
        return bearing_to_pixel(unit(rays), width, height)


def cube_views(rgb: np.ndarray, fov_deg: float = 100.0, scale: float = 1.0) -> list[View]:
    """Six views of ``fov_deg`` whose centre resolution is ``scale`` times the panorama's at the equator."""
    width = rgb.shape[1]
    focal = scale * width / (2.0 * math.pi)
    size = int(math.ceil(2.0 * focal * math.tan(math.radians(fov_deg) / 2.0)))
    rotations = [look_rotation(yaw, pitch) for yaw, pitch in CUBE_FACES.values()]
    axes = np.stack([r[:, 2] for r in rotations])  # each view's optical axis in the ERP frame
    K = pinhole_intrinsics((size, size), fov_deg)
    uv = pixel_grid(size, size)
    rays = np.concatenate([uv, np.ones(uv.shape[:2] + (1,))], axis=-1) @ np.linalg.inv(K).T
    views = []
    for index, rotation in enumerate(rotations):
        image, _ = pinhole_view(rgb, rotation, (size, size), fov_deg)
        nearest = np.argmax((rays @ rotation.T) @ axes.T, axis=-1)
        views.append(View(image, rotation, K, nearest == index))
    return views
