"""From a dense warp in the release layout to sparse matches: the paper's sampling and a dense mode."""

from __future__ import annotations

import numpy as np

SAMPLE_MODES = ("paper", "dense")


def sample_warp(warp: np.ndarray, certainty: np.ndarray, mode: str = "paper", threshold: float = 0.8,
                num_matches: int | None = 5000, dense_step: int = 4,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matches (grid in A (N, 2), grid in B (N, 2), certainty (N,)) from warp (H, 2W, 4) and certainty (H, 2W).

    ``paper``: every cell of both halves with certainty > ``threshold``, then up to ``num_matches`` uniformly
    at random (EDM's inference, no KDE balancing). ``dense``: the A→B half on a regular lattice of every
    ``dense_step``-th pixel with certainty > ``threshold`` (at most ``num_matches`` if given), for dense
    triangulation.
    """
    warp = np.asarray(warp, dtype=np.float64)
    certainty = np.asarray(certainty, dtype=np.float64)
    if mode == "paper":
        cells, cert = warp, certainty
    elif mode == "dense":
        width, offset = warp.shape[1] // 2, dense_step // 2  # the lattice is centred in its cells
        cells = warp[offset::dense_step, offset:width:dense_step]
        cert = certainty[offset::dense_step, offset:width:dense_step]
    else:
        raise ValueError(f"unknown sampling mode {mode!r} (choose from {', '.join(SAMPLE_MODES)})")
    cells, cert = cells.reshape(-1, 4), cert.reshape(-1)
    keep = np.flatnonzero(cert > threshold)
    if num_matches is not None and len(keep) > num_matches:
        keep = np.sort(np.random.default_rng(seed).choice(keep, num_matches, replace=False))
    return cells[keep, :2], cells[keep, 2:], cert[keep]
