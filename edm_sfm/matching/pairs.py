"""Which image pairs to match."""

from __future__ import annotations

from ..errors import InputError


def exhaustive_pairs(count: int) -> list[tuple[int, int]]:
    """Every pair (i, j), i < j, of ``count`` images."""
    return [(i, j) for i in range(count) for j in range(i + 1, count)]


def sequential_pairs(count: int, window: int) -> list[tuple[int, int]]:
    """Pairs of frames at most ``window`` apart in order (frames of a walk-through video)."""
    if window < 1:
        raise InputError(f"--window {window}: must be at least 1")
    return [(i, j) for i in range(count) for j in range(i + 1, min(count, i + window + 1))]


def select_pairs(count: int, strategy: str = "exhaustive", window: int = 5) -> list[tuple[int, int]]:
    """Pairs by strategy name: ``exhaustive`` or ``sequential`` (with ``window``)."""
    if strategy == "exhaustive":
        return exhaustive_pairs(count)
    if strategy == "sequential":
        return sequential_pairs(count, window)
    raise InputError(f"unknown pair strategy {strategy!r} (choose exhaustive or sequential)")
