"""Equirectangular (ERP) geometry: the one convention of the code base (also in the README's "The convention").

Camera frame x right, y down, z forward. Longitude ``theta = atan2(x, z)`` in (-pi, pi], latitude
``phi = asin(y)`` in [-pi/2, pi/2] (positive downwards), bearing
``S = (sin theta cos phi, sin phi, cos theta cos phi)``. Pixel ``u = W (theta / 2pi + 0.5)``,
``v = H (phi / pi + 0.5)``, pixel (i, j) has its centre at (i + 0.5, j + 0.5): this is COLMAP's
``EQUIRECTANGULAR`` camera model. The network grid is ``x_n = theta / pi``, ``y_n = 2 phi / pi``
(``grid_sample(align_corners=False)``); the seam is x_n = +-1.

Every point-wise function takes numpy arrays or torch tensors and returns the same kind.
Image functions (roll, rotation, pinhole / cubemap views) work on numpy HxW[xC] images.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

Array = Any  # numpy.ndarray or torch.Tensor


def _is_torch(a: Array) -> bool:
    return type(a).__module__.startswith("torch")


def _stack(parts: list, a: Array) -> Array:
    if _is_torch(a):
        import torch

        return torch.stack(parts, dim=-1)
    return np.stack(parts, axis=-1)


def _clip(a: Array, lo: float, hi: float) -> Array:
    return a.clamp(lo, hi) if _is_torch(a) else np.clip(a, lo, hi)


def _ns(a: Array):
    """The array namespace (numpy >= 2 or torch) of ``a``; both spell sin, cos, atan2, asin alike."""
    if _is_torch(a):
        import torch

        return torch
    return np


def _as_float(a: Array) -> Array:
    if _is_torch(a):
        return a if a.is_floating_point() else a.double()
    a = np.asarray(a)
    return a if np.issubdtype(a.dtype, np.floating) else a.astype(np.float64)


# --- point-wise conversions ---------------------------------------------------------------


def angles_to_bearing(theta: Array, phi: Array) -> Array:
    """(longitude, latitude) in radians -> unit bearings (..., 3)."""
    xp = _ns(theta)
    cos_phi = xp.cos(phi)
    return _stack([xp.sin(theta) * cos_phi, xp.sin(phi), xp.cos(theta) * cos_phi], theta)


def bearing_to_angles(bearings: Array) -> tuple[Array, Array]:
    """Bearings (..., 3), any positive length -> (theta, phi) in radians."""
    xp = _ns(bearings)
    b = _as_float(bearings)
    x, y, z = b[..., 0], b[..., 1], b[..., 2]
    theta = xp.atan2(x, z)
    phi = xp.asin(_clip(y / xp.sqrt(x * x + y * y + z * z), -1.0, 1.0))
    return theta, phi


def pixel_to_bearing(uv: Array, width: int, height: int) -> Array:
    """ERP pixel coordinates (..., 2), continuous (pixel centres at +0.5) -> unit bearings (..., 3)."""
    uv = _as_float(uv)
    theta = (uv[..., 0] / width - 0.5) * (2.0 * math.pi)
    phi = (uv[..., 1] / height - 0.5) * math.pi
    return angles_to_bearing(theta, phi)


def bearing_to_pixel(bearings: Array, width: int, height: int) -> Array:
    """Bearings (..., 3) -> ERP pixel coordinates (..., 2) with u in (0, W], v in [0, H]."""
    theta, phi = bearing_to_angles(bearings)
    u = width * (theta / (2.0 * math.pi) + 0.5)
    v = height * (phi / math.pi + 0.5)
    return _stack([u, v], u)


def grid_to_bearing(grid: Array) -> Array:
    """Network grid (..., 2) in [-1, 1] (x_n = theta/pi, y_n = 2 phi/pi) -> unit bearings (..., 3)."""
    grid = _as_float(grid)
    return angles_to_bearing(grid[..., 0] * math.pi, grid[..., 1] * (math.pi / 2.0))


def bearing_to_grid(bearings: Array) -> Array:
    """Bearings (..., 3) -> network grid (..., 2)."""
    theta, phi = bearing_to_angles(bearings)
    return _stack([theta / math.pi, phi * (2.0 / math.pi)], theta)


def pixel_to_grid(uv: Array, width: int, height: int) -> Array:
    """ERP pixels (..., 2) -> network grid (..., 2)."""
    uv = _as_float(uv)
    return _stack([2.0 * uv[..., 0] / width - 1.0, 2.0 * uv[..., 1] / height - 1.0], uv[..., 0])


def grid_to_pixel(grid: Array, width: int, height: int) -> Array:
    """Network grid (..., 2) -> ERP pixels (..., 2)."""
    grid = _as_float(grid)
    return _stack([(grid[..., 0] + 1.0) * (width / 2.0), (grid[..., 1] + 1.0) * (height / 2.0)], grid[..., 0])


def wrap_difference(delta: Array, period: float) -> Array:
    """Wrap a horizontal difference into (-period/2, period/2] (seam-aware).

    Use period 2 for network-grid x, 2*pi for longitude, W for pixel columns.
    """
    half = period / 2.0
    return half - ((half - delta) % period)


def unit(v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` (..., 3) scaled to length 1, as float64 (a zero row stays finite: divided by 1e-12)."""
    v = np.asarray(v, dtype=np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def unit_masked(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`unit` for input that may hold unusable rows, with the mask of the rows that are finite with positive
    length; the others become zero rows. For solvers, which must skip such rows: :func:`unit` passes them on (as
    NaN rows, or a zero row as a zero row that looks like data) and says nothing."""
    v = np.asarray(v, dtype=np.float64)
    norm = np.linalg.norm(v, axis=-1)
    valid = np.isfinite(norm) & (norm > 1e-12) & np.all(np.isfinite(v), axis=-1)
    out = np.zeros_like(v)
    out[valid] = v[valid] / norm[valid, None]
    return out, valid


def angle_between(a: Array, b: Array) -> Array:
    """Angle in radians between bearings (..., 3), stable for small and large angles."""
    cross = _cross(a, b)
    return _ns(a).atan2((cross * cross).sum(-1) ** 0.5, (a * b).sum(-1))


def _cross(a: Array, b: Array) -> Array:
    if _is_torch(a):
        import torch

        return torch.linalg.cross(a, b, dim=-1)
    return np.cross(a, b)


def pixel_grid(width: int, height: int) -> np.ndarray:
    """Pixel-centre coordinates (H, W, 2) of an ERP image."""
    u = np.arange(width, dtype=np.float64) + 0.5
    v = np.arange(height, dtype=np.float64) + 0.5
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], axis=-1)


def bearing_grid(width: int, height: int) -> np.ndarray:
    """Unit bearings (H, W, 3) of every pixel centre of an ERP image."""
    return pixel_to_bearing(pixel_grid(width, height), width, height)


# --- rotations --------------------------------------------------------------------------


def rotation_about_y(angle: float) -> np.ndarray:
    """Rotation by ``angle`` radians about the camera's y (down) axis: theta -> theta + angle."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def roll_azimuth(image: np.ndarray, shift_columns: int) -> tuple[np.ndarray, np.ndarray]:
    """Exact azimuth roll of an ERP image (or depth map) by whole columns.

    Column c moves to c + shift_columns (mod W), i.e. every longitude grows by 2 pi shift / W.
    Returns the rolled image and ``R`` (3x3) with ``bearing_new = R @ bearing_old``; update a pose by
    ``cam_from_world_new = R @ cam_from_world_old`` (rotation part; the translation is rotated too).
    """
    width = image.shape[1]
    shift = int(shift_columns) % width
    rolled = np.roll(image, shift, axis=1)
    return rolled, rotation_about_y(2.0 * math.pi * shift / width)


def seam_padded(image: np.ndarray, pad: int) -> np.ndarray:
    """The ERP image with ``pad`` columns of the other side added at both ends (circular across the seam), so a
    detector sees the true neighbourhood of pixels near longitude ±180°; column c of the input is c + pad."""
    pad = min(int(pad), image.shape[1])
    return np.concatenate([image[:, image.shape[1] - pad:], image, image[:, :pad]], axis=1)


def row_solid_angles(height: int) -> np.ndarray:
    """Relative solid angle of each row of an ERP image (cos of its latitude): weights for sphere areas."""
    return np.cos((np.arange(height) + 0.5) / height * math.pi - math.pi / 2)


class ErpSampler:
    """Repeated bilinear (or other) sampling of one ERP image at pixel coordinates (centres at +0.5): the
    image is padded once, u wraps around the seam and v is clamped at the poles."""

    pad = 2

    def __init__(self, image: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> None:
        self.height, self.width = image.shape[:2]
        self.interpolation = interpolation
        padded = np.concatenate([image[:, -self.pad:], image, image[:, :self.pad]], axis=1)
        self.padded = cv2.copyMakeBorder(padded, self.pad, self.pad, 0, 0, cv2.BORDER_REPLICATE)

    def __call__(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The image at columns ``u`` and rows ``v`` (same shape, any float type)."""
        map_x = (np.mod(u, self.width) + (self.pad - 0.5)).astype(np.float32, copy=False)
        map_y = (v + (self.pad - 0.5)).astype(np.float32, copy=False)
        return cv2.remap(self.padded, map_x, map_y, self.interpolation, borderMode=cv2.BORDER_REPLICATE)


def sample_at_pixels(image: np.ndarray, uv: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Sample an ERP image at pixel coordinates (..., 2) (see :class:`ErpSampler`)."""
    return ErpSampler(image, interpolation)(uv[..., 0], uv[..., 1])


def sample_at_bearings(image: np.ndarray, bearings: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Sample an ERP image at bearings (..., 3) with circular padding across the seam."""
    height, width = image.shape[:2]
    return sample_at_pixels(image, bearing_to_pixel(bearings, width, height), interpolation)


def rotate_erp(image: np.ndarray, new_from_old: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Resample an ERP image as seen by the same camera rotated: ``bearing_new = new_from_old @ bearing_old``.

    The pose update is ``cam_from_world_new = new_from_old @ cam_from_world_old``.
    """
    height, width = image.shape[:2]
    new = bearing_grid(width, height)
    old = new @ np.asarray(new_from_old, dtype=np.float64)  # row-vector form of R^T @ b
    return sample_at_bearings(image, old, interpolation)


def look_rotation(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """``erp_from_view`` for a virtual pinhole camera looking at longitude ``yaw`` and latitude ``pitch``
    (radians, pitch positive downwards like phi), rolled by ``roll`` about its optical axis."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    r_yaw = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    r_pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])  # tilts +z towards +y (down)
    r_roll = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return r_yaw @ r_pitch @ r_roll


def pinhole_intrinsics(size: tuple[int, int], fov_deg: float) -> np.ndarray:
    """3x3 K of a pinhole view (width, height) with horizontal field of view ``fov_deg``."""
    width, height = size
    f = 0.5 * width / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def pinhole_view(
    image: np.ndarray,
    erp_from_view: np.ndarray,
    size: tuple[int, int] = (512, 512),
    fov_deg: float = 90.0,
    interpolation: int = cv2.INTER_LINEAR,
) -> tuple[np.ndarray, np.ndarray]:
    """Render a pinhole view (width, height) from an ERP image.

    ``erp_from_view`` rotates view-camera rays into the ERP camera frame (see :func:`look_rotation`).
    Returns the view and its K; the view's pose is ``cam_from_world_view = erp_from_view.T @ cam_from_world_erp``.
    """
    width, height = size
    K = pinhole_intrinsics(size, fov_deg)
    uv = pixel_grid(width, height)
    rays = np.concatenate([uv, np.ones(uv.shape[:2] + (1,))], axis=-1) @ np.linalg.inv(K).T
    rays_erp = rays @ np.asarray(erp_from_view, dtype=np.float64).T
    return sample_at_bearings(image, rays_erp, interpolation), K


CUBE_FACES: dict[str, tuple[float, float]] = {
    "front": (0.0, 0.0),
    "right": (math.pi / 2, 0.0),
    "back": (math.pi, 0.0),
    "left": (-math.pi / 2, 0.0),
    "up": (0.0, -math.pi / 2),
    "down": (0.0, math.pi / 2),
}


def cubemap_views(image: np.ndarray, face_size: int = 512) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Six 90° pinhole faces of an ERP image: name -> (face image, erp_from_view rotation)."""
    faces = {}
    for name, (yaw, pitch) in CUBE_FACES.items():
        rotation = look_rotation(yaw, pitch)
        view, _ = pinhole_view(image, rotation, (face_size, face_size), 90.0)
        faces[name] = (view, rotation)
    return faces
