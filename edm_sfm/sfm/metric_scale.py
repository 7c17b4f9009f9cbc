"""The gauge and metric scale of a model made by the gtsam mapper (:mod:`edm_sfm.sfm.gtsam_mapper`), and the
``--scale-from`` text that chooses the scale.

Gauge: the first registered image (smallest id) is the world frame (R = I, centre 0). Scale (``scale_from``):
- ``None``: the median distance between the centres of the view graph's neighbouring cameras is 1;
- ``camera-height=H``: the cameras are assumed roughly level (hand-held or tripod 360° cameras), so gravity is
  the mean of the cameras' down (+y) axes; the floor is a least-squares plane fitted to the densest slab of
  points below the lowest camera along it; the median camera height above that plane becomes H metres (no
  floor found: a warning, and the median-baseline scale);
- ``distance=NAME_A,NAME_B,METRES``: the centres of two named images are METRES apart.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from edm_sfm.errors import InputError
from edm_sfm.geometry.poses import camera_center, pose_from_center
from edm_sfm.sfm.tracks import Poses
from edm_sfm.sfm.view_graph import ViewGraph

log = logging.getLogger(__name__)


@dataclass
class ScaleFrom:
    """How the metric scale is fixed: ``kind`` "baseline" (median neighbour distance = ``value``),
    "camera-height" (``value`` metres) or "distance" (``names`` ``value`` metres apart)."""

    kind: str = "baseline"
    value: float = 1.0
    names: tuple[str, str] | None = None


def parse_scale_from(text: str | None) -> ScaleFrom:
    """``None`` / "" -> median baseline 1; ``camera-height=1.6``; ``distance=a.jpg,b.jpg,2.5``."""
    if text is None or not str(text).strip():
        return ScaleFrom()
    key, sep, value = str(text).strip().partition("=")
    if not sep:
        raise InputError(f"--scale-from {text!r}: expected camera-height=METRES or distance=NAME_A,NAME_B,METRES")
    try:
        if key == "camera-height":
            scale = ScaleFrom("camera-height", float(value))
        elif key == "distance":
            a, b, metres = value.rsplit(",", 2) if value.count(",") >= 2 else (None, None, value)
            if not a or not b:
                raise ValueError("needs NAME_A,NAME_B,METRES")
            scale = ScaleFrom("distance", float(metres), (a, b))
        else:
            raise ValueError(f"unknown kind {key!r} (camera-height or distance)")
    except ValueError as error:
        raise InputError(f"--scale-from {text!r}: {error}") from None
    if not (math.isfinite(scale.value) and scale.value > 0):
        raise InputError(f"--scale-from {text!r}: the length must be a positive number of metres")
    return scale


def _down_axis(poses: Poses) -> np.ndarray:
    """Gravity estimate in the world frame: the mean of the cameras' +y (down) axes."""
    down = np.mean([R.T @ np.array([0.0, 1.0, 0.0]) for R, _ in poses.values()], axis=0)
    return down / np.linalg.norm(down)


def estimate_camera_height(poses: Poses, points: np.ndarray) -> float | None:
    """Median camera height above the floor (model units), or None without a floor.

    Candidates: the densest slab (2 % of the camera-to-point spread thick) of the points below every camera
    along the gravity estimate of :func:`_down_axis`; the floor is the least-squares plane of that slab, refitted
    twice on the points near it (so a tilt of the gravity estimate does not bias the height).
    """
    down = _down_axis(poses)
    centres = np.array([camera_center(R, t) for R, t in poses.values()])
    cams = centres @ down
    pts = points[np.isfinite(points).all(axis=1)]
    s = pts @ down
    low = s > np.max(cams)
    below, s = pts[low], s[low]
    if len(below) < 20:
        return None
    width = 0.02 * (np.percentile(s, 95) - np.median(cams))
    hist, edges = np.histogram(s, bins=np.arange(np.min(s), np.max(s) + 2 * width, width))
    k = int(np.argmax(hist))
    slab = below[(s >= edges[k] - width) & (s <= edges[k + 1] + width)]
    for _ in range(3):
        if len(slab) < 10:
            return None
        centroid = slab.mean(axis=0)
        normal = np.linalg.svd(slab - centroid)[2][-1]
        normal = normal if normal @ down > 0 else -normal
        near = np.abs((below - centroid) @ normal) < width
        slab = below[near]
    return float(np.median((centroid - centres) @ normal))


def scale_factor(scale: ScaleFrom, graph: ViewGraph, poses: Poses, points: np.ndarray, stats: dict) -> float:
    """The factor that gives the model (``poses``, ``points``) the scale ``scale`` asks for (see the module);
    the camera height in model units goes into ``stats`` when the floor gave it."""
    centres = {i: camera_center(R, t) for i, (R, t) in poses.items()}
    if scale.kind == "distance":
        ids = {name: i for i, name in graph.names.items()}
        a, b = (ids.get(n) for n in scale.names)
        if a not in centres or b not in centres:
            raise InputError(f"--scale-from distance: images {scale.names} are not both registered")
        return scale.value / float(np.linalg.norm(centres[a] - centres[b]))
    if scale.kind == "camera-height":
        height = estimate_camera_height(poses, points)
        if height is not None and height > 0:
            stats["camera_height_model_units"] = height
            return scale.value / height
        log.warning("no floor found below the cameras: the scale falls back to a median baseline of 1")
    baselines = [np.linalg.norm(centres[i] - centres[j]) for i, j in graph.edges if i in centres and j in centres]
    baselines = [b for b in baselines if b > 1e-12]  # pure-rotation neighbours share a centre
    target = scale.value if scale.kind == "baseline" else 1.0
    return target / float(np.median(baselines)) if baselines else 1.0


def apply_gauge(poses: Poses, points: np.ndarray, first: int, scale: float) -> tuple[Poses, np.ndarray]:
    """World = the first camera's frame, lengths times ``scale``."""
    R0, t0 = poses[first]
    c0 = camera_center(R0, t0)
    new_poses = {}
    for i, (R, t) in poses.items():
        new_poses[i] = pose_from_center(R @ R0.T, scale * (R0 @ (camera_center(R, t) - c0)))
    return new_poses, scale * (points - c0) @ R0.T
