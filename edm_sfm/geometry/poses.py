"""Camera poses as ``cam_from_world`` ``(R, t)``, ``X_cam = R X_world + t``: their accepted forms, the camera
centre and back, and the motion between two cameras."""

from __future__ import annotations

from typing import Any

import numpy as np

from .so3 import rotation_angle_deg


def as_rt(pose: Any) -> tuple[np.ndarray, np.ndarray]:
    """A cam_from_world pose as ``(R (3, 3), t (3,))`` float64 from ``(R, t)``, a 3x4 / 4x4 matrix or a
    ``pycolmap.Rigid3d``."""
    if hasattr(pose, "matrix"):
        pose = pose.matrix()
    if isinstance(pose, (tuple, list)) and len(pose) == 2:
        return np.asarray(pose[0], np.float64), np.asarray(pose[1], np.float64).reshape(3)
    m = np.asarray(pose, np.float64)
    if m.shape not in ((3, 4), (4, 4)):
        raise ValueError(f"a pose must be (R, t), 3x4 or 4x4, not shape {m.shape}")
    return m[:3, :3], m[:3, 3]


def camera_center(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """World position of a camera with pose cam_from_world = (R, t): c = -R^T t."""
    return -np.asarray(rotation).T @ np.asarray(translation)


def pose_from_center(rotation: np.ndarray, center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cam_from_world pose ``(R, -R c)`` of a camera with rotation R at world position c."""
    return rotation, -rotation @ center


def relative_motion(cam_a_from_world: Any, cam_b_from_world: Any) -> tuple[np.ndarray, np.ndarray]:
    """``cam_b_from_cam_a`` as (R, t), ``X_b = R X_a + t``, composed from two cam_from_world poses (any form of
    :func:`as_rt`): what a two-view solver estimates, here from known poses."""
    Ra, ta = as_rt(cam_a_from_world)
    Rb, tb = as_rt(cam_b_from_world)
    R = Rb @ Ra.T
    return R, tb - R @ ta


def motions_agree(rotation_a: np.ndarray, rotation_b: np.ndarray, baseline_a: np.ndarray | None,
                  baseline_b: np.ndarray | None, max_deg: float) -> bool:
    """Two estimates of one relative motion agree: rotations within ``max_deg`` and, unless either has no
    baseline (None: a pure rotation), the baseline directions too (a zero-length one agrees with nothing)."""
    if rotation_angle_deg(rotation_a, rotation_b) > max_deg:
        return False
    if baseline_a is None or baseline_b is None:
        return True
    a, b = np.asarray(baseline_a, float), np.asarray(baseline_b, float)
    norms = np.linalg.norm(a) * np.linalg.norm(b)
    return bool(norms > 0 and np.degrees(np.arccos(np.clip(a @ b / norms, -1.0, 1.0))) <= max_deg)
