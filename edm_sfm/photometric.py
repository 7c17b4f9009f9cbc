"""Zero-mean normalised cross-correlation (NCC) of ERP image windows: the shared primitive of the
photometric match refinements (``matching/refine.py`` in 2-D, ``dense/epipolar.py`` along epipolar arcs).

Scores are computed for whole images at once, plane-sweep style: a candidate warp resamples B at every
pixel of A, and the NCC of A's window with the resampled window is taken with box filters (the window's
pixels move together, right where the warp is smooth). Windows wrap across the seam.
"""

from __future__ import annotations

import cv2
import numpy as np


def gray(rgb: np.ndarray) -> np.ndarray:
    """Float32 grey levels in [0, 1] of an RGB (uint8 or float) or grey image."""
    image = np.asarray(rgb, dtype=np.float32)
    image = image / 255.0 if np.asarray(rgb).dtype == np.uint8 else image
    return image @ np.array([0.299, 0.587, 0.114], np.float32) if image.ndim == 3 else image


def box_mean(image: np.ndarray, window: int) -> np.ndarray:
    """Mean over a window x window box, wrapping across the ERP seam (reflecting at the poles)."""
    pad = window // 2
    padded = np.concatenate([image[:, -pad:], image, image[:, :pad]], axis=1)
    mean = cv2.boxFilter(padded, -1, (window, window), borderType=cv2.BORDER_REFLECT)
    return mean[:, pad:pad + image.shape[1]]


class WindowNcc:
    """NCC of a reference image's windows with same-size resampled images; the reference statistics once."""

    def __init__(self, reference: np.ndarray, window: int) -> None:
        if window < 3 or window % 2 == 0:
            raise ValueError(f"the correlation window must be odd and at least 3, not {window}")
        self.reference, self.window = reference, window
        self.mean = box_mean(reference, window)
        self.std = np.sqrt(np.maximum(box_mean(reference * reference, window) - self.mean ** 2, 0.0))

    def __call__(self, warped: np.ndarray) -> np.ndarray:
        """NCC in [-1, 1] per pixel of the reference against ``warped`` (the other image resampled)."""
        mean = box_mean(warped, self.window)
        var = np.maximum(box_mean(warped * warped, self.window) - mean ** 2, 0.0)
        cov = box_mean(self.reference * warped, self.window) - self.mean * mean
        return cov / np.sqrt(self.std ** 2 * var + 1e-8)


def _parabola_peak(left: np.ndarray, centre: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Sub-sample offset in [-0.5, 0.5] of the vertex of the parabola through three scores (0 where the
    scores are not a finite, strict maximum)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        curvature = left - 2.0 * centre + right
        shift = np.where(np.isfinite(curvature) & (curvature < 0), 0.5 * (left - right) / curvature, 0.0)
    return np.clip(np.nan_to_num(shift), -0.5, 0.5)


def score_peak(scores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The best candidate per pixel of ``scores`` (K1[, K2], H, W), -inf for candidates not allowed.

    Returns ``index`` (d, H, W) of the best candidate along each of the d candidate axes, ``offset``
    (d, H, W) its sub-sample refinement (a parabola through the neighbours along each axis), ``top``
    (H, W) the best score and ``inner`` (H, W): the best is not on the border of the search (a peak,
    not a slope)."""
    axes = scores.shape[:-2]
    height, width = scores.shape[-2:]
    flat = scores.reshape(-1, height, width)
    best = flat.argmax(0)
    top = np.take_along_axis(flat, best[None], 0)[0]
    index = np.unravel_index(best, axes)
    rows, cols = np.indices((height, width))
    inner = np.ones((height, width), bool)
    offsets = []
    for axis, count in enumerate(axes):
        at = index[axis]
        inside = (at > 0) & (at < count - 1)
        neighbours = []
        for step in (-1, 1):
            moved = list(index)
            moved[axis] = np.clip(at + step, 0, count - 1)
            neighbours.append(scores[(*moved, rows, cols)])
        offsets.append(np.where(inside, _parabola_peak(neighbours[0], top, neighbours[1]), 0.0))
        inner &= inside
    return np.stack(index), np.stack(offsets), top, inner
