"""A camera-fixed tripod composited onto ERP panoramas: test data for :mod:`edm_sfm.masking`.

The tripod is built in the camera frame (:mod:`edm_sfm.sphere`: y down): a dark hub disc under the camera and three
legs splayed to the floor. Its silhouette is the same pixels in every panorama of a capture, as a real
tripod's is; only its brightness follows each panorama's exposure (``gain``) plus sensor noise.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .. import sphere


def tripod_alpha(width: int, height: int, hub_radius: float = 0.035, hub_depth: float = 0.12,
                 legs: int = 3, leg_radius: float = 0.015, foot_radius: float = 0.75, floor: float = 1.5,
                 first_leg_deg: float = 20.0, supersample: int = 3, tilt: np.ndarray | None = None) -> np.ndarray:
    """Coverage (H, W) float32 in [0, 1] of a tripod under the camera (metres, camera frame, y down): a hub
    disc ``hub_radius`` wide ``hub_depth`` below, ``legs`` legs of radius ``leg_radius`` from just under the
    hub to feet ``foot_radius`` out on the floor ``floor`` below, the first at longitude ``first_leg_deg``;
    ``tilt``: a rotation (3, 3) tripod_from_camera, e.g. a camera levelled by its IMU on a tripod that is not."""
    ss = int(supersample)
    offsets = (np.arange(ss) + 0.5) / ss
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    uu, vv = np.broadcast_arrays(u[..., None, None] + offsets[None, :], v[..., None, None] + offsets[:, None])
    uv = np.stack([uu, vv], -1).reshape(-1, 2)  # (H * W * ss * ss, 2)
    d = sphere.pixel_to_bearing(uv, width, height)  # unit rays (M, 3)
    if tilt is not None:
        d = d @ np.asarray(tilt, np.float64).T
    down = np.maximum(d[:, 1], 1e-9)
    hit = (d[:, 1] > 0) & (np.hypot(d[:, 0], d[:, 2]) * hub_depth / down <= hub_radius)
    for k in range(legs):
        theta = math.radians(first_leg_deg) + 2 * math.pi * k / legs
        top = np.array([0.6 * hub_radius * math.sin(theta), hub_depth * 1.5, 0.6 * hub_radius * math.cos(theta)])
        foot = np.array([foot_radius * math.sin(theta), floor, foot_radius * math.cos(theta)])
        hit |= _ray_segment_distance(d, top, foot) <= leg_radius
    return hit.reshape(height, width, ss * ss).mean(-1).astype(np.float32)


def _ray_segment_distance(d: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Distance from each ray (origin 0, unit directions (M, 3)) to the segment p0-p1."""
    e = p1 - p0
    # closest points: minimise |t d - (p0 + s e)| over t >= 0, s in [0, 1]
    a, b, c = 1.0, d @ e, float(e @ e)
    dp = d @ p0
    ep = float(e @ p0)
    denominator = np.maximum(a * c - b * b, 1e-12)
    s = np.clip((b * dp - a * ep) / denominator, 0.0, 1.0)
    point = p0[None] + s[:, None] * e[None]
    t = np.maximum((d * point).sum(1), 0.0)
    return np.linalg.norm(t[:, None] * d - point, axis=1)


def tripod_detail(width: int, height: int, seed: int = 7) -> np.ndarray:
    """A fixed texture (H, W) float32 around 1 (screws, labels, scuffs: blobs 1-4 px wide, x0.5-x4), the same
    for every call with the same size and seed, so it is camera-fixed and gives the tripod features."""
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(-1.0, 1.0, (max(4, height // 4), max(8, width // 4))).astype(np.float32)
    fine = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    return np.exp2(np.clip(2.0 * fine, -1.0, 2.0)).astype(np.float32)


def composite_tripod(rgb: np.ndarray, alpha: np.ndarray, gain: float = 1.0, noise: float = 0.01,
                     colour: tuple[float, float, float] = (0.07, 0.07, 0.08), detail: bool = False,
                     rng: np.random.Generator | None = None) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 with the tripod of coverage ``alpha`` (H, W) on top: ``colour`` (RGB in [0, 1])
    times ``gain`` (the panorama's exposure), a slight shading towards the pole, with ``detail`` the fixed
    texture of :func:`tripod_detail` (which SIFT matches, as it does a real tripod's), Gaussian noise ``noise``."""
    rng = rng or np.random.default_rng(0)
    height, width = rgb.shape[:2]
    latitude = (np.arange(height) + 0.5) / height * 180.0 - 90.0
    shade = 1.0 + 0.6 * np.clip((latitude - 60.0) / 30.0, 0.0, 1.0)  # the hub's underside a little lighter
    tripod = np.float32(colour)[None, None] * shade[:, None, None].astype(np.float32) * np.float32(gain)
    if detail:
        tripod = tripod * tripod_detail(width, height)[..., None]
    tripod = tripod + rng.standard_normal(rgb.shape).astype(np.float32) * np.float32(noise)
    a = alpha[..., None]
    out = rgb.astype(np.float32) / 255.0 * (1.0 - a) + a * tripod
    return np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
