"""Rotations (SO(3)): the cross-product matrix, rotation vectors to matrices and the angle between two rotations."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation


def skew(v: np.ndarray) -> np.ndarray:
    """The 3x3 cross-product matrix [v]x."""
    x, y, z = np.asarray(v, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_from_axis_angle(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) in radians -> rotation matrices (..., 3, 3): scipy's ``Rotation.from_rotvec``
    (replaced the numpy Rodrigues of before: the same matrices to 1e-15 and 2-3x faster on one vector and on the
    11 of an LM Jacobian, ``edm-sfm bench library --parts so3``, 2026-12-17)."""
    w = np.asarray(rotvec, dtype=np.float64)
    # flattened to (N, 3): scipy before 1.15 (the declared range starts at 1.10) takes only (3,) or (N, 3)
    return Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(w.shape[:-1] + (3, 3))


def rotation_angle_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    """Angle (degrees) of the rotation ``R1^T R2``, accurate for small and large angles."""
    D = np.asarray(R1, dtype=np.float64).T @ np.asarray(R2, dtype=np.float64)
    sin_vec = 0.5 * np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
    return float(np.degrees(math.atan2(np.linalg.norm(sin_vec), 0.5 * (np.trace(D) - 1.0))))
