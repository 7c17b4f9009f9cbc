"""Refine a dense warp along the epipolar circles of known poses, by photometric similarity (NCC).

With the relative pose known, the match in B of A's pixel with bearing a lies on the great-circle arc from
the epipole t̂ (A's centre seen from B) to R a (the point at infinity). The network's match is projected
onto that arc and slid along it, ±``radius`` pixels in steps of one pixel, to where a window of A best
correlates (zero-mean NCC) with B resampled at the candidates (the plane-sweep approximation: the window's
pixels move together); a parabola through the best score and its neighbours gives the sub-pixel position.
Only pixels with a distinct, high score are moved; the others keep the network's match untouched, so the
triangulation's filters still judge them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..sphere import bearing_grid, bearing_to_grid, grid_to_bearing, sample_at_bearings


@dataclass
class EpipolarRefinement:
    """A refined warp and how it was obtained, per pixel of A."""

    flow: np.ndarray  # (H, W, 2) network grid in B
    score: np.ndarray  # (H, W) best NCC, -1 where no candidate was scored
    moved: np.ndarray  # (H, W) bool: the match was replaced by the photometric optimum


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _box(image: np.ndarray, window: int) -> np.ndarray:
    """Mean over a window x window box, wrapping across the ERP seam (reflecting at the poles)."""
    pad = window // 2
    padded = np.concatenate([image[:, -pad:], image, image[:, :pad]], axis=1)
    mean = cv2.boxFilter(padded, -1, (window, window), borderType=cv2.BORDER_REFLECT)
    return mean[:, pad:pad + image.shape[1]]


def _gray(rgb: np.ndarray) -> np.ndarray:
    image = np.asarray(rgb, dtype=np.float32)
    image = image / 255.0 if rgb.dtype == np.uint8 else image
    return image @ np.array([0.299, 0.587, 0.114], np.float32) if image.ndim == 3 else image


def refine_along_epipolar(
    flow: np.ndarray,
    rgb_a: np.ndarray,
    rgb_b: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    radius: int = 8,
    window: int = 7,
    min_ncc: float = 0.6,
    min_std: float = 0.01,
) -> EpipolarRefinement:
    """Slide every match of ``flow`` (A's pixel centres -> network grid in B) along its epipolar arc.

    ``rgb_a``/``rgb_b``: the two panoramas at the warp's size; ``rotation``/``translation``: cam_b_from_cam_a.
    A match moves when the best NCC reaches ``min_ncc``, beats both ends of the search (a peak, not a slope),
    and A's window has a grey-level standard deviation of at least ``min_std`` (texture to correlate).
    """
    height, width = flow.shape[:2]
    if rgb_a.shape[:2] != (height, width) or rgb_b.shape[:2] != (height, width):
        raise ValueError(f"images {rgb_a.shape[:2]} / {rgb_b.shape[:2]} differ from the warp's size {(height, width)}")
    rotation = np.asarray(rotation, np.float64)
    baseline = np.asarray(translation, np.float64)
    if np.linalg.norm(baseline) < 1e-12:
        return EpipolarRefinement(flow.copy(), np.full((height, width), -1.0, np.float32), np.zeros((height, width), bool))
    epipole = baseline / np.linalg.norm(baseline)
    at_infinity = bearing_grid(width, height) @ rotation.T  # R a, in B's frame
    normal = np.cross(epipole, at_infinity)
    usable = np.linalg.norm(normal, axis=-1) > 1e-6  # not at the epipoles
    normal = _unit(normal)
    matched = grid_to_bearing(np.asarray(flow, np.float64))
    on_plane = _unit(matched - (matched * normal).sum(-1, keepdims=True) * normal)
    tangent = np.cross(normal, on_plane)  # along the arc, from the epipole towards infinity
    # angles in the epipolar plane, measured from the epipole: the arc is (0, end); the match sits at start
    start = np.arctan2((np.cross(epipole, on_plane) * normal).sum(-1), on_plane @ epipole)
    end = np.arctan2(np.linalg.norm(np.cross(epipole, at_infinity), axis=-1), at_infinity @ epipole)

    gray_a, gray_b = _gray(rgb_a), _gray(rgb_b)
    mean_a = _box(gray_a, window)
    std_a = np.sqrt(np.maximum(_box(gray_a * gray_a, window) - mean_a ** 2, 0.0))
    step = 2.0 * np.pi / width  # one pixel of angle
    offsets = np.arange(-radius, radius + 1)
    scores = np.full((len(offsets), height, width), -np.inf, np.float32)
    for i, k in enumerate(offsets):
        candidate = np.cos(k * step) * on_plane + np.sin(k * step) * tangent
        on_arc = (start + k * step > 0) & (start + k * step < end)
        warped = sample_at_bearings(gray_b, candidate.astype(np.float32))
        mean_w = _box(warped, window)
        var_w = np.maximum(_box(warped * warped, window) - mean_w ** 2, 0.0)
        cov = _box(gray_a * warped, window) - mean_a * mean_w
        ncc = cov / np.sqrt(std_a ** 2 * var_w + 1e-8)
        scores[i] = np.where(on_arc & usable, ncc, -np.inf)

    best = scores.argmax(0)
    rows, cols = np.indices((height, width))
    top = scores[best, rows, cols]
    inner = (best > 0) & (best < len(offsets) - 1)
    left = scores[np.clip(best - 1, 0, None), rows, cols]
    right = scores[np.clip(best + 1, None, len(offsets) - 1), rows, cols]
    with np.errstate(invalid="ignore", divide="ignore"):  # -inf scores off the arc
        curvature = left - 2.0 * top + right
        shift = np.where(inner & np.isfinite(curvature) & (curvature < 0), 0.5 * (left - right) / curvature, 0.0)
    shift = np.clip(np.nan_to_num(shift), -0.5, 0.5)
    moved = inner & (top >= min_ncc) & (std_a >= min_std) & usable
    angle = ((offsets[best] + shift) * step)[..., None]
    refined = np.cos(angle) * on_plane + np.sin(angle) * tangent
    out = np.where(moved[..., None], bearing_to_grid(refined), np.asarray(flow, np.float64))
    score = np.where(np.isfinite(top), top, -1.0).astype(np.float32)
    return EpipolarRefinement(out.astype(np.float32), score, moved)
