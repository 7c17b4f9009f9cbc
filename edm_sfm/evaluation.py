"""Accuracy of estimated camera poses against a reference, up to a similarity (Sim(3), fitted by
:mod:`edm_sfm.geometry.similarity`)."""

from __future__ import annotations

import numpy as np

from edm_sfm.geometry.poses import camera_center
from edm_sfm.geometry.similarity import align_sim3, align_sim3_robust, apply_sim3, world_rotation_offset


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


def rotation_errors_deg(estimated: list[np.ndarray], reference: list[np.ndarray],
                        inliers: np.ndarray | None = None) -> np.ndarray:
    """Per-image angle (degrees) between estimated and reference camera rotations (cam_from_world) after the one
    world rotation that best aligns them: the chordal mean of ``R_ref_i^T R_est_i`` over ``inliers`` (default all).
    Taken from the orientations themselves, so it is well posed even where the centres are collinear (a corridor
    walk), where a rotation fitted to the centres leaves the turn about the walk's axis free."""
    est, ref = np.asarray(estimated, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    offset = world_rotation_offset(est, ref, inliers)
    delta = np.einsum("nij,kj,nlk->nil", est, offset, ref)  # R_est offset^T R_ref^T
    return np.degrees(np.arccos(np.clip((np.trace(delta, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)))


def _matched_centres(estimated: dict, reference: dict) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The reference images that were estimated, with their estimated and reference centres (N, 3)."""
    names = [name for name in reference if name in estimated]
    est = np.array([camera_center(*estimated[n]) for n in names]).reshape(-1, 3)
    ref = np.array([camera_center(*reference[n]) for n in names]).reshape(-1, 3)
    return names, est, ref


def evaluate_poses(
    estimated: dict[str, tuple[np.ndarray, np.ndarray]], reference: dict[str, tuple[np.ndarray, np.ndarray]]
) -> dict:
    """Position and rotation errors of estimated cam_from_world poses after a Sim(3) alignment of the centres.

    Images of ``reference`` missing from ``estimated`` count as not registered (per-image entry None).
    Returns medians and maxima (nan when fewer than 3 images are registered) and the per-image errors.
    """
    names, est, ref = _matched_centres(estimated, reference)
    per_image: dict[str, dict | None] = {name: None for name in reference}
    summary = {"median_position_error": float("nan"), "max_position_error": float("nan"),
               "median_rotation_error_deg": float("nan")}
    if len(names) < 3:
        return {**summary, "per_image": per_image}
    scale, rotation, translation = align_sim3(est, ref)
    position = np.linalg.norm(apply_sim3(est, scale, rotation, translation) - ref, axis=1)
    angles = rotation_errors_deg([estimated[n][0] for n in names], [reference[n][0] for n in names])
    for k, name in enumerate(names):
        per_image[name] = {"position_error": float(position[k]), "rotation_error_deg": float(angles[k])}
    rotation_errors = [per_image[n]["rotation_error_deg"] for n in names]
    return {
        "median_position_error": float(np.median(position)),
        "max_position_error": float(position.max()),
        "median_rotation_error_deg": float(np.median(rotation_errors)),
        "per_image": per_image,
    }


def accurate_poses(estimated: dict[str, tuple[np.ndarray, np.ndarray]],
                   reference: dict[str, tuple[np.ndarray, np.ndarray]],
                   max_position_error: float, max_rotation_error_deg: float) -> dict:
    """How many images are *right*, not just registered: after :func:`align_sim3_robust` (threshold
    ``max_position_error``, reference units), the images whose centre is within ``max_position_error`` and whose
    rotation is within ``max_rotation_error_deg`` of the reference (rotations aligned on the centre inliers).
    Returns ``accurate`` (count) and the median position / rotation errors of those images (nan when none)."""
    names, est, ref = _matched_centres(estimated, reference)
    out = {"accurate": 0, "accurate_median_position_error": float("nan"),
           "accurate_median_rotation_error_deg": float("nan")}
    if len(names) < 3:
        return out
    sim, inliers = align_sim3_robust(est, ref, max_position_error)
    position = np.linalg.norm(apply_sim3(est, *sim) - ref, axis=1)
    angle = rotation_errors_deg([estimated[n][0] for n in names], [reference[n][0] for n in names], inliers)
    good = (position < max_position_error) & (angle < max_rotation_error_deg)
    if good.any():
        out = {"accurate": int(good.sum()), "accurate_median_position_error": float(np.median(position[good])),
               "accurate_median_rotation_error_deg": float(np.median(angle[good]))}
    return out
