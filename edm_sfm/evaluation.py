"""Accuracy of estimated camera positions against a reference, up to a similarity (Sim(3))."""

from __future__ import annotations

import numpy as np


def align_sim3(src_points: np.ndarray, dst_points: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity (Umeyama 1991) with ``dst ≈ scale * R @ src + t``.

    ``src_points``, ``dst_points``: (N, 3), N >= 3 and not all collinear for a unique rotation.
    Returns ``(scale, R (3, 3), t (3,))``; R is a proper rotation (det +1).
    """
    src = np.asarray(src_points, dtype=np.float64).reshape(-1, 3)
    dst = np.asarray(dst_points, dtype=np.float64).reshape(-1, 3)
    if len(src) != len(dst) or len(src) < 3:
        raise ValueError("need the same number (>= 3) of source and destination points")
    mu_src, mu_dst = src.mean(axis=0), dst.mean(axis=0)
    x, y = src - mu_src, dst - mu_dst
    var_src = (x * x).sum() / len(src)
    if var_src <= 1e-18:
        raise ValueError("source points are all the same")
    u, sigma, vt = np.linalg.svd(y.T @ x / len(src))
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rotation = u @ np.diag(d) @ vt
    scale = float((sigma * d).sum() / var_src)
    translation = mu_dst - scale * rotation @ mu_src
    return scale, rotation, translation


def apply_sim3(points: np.ndarray, scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """``scale * R @ p + t`` for points (N, 3)."""
    return scale * np.asarray(points, dtype=np.float64).reshape(-1, 3) @ np.asarray(rotation).T + translation


def position_errors(estimated: np.ndarray, reference: np.ndarray, align: bool = True) -> np.ndarray:
    """Per-camera distances (reference units) between positions (N, 3) after aligning ``estimated`` to
    ``reference`` with :func:`align_sim3` (``align=False``: as given)."""
    est = np.asarray(estimated, dtype=np.float64).reshape(-1, 3)
    ref = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    if len(est) != len(ref):
        raise ValueError("estimated and reference need the same number of positions")
    if align:
        est = apply_sim3(est, *align_sim3(est, ref))
    return np.linalg.norm(est - ref, axis=1)


def camera_center(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """World position of a camera with pose cam_from_world = (R, t): c = -R^T t."""
    return -np.asarray(rotation).T @ np.asarray(translation)


def evaluate_poses(
    estimated: dict[str, tuple[np.ndarray, np.ndarray]], reference: dict[str, tuple[np.ndarray, np.ndarray]]
) -> dict:
    """Position and rotation errors of estimated cam_from_world poses after a Sim(3) alignment of the centres.

    Images of ``reference`` missing from ``estimated`` count as not registered (per-image entry None).
    Returns medians and maxima (nan when fewer than 3 images are registered) and the per-image errors.
    """
    names = [name for name in reference if name in estimated]
    per_image: dict[str, dict | None] = {name: None for name in reference}
    summary = {"median_position_error": float("nan"), "max_position_error": float("nan"),
               "median_rotation_error_deg": float("nan")}
    if len(names) < 3:
        return {**summary, "per_image": per_image}
    est = np.array([camera_center(*estimated[n]) for n in names])
    ref = np.array([camera_center(*reference[n]) for n in names])
    scale, rotation, translation = align_sim3(est, ref)
    position = np.linalg.norm(apply_sim3(est, scale, rotation, translation) - ref, axis=1)
    for k, name in enumerate(names):
        # world_est = R_align^T world_ref (up to scale), so R_est R_align^T should equal R_ref
        delta = estimated[name][0] @ rotation.T @ reference[name][0].T
        angle = np.degrees(np.arccos(np.clip((np.trace(delta) - 1.0) / 2.0, -1.0, 1.0)))
        per_image[name] = {"position_error": float(position[k]), "rotation_error_deg": float(angle)}
    rotation_errors = [per_image[n]["rotation_error_deg"] for n in names]
    return {
        "median_position_error": float(np.median(position)),
        "max_position_error": float(position.max()),
        "median_rotation_error_deg": float(np.median(rotation_errors)),
        "per_image": per_image,
    }
