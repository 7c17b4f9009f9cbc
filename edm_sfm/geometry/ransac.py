"""A generic vectorised RANSAC (MSAC scoring, preemptive scoring on a subset, local optimisation) over bearing
correspondences, for any model with a batched minimal solver and batched squared residuals."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

BATCH = 128  # hypotheses per vectorised step
_PREVIEW = 256  # points of the preemptive scoring subset
_KEEP = 8  # hypotheses per step that are scored on all points
_LO_SCALES = (3.0, 2.0, 1.5, 1.0, 1.0, 1.0)  # threshold multipliers of the local optimisation refits


def _sample(rng: np.random.Generator, n: int, k: int, size: int) -> np.ndarray:
    """``k`` index sets of ``size`` distinct indices in [0, n)."""
    if n < 64:
        return np.argsort(rng.random((k, n)), axis=1)[:, :size]
    idx = rng.integers(0, n, (2 * k, size))
    s = np.sort(idx, axis=1)
    idx = idx[np.all(s[:, 1:] != s[:, :-1], axis=1)]
    return idx[:k]


def iterations_needed(inlier_ratio: float, sample_size: int, confidence: float) -> float:
    """Iterations after which a sample of ``sample_size`` inliers has been drawn with ``confidence``."""
    p = inlier_ratio**sample_size
    if p <= 0.0:
        return math.inf
    if p >= 1.0:
        return 0.0
    return math.log(1.0 - confidence) / math.log1p(-p)


def ransac(fit: Callable[[np.ndarray, np.ndarray], np.ndarray],
           sin2_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], ba: np.ndarray, bb: np.ndarray,
           sample_size: int, thr2: float, confidence: float, max_iterations: int, rng: np.random.Generator,
           min_inlier_ratio: float = 0.0) -> tuple[np.ndarray | None, np.ndarray, int]:
    """Generic vectorised MSAC with local optimisation. ``fit`` maps (..., n, 3) samples to models (..., 3, 3);
    ``sin2_fn`` gives squared residuals (..., N). Returns (best model or None, inlier mask, iterations).

    ``min_inlier_ratio``: a model with fewer inliers is of no use to the caller, so the iterations stop once a
    model with that many would have been found with ``confidence`` (the usual bound, taken at that ratio)."""
    n = len(ba)
    best_model, best_cost, best_mask = None, math.inf, np.zeros(n, dtype=bool)
    done = 0
    needed = max(iterations_needed(min_inlier_ratio, sample_size, confidence), 1) if min_inlier_ratio > 0 \
        else max_iterations
    while done < min(needed, max_iterations):
        k = int(min(BATCH, max_iterations - done))
        idx = _sample(rng, n, k, sample_size)
        done += k
        models = fit(ba[idx], bb[idx])
        if n > 4 * _PREVIEW:  # preemptive scoring: rank on a random subset, fully score the best few
            sub = rng.integers(0, n, _PREVIEW)
            pre = sin2_fn(models, ba[sub], bb[sub])
            pre = np.minimum(np.where(np.isfinite(pre), pre, thr2), thr2).sum(axis=1)
            models = models[np.argsort(pre)[:_KEEP]]
        res = sin2_fn(models, ba, bb)
        res = np.where(np.isfinite(res), res, thr2)
        costs = np.minimum(res, thr2).sum(axis=1)
        j = int(np.argmin(costs))
        if costs[j] >= best_cost:
            continue
        model, cost, r = models[j], costs[j], res[j]
        for scale in _LO_SCALES:  # local optimisation: refit on the (widened) inliers while the cost drops
            fit_mask = r < scale * scale * thr2
            if fit_mask.sum() <= sample_size:
                continue
            m2 = fit(ba[fit_mask], bb[fit_mask])
            r2 = sin2_fn(m2, ba, bb)
            r2 = np.where(np.isfinite(r2), r2, thr2)
            c2 = np.minimum(r2, thr2).sum()
            if c2 < cost:
                model, cost, r = m2, c2, r2
            elif scale == 1.0:
                break
        mask = r < thr2
        best_model, best_cost, best_mask = model, cost, mask
        needed = iterations_needed(max(mask.sum() / n, min_inlier_ratio), sample_size, confidence)
    return best_model, best_mask, done
