"""Pictures for people: matches drawn across two panoramas."""

from __future__ import annotations

import cv2
import numpy as np

from .matching.base import Matches


def draw_matches(
    rgb_a: np.ndarray,
    rgb_b: np.ndarray,
    matches: Matches,
    inliers: np.ndarray | None = None,
    max_lines: int = 400,
    seed: int = 0,
) -> np.ndarray:
    """A on top, B below (B resized to A's width), a line per match: green inlier, red outlier."""
    height_a, width_a = rgb_a.shape[:2]
    scale_b = width_a / rgb_b.shape[1]
    rgb_b = cv2.resize(rgb_b, (width_a, round(rgb_b.shape[0] * scale_b)), interpolation=cv2.INTER_AREA)
    canvas = np.ascontiguousarray(np.concatenate([rgb_a, rgb_b], axis=0))
    order = np.random.default_rng(seed).permutation(len(matches))[:max_lines]
    inliers = np.ones(len(matches), bool) if inliers is None else inliers
    thickness = max(1, width_a // 1024)
    for k in order:
        (ua, va), (ub, vb) = matches.points_a[k], matches.points_b[k] * scale_b
        colour = (40, 220, 60) if inliers[k] else (230, 40, 40)
        start = (int(ua), int(va))
        end = (int(ub), int(vb + height_a))
        cv2.line(canvas, start, end, colour, thickness, cv2.LINE_AA)
        cv2.circle(canvas, start, 2 * thickness, colour, -1, cv2.LINE_AA)
        cv2.circle(canvas, end, 2 * thickness, colour, -1, cv2.LINE_AA)
    return canvas


def write_rgb(path, rgb: np.ndarray) -> None:
    """Write an RGB image with OpenCV (which expects BGR); the format follows the file extension."""
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
