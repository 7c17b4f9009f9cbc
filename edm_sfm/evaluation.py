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


def world_rotation_offset(estimated, reference, inliers: np.ndarray | None = None) -> np.ndarray:
    """The world rotation ``G`` with ``R_est_i ≈ R_ref_i @ G`` for camera rotations (cam_from_world), the
    chordal mean of ``R_ref_i^T R_est_i`` over ``inliers`` (default all)."""
    est, ref = np.asarray(estimated, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    pick = np.ones(len(est), bool) if inliers is None else np.asarray(inliers, bool)
    u, _, vt = np.linalg.svd(np.einsum("nji,njk->ik", ref[pick], est[pick]))
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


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


def align_sim3_robust(src_points: np.ndarray, dst_points: np.ndarray, threshold: float, trials: int = 500,
                      seed: int = 0) -> tuple[tuple[float, np.ndarray, np.ndarray], np.ndarray]:
    """Sim(3) that agrees with the most points: RANSAC over triplets (``trials`` random ones, or all when fewer),
    inliers = points within ``threshold`` of their destination, then least squares on the inliers until they stop
    changing. A model with a few images metres off is scored on the images it got right, not smeared by them.
    Returns ``((scale, R, t), inlier mask)``; with fewer than 3 points, the plain alignment of everything."""
    src = np.asarray(src_points, dtype=np.float64).reshape(-1, 3)
    dst = np.asarray(dst_points, dtype=np.float64).reshape(-1, 3)
    n = len(src)
    every = np.ones(n, bool)
    if n <= 3:
        return align_sim3(src, dst), every
    rng = np.random.default_rng(seed)
    if n * (n - 1) * (n - 2) // 6 <= trials:
        triplets = [(a, b, c) for a in range(n) for b in range(a + 1, n) for c in range(b + 1, n)]
    else:
        triplets = [rng.choice(n, 3, replace=False) for _ in range(trials)]
    best = np.zeros(n, bool)
    for triplet in triplets:
        try:
            sim = align_sim3(src[list(triplet)], dst[list(triplet)])
        except ValueError:
            continue
        inliers = np.linalg.norm(apply_sim3(src, *sim) - dst, axis=1) < threshold
        if inliers.sum() > best.sum():
            best = inliers
    if best.sum() < 3:
        return align_sim3(src, dst), every
    for _ in range(10):
        sim = align_sim3(src[best], dst[best])
        inliers = np.linalg.norm(apply_sim3(src, *sim) - dst, axis=1) < threshold
        if inliers.sum() < 3 or np.array_equal(inliers, best):
            break
        best = inliers
    return sim, best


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
