"""Which image pairs to match."""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .retrieval import top_k_pairs


def exhaustive_pairs(count: int) -> list[tuple[int, int]]:
    """Every pair (i, j), i < j, of ``count`` images."""
    return [(i, j) for i in range(count) for j in range(i + 1, count)]


def sequential_pairs(count: int, window: int, loops: int = 0, scores: np.ndarray | None = None
                     ) -> list[tuple[int, int]]:
    """Pairs of frames at most ``window`` apart in order (frames of a walk-through video), plus, with ``loops``
    K > 0, each frame's K most similar frames further apart by ``scores`` (loop closures, :mod:`.retrieval`)."""
    if window < 1:
        raise InputError(f"--window {window}: must be at least 1")
    if loops < 0:
        raise InputError(f"--loops {loops}: must be at least 0")
    pairs = [(i, j) for i in range(count) for j in range(i + 1, min(count, i + window + 1))]
    if loops == 0:
        return pairs
    if scores is None:
        raise InputError("--loops needs similarity scores of the frames")
    far = np.array(scores, float)
    gap = np.abs(np.arange(count)[:, None] - np.arange(count)[None])
    far[gap <= window] = -np.inf
    return sorted(set(pairs) | set(top_k_pairs(far, loops)))


def retrieval_pairs(scores: np.ndarray, top_k: int) -> list[tuple[int, int]]:
    """Each image's ``top_k`` most similar images by ``scores`` (:func:`.retrieval.similarity`), symmetrised and
    de-duplicated: between top_k * N / 2 and top_k * N pairs."""
    return top_k_pairs(scores, top_k)


STRATEGIES = ("exhaustive", "sequential", "retrieval")


def needs_scores(strategy: str, loops: int = 0) -> bool:
    """Whether ``strategy`` (with ``loops``) ranks the images by similarity."""
    return strategy == "retrieval" or (strategy == "sequential" and loops > 0)


def select_pairs(count: int, strategy: str = "exhaustive", window: int = 5, top_k: int = 10, loops: int = 0,
                 scores: np.ndarray | None = None) -> list[tuple[int, int]]:
    """Pairs by strategy name: ``exhaustive``, ``sequential`` (``window``, ``loops``) or ``retrieval``
    (``top_k``); ``scores``: (count, count) similarities, needed by retrieval and loops."""
    if strategy == "exhaustive":
        return exhaustive_pairs(count)
    if strategy == "sequential":
        return sequential_pairs(count, window, loops, scores)
    if strategy == "retrieval":
        if top_k < 1:
            raise InputError(f"--top-k {top_k}: must be at least 1")
        if scores is None:
            raise InputError("--pairs retrieval needs similarity scores of the images")
        return retrieval_pairs(scores, top_k)
    raise InputError(f"unknown pair strategy {strategy!r} (choose from: {', '.join(STRATEGIES)})")
