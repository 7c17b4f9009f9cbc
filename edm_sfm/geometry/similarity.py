"""Alignment of one frame to another: a similarity (Sim(3)) fitted to point pairs, plain or robust, and the world
rotation between two sets of camera rotations."""

from __future__ import annotations

import numpy as np

Sim3 = tuple[float, np.ndarray, np.ndarray]  # (scale, R, t): p -> scale * R @ p + t


def align_sim3(src_points: np.ndarray, dst_points: np.ndarray) -> Sim3:
    """Least-squares similarity (Umeyama 1991) with ``dst ≈ scale * R @ src + t``.

    ``src_points``, ``dst_points``: (N, 3), N >= 3 and not all collinear for a unique rotation.
    Returns ``(scale, R (3, 3), t (3,))``; R is a proper rotation (det +1).

    Kept instead of ``pycolmap.estimate_sim3d`` (measured 2026-12-17 on 200 noisy 30-point sets: the same
    result to 1e-15, 133 us against 17 us a call): pycolmap returns None for collinear points, a corridor walk's
    camera centres, where this fit still places every point (only the turn about the line is arbitrary).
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


def align_sim3_robust(src_points: np.ndarray, dst_points: np.ndarray, threshold: float, trials: int = 500,
                      seed: int = 0) -> tuple[Sim3, np.ndarray]:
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


def world_rotation_offset(estimated, reference, inliers: np.ndarray | None = None) -> np.ndarray:
    """The world rotation ``G`` with ``R_est_i ≈ R_ref_i @ G`` for camera rotations (cam_from_world), the
    chordal mean of ``R_ref_i^T R_est_i`` over ``inliers`` (default all)."""
    est, ref = np.asarray(estimated, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    pick = np.ones(len(est), bool) if inliers is None else np.asarray(inliers, bool)
    u, _, vt = np.linalg.svd(np.einsum("nji,njk->ik", ref[pick], est[pick]))
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
