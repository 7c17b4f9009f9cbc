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

import numpy as np

from ..photometric import WindowNcc, gray, score_peak
from ..sphere import ErpSampler, bearing_grid, bearing_to_grid, bearing_to_pixel, grid_to_bearing, unit


@dataclass
class EpipolarRefinement:
    """A refined warp and how it was obtained, per pixel of A."""

    flow: np.ndarray  # (H, W, 2) network grid in B
    score: np.ndarray  # (H, W) best NCC, -1 where no candidate was scored
    moved: np.ndarray  # (H, W) bool: the match was replaced by the photometric optimum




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
        return EpipolarRefinement(flow.copy(), np.full((height, width), -1.0, np.float32),
                                  np.zeros((height, width), bool))
    epipole = baseline / np.linalg.norm(baseline)
    at_infinity = bearing_grid(width, height) @ rotation.T  # R a, in B's frame
    normal = np.cross(epipole, at_infinity)
    usable = np.linalg.norm(normal, axis=-1) > 1e-6  # not at the epipoles
    normal = unit(normal)
    matched = grid_to_bearing(np.asarray(flow, np.float64))
    on_plane = unit(matched - (matched * normal).sum(-1, keepdims=True) * normal)
    tangent = np.cross(normal, on_plane)  # along the arc, from the epipole towards infinity
    # angles in the epipolar plane, measured from the epipole: the arc is (0, end); the match sits at start
    start = np.arctan2((np.cross(epipole, on_plane) * normal).sum(-1), on_plane @ epipole)
    end = np.arctan2(np.linalg.norm(np.cross(epipole, at_infinity), axis=-1), at_infinity @ epipole)

    sample_b = ErpSampler(gray(rgb_b))
    ncc = WindowNcc(gray(rgb_a), window)
    step = 2.0 * np.pi / width  # one pixel of angle
    offsets = np.arange(-radius, radius + 1)
    scores = np.full((len(offsets), height, width), -np.inf, np.float32)
    for i, k in enumerate(offsets):
        candidate = np.cos(k * step) * on_plane + np.sin(k * step) * tangent
        on_arc = (start + k * step > 0) & (start + k * step < end)
        uv = bearing_to_pixel(candidate.astype(np.float32), width, height)
        scores[i] = np.where(on_arc & usable, ncc(sample_b(uv[..., 0], uv[..., 1])), -np.inf)

    (best,), (shift,), top, inner = score_peak(scores)
    moved = inner & (top >= min_ncc) & (ncc.std >= min_std) & usable
    angle = ((offsets[best] + shift) * step)[..., None]
    refined = np.cos(angle) * on_plane + np.sin(angle) * tangent
    out = np.where(moved[..., None], bearing_to_grid(refined), np.asarray(flow, np.float64))
    score = np.where(np.isfinite(top), top, -1.0).astype(np.float32)
    return EpipolarRefinement(out.astype(np.float32), score, moved)
