"""Camera effects of a consumer dual-fisheye 360° camera (Ricoh Theta-like) on rendered ERP panoramas.

A :class:`Rig` holds what is fixed for one capture (one scene): the tripod at the nadir (a dark hub and three
legs, fixed to the camera, so at the same pixels in every panorama), the lenses' vignetting (darkening towards
the two lens borders at longitudes +-90°, where the front lens, centred at longitude 0, meets the back one,
centred at 180°), the back lens's small gain / colour offset and the faint stitching seam along those borders.
:func:`apply` then adds what changes between panoramas: exposure, white balance, sensor noise, slight blur and
JPEG compression. All in the camera frame of :mod:`edm_sfm.sphere` (y down: the nadir is the bottom row).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from edm_sfm import sphere
from edm_sfm.data import textures as tx

TRIPOD_DEG = (15.0, 25.0)  # how far from the nadir the tripod's legs reach
SEAM_LONGITUDES_DEG = (-90.0, 90.0)


@dataclass
class Rig:
    """Per-capture camera effects for panoramas of ``width`` x ``height``: ``tripod_alpha`` (H, W) coverage in
    [0, 1] and ``tripod_rgb`` (H, W, 3) its colour (None without a tripod), ``lens_gain`` (H, W, 3) vignetting x
    the back lens's gain, feathered across the seam."""

    width: int
    height: int
    tripod_alpha: np.ndarray | None
    tripod_rgb: np.ndarray | None
    lens_gain: np.ndarray


def _angles(width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel: angle from the nadir (rad), azimuth about it (rad) and angle from the nearer lens axis (rad)."""
    b = sphere.bearing_grid(width, height).astype(np.float32)
    from_nadir = np.arccos(np.clip(b[..., 1], -1.0, 1.0))
    azimuth = np.arctan2(b[..., 2], b[..., 0])
    from_axis = np.arccos(np.clip(np.abs(b[..., 2]), 0.0, 1.0))  # lenses look along +z and -z
    return from_nadir, azimuth, from_axis


def tripod(width: int, height: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A tripod seen from the camera on top of it: a dark hub around the nadir (6-11° radius) and three legs
    reaching 15-25° from it. Returns (alpha (H, W) float32 with a soft 1-px edge, colour (H, W, 3) float32)."""
    from_nadir, azimuth, _ = _angles(width, height)
    hub = math.radians(rng.uniform(6.0, 11.0))
    reach = math.radians(rng.uniform(*TRIPOD_DEG))
    first = rng.uniform(-math.pi, math.pi)
    legs = first + np.array([0.0, 2 * math.pi / 3, 4 * math.pi / 3]) + rng.uniform(-0.15, 0.15, 3)
    half_width = math.radians(rng.uniform(1.6, 2.6))  # angular half-width of a leg near the hub
    wobble = 1.0 + 0.06 * np.sin(3 * azimuth + rng.uniform(0, 2 * math.pi))
    inside = np.clip((hub * wobble - from_nadir) / (math.pi / height) + 0.5, 0.0, 1.0)
    for leg in legs:
        d = np.angle(np.exp(1j * (azimuth - leg)))  # wrapped azimuth difference
        across = np.abs(d) * np.sin(from_nadir)  # ~ angular distance from the leg's great circle
        taper = half_width * np.clip(1.0 - 0.5 * (from_nadir - hub) / max(reach - hub, 1e-3), 0.3, 1.0)
        on = (from_nadir < reach) & (np.abs(d) < math.pi / 2)
        edge = np.clip((taper - across) / (math.pi / height) + 0.5, 0.0, 1.0)
        end = np.clip((reach - from_nadir) / (math.pi / height) + 0.5, 0.0, 1.0)
        inside = np.maximum(inside, np.where(on, edge * end, 0.0))
    alpha = cv2.GaussianBlur(inside.astype(np.float32), (0, 0), 0.6)
    base = rng.uniform(0.04, 0.09)
    shade = base * (1.0 + 0.8 * np.clip(from_nadir / reach, 0.0, 1.0) ** 2)  # lighter towards the rim
    rgb = (shade[..., None] * rng.uniform(0.9, 1.1, 3)).astype(np.float32)
    return alpha, rgb


def make_rig(width: int, height: int, rng: np.random.Generator, with_tripod: bool = True) -> Rig:
    """The fixed effects of one capture: tripod (unless ``with_tripod`` is False), vignetting (gain 0.65-0.85 at
    the lens borders), the back lens's gain (+-4 %, per channel +-2 %) feathered over +-1.5° of the seam, and a
    faint seam line (2-5 % darker, about a pixel wide)."""
    _, _, from_axis = _angles(width, height)
    border = rng.uniform(0.65, 0.85)
    vignette = 1.0 - (1.0 - border) * (from_axis / (math.pi / 2)) ** 2.5
    b = sphere.bearing_grid(width, height).astype(np.float32)
    feather = math.radians(1.5)
    signed = np.arcsin(np.clip(-b[..., 2], -1.0, 1.0))  # > 0 on the back lens's side of the seam plane
    back = np.clip(0.5 + signed / (2 * feather), 0.0, 1.0)[..., None]
    back_gain = rng.uniform(0.96, 1.04) * rng.uniform(0.98, 1.02, 3).astype(np.float32)
    gain = vignette[..., None] * (1.0 + back * (back_gain - 1.0))
    line = np.exp(-0.5 * (np.abs(signed) / (math.pi / height)) ** 2)  # ~1 px Gaussian across the seam
    gain *= (1.0 - rng.uniform(0.02, 0.05) * line)[..., None]
    alpha, colour = tripod(width, height, rng) if with_tripod else (None, None)
    return Rig(width, height, alpha, colour, gain.astype(np.float32))


def apply(rgb: np.ndarray, rig: Rig, rng: np.random.Generator, augment: bool = True) -> np.ndarray:
    """One panorama through the camera: float RGB (H, W, 3) in [0, 1] (the rendered scene, values may exceed
    the sensor's range after exposure) -> uint8. The tripod is always composited when the rig has one; with
    ``augment`` also vignetting and seam, exposure (x0.6-1.6), white balance (+-8 % a channel), signal-dependent
    noise (0.5-2 %), a slight blur and JPEG (quality 70-92)."""
    out = rgb.astype(np.float32)
    if rig.tripod_alpha is not None:
        a = rig.tripod_alpha[..., None]
        out = out * (1.0 - a) + a * rig.tripod_rgb
    if not augment:
        return tx.to_uint8(np.clip(out, 0.0, 1.0))
    out = out * rig.lens_gain
    exposure = math.exp(rng.uniform(math.log(0.6), math.log(1.6)))
    out = out * (exposure * rng.uniform(0.92, 1.08, 3)).astype(np.float32)
    out = np.clip(out, 0.0, 1.0)  # the sensor saturates: sunlit and window pixels blow out
    sigma = rng.uniform(0.005, 0.02)
    out = out + rng.standard_normal(out.shape, dtype=np.float32) * np.float32(sigma) * np.sqrt(np.clip(out, 0.02, 1.0))
    out = cv2.GaussianBlur(np.clip(out, 0.0, 1.0), (0, 0), rng.uniform(0.3, 0.6) * rig.width / 2048)
    bgr = cv2.cvtColor(tx.to_uint8(out), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(70, 93))])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
