"""Photometric refinement of sparse matches: each match in B moves to the best normalised cross-correlation
with A's window, searched in a square around it (poses unknown, so in 2-D, not along epipolar arcs).

A dense network's matches are off by a few pixels in smooth, structured ways (its coarse-to-fine warp);
correlating a window of A against B around each match pulls textured matches back to the pixel, with a
sub-pixel parabola fit. The search runs on the panoramas resized to ``width`` (ERP, seam-wrapped), and a
match moves only when its best score is high and a true peak (not on the search border).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class RefinedMatches:
    points_b: np.ndarray  # (N, 2) ERP pixels in B, at B's input size
    score: np.ndarray  # (N,) best NCC (-1 where not searched)
    moved: np.ndarray  # (N,) bool


def _gray(rgb: np.ndarray, width: int) -> tuple[np.ndarray, float]:
    """Float grey image at ``width`` (never upsampled) and the factor from input pixels to it."""
    image = np.asarray(rgb)
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    gray = gray.astype(np.float32)
    scale = min(1.0, width / gray.shape[1])
    if scale < 1.0:
        gray = cv2.resize(gray, (round(gray.shape[1] * scale), round(gray.shape[0] * scale)),
                          interpolation=cv2.INTER_AREA)
    return gray, gray.shape[1] / image.shape[1]


def _wrap(gray: np.ndarray, margin: int) -> np.ndarray:
    return np.concatenate([gray[:, -margin:], gray, gray[:, :margin]], axis=1)


def _parabola(left: float, centre: float, right: float) -> float:
    curvature = left - 2.0 * centre + right
    return float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5)) if curvature < 0 else 0.0


def refine_matches(rgb_a: np.ndarray, rgb_b: np.ndarray, points_a: np.ndarray, points_b: np.ndarray,
                   radius: int = 4, window: int = 9, width: int = 640, min_ncc: float = 0.7,
                   min_std: float = 2.0) -> RefinedMatches:
    """Refine ``points_b`` (N, 2; ERP pixels of B, pixel centres at +0.5) of matches ``points_a`` -> B.

    ``radius``: search half-size in pixels at ``width``; ``window``: the correlation window (odd);
    ``min_std``: grey-level standard deviation (0-255) A's window needs to be trusted.
    """
    points_a = np.asarray(points_a, np.float64).reshape(-1, 2)
    points_b = np.asarray(points_b, np.float64).reshape(-1, 2)
    gray_a, scale_a = _gray(rgb_a, width)
    gray_b, scale_b = _gray(rgb_b, width)
    margin = radius + window
    padded_a, padded_b = _wrap(gray_a, margin), _wrap(gray_b, margin)
    # ERP pixel coordinates (centres at +0.5) -> padded array coordinates (centres at integers)
    at_a = points_a * scale_a - 0.5 + [margin, 0]
    at_b = points_b * scale_b - 0.5 + [margin, 0]
    at_a[:, 0] = np.mod(at_a[:, 0] - margin, gray_a.shape[1]) + margin
    at_b[:, 0] = np.mod(at_b[:, 0] - margin, gray_b.shape[1]) + margin
    out, score = points_b.copy(), np.full(len(points_b), -1.0)
    moved = np.zeros(len(points_b), bool)
    side = window + 2 * radius
    for i, ((xa, ya), (xb, yb)) in enumerate(zip(at_a, at_b)):
        template = cv2.getRectSubPix(padded_a, (window, window), (float(xa), float(ya)))
        if template.std() < min_std:
            continue
        region = cv2.getRectSubPix(padded_b, (side, side), (float(xb), float(yb)))
        ncc = cv2.matchTemplate(region, template, cv2.TM_CCOEFF_NORMED)
        row, col = np.unravel_index(int(ncc.argmax()), ncc.shape)
        score[i] = ncc[row, col]
        if score[i] < min_ncc or not (0 < row < 2 * radius and 0 < col < 2 * radius):
            continue
        dx = col - radius + _parabola(ncc[row, col - 1], ncc[row, col], ncc[row, col + 1])
        dy = row - radius + _parabola(ncc[row - 1, col], ncc[row, col], ncc[row + 1, col])
        out[i] = points_b[i] + np.array([dx, dy]) / scale_b
        moved[i] = True
    height_b, width_b = np.asarray(rgb_b).shape[:2]
    out[moved, 0] = np.mod(out[moved, 0], width_b)
    out[moved, 1] = np.clip(out[moved, 1], 0.0, height_b)
    return RefinedMatches(out, score, moved)
