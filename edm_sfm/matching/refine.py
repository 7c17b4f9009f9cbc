"""Photometric refinement of a dense warp in 2-D (poses unknown): every match of A's pixels in B moves to
the best NCC of A's window within ±``radius`` pixels, with a sub-pixel parabola fit (``photometric.py``).

A dense network's matches are off by a few pixels in smooth, structured ways (its coarse-to-fine warp);
correlating A's windows against B around the warp pulls the textured ones back to the pixel. A match moves
only when its best score is high, a true peak (not on the search border), and A's window has texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..photometric import WindowNcc, gray, score_peak
from ..sphere import ErpSampler, grid_to_pixel, pixel_to_grid


@dataclass
class WarpRefinement:
    """A refined warp, per pixel of A."""

    flow: np.ndarray  # (H, W, 2) network grid in B
    score: np.ndarray  # (H, W) best NCC
    moved: np.ndarray  # (H, W) bool: the match was replaced by the photometric optimum


def refine_warp(flow: np.ndarray, rgb_a: np.ndarray, rgb_b: np.ndarray, radius: int = 4, window: int = 9,
                min_ncc: float = 0.6, min_std: float = 0.01) -> WarpRefinement:
    """Refine ``flow`` (H, W, 2): for A's pixel centres, network-grid coordinates in B; both images at
    (H, W). ``min_std``: grey-level standard deviation (0-1) that A's window needs to be trusted."""
    height, width = flow.shape[:2]
    if rgb_a.shape[:2] != (height, width) or rgb_b.shape[:2] != (height, width):
        raise ValueError(f"images {rgb_a.shape[:2]} / {rgb_b.shape[:2]} differ from the warp's size {(height, width)}")
    matched = grid_to_pixel(np.asarray(flow, np.float64), width, height)
    sample_b = ErpSampler(gray(rgb_b))
    ncc = WindowNcc(gray(rgb_a), window)
    u, v = matched[..., 0].astype(np.float32), matched[..., 1].astype(np.float32)
    steps = np.arange(-radius, radius + 1)
    scores = np.empty((len(steps), len(steps), height, width), np.float32)
    for i, dy in enumerate(steps):
        for j, dx in enumerate(steps):
            scores[i, j] = ncc(sample_b(u + np.float32(dx), v + np.float32(dy)))
    (row, col), (sub_y, sub_x), top, inner = score_peak(scores)
    moved = inner & (top >= min_ncc) & (ncc.std >= min_std)
    shift = np.stack([steps[col] + sub_x, steps[row] + sub_y], -1)
    refined = matched + shift
    refined[..., 0] = np.mod(refined[..., 0], width)
    refined[..., 1] = np.clip(refined[..., 1], 0.0, height)
    out = np.where(moved[..., None], pixel_to_grid(refined, width, height), np.asarray(flow, np.float64))
    return WarpRefinement(out.astype(np.float32), top.astype(np.float32), moved)
