"""Fusion of the per-pair depth maps of one panorama, kept only where pairs agree (multi-view consistency)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .triangulate import PairDepth


@dataclass
class FusedDepth:
    """A panorama's fused depth (0 where unknown), its confidence in [0, 1] and how many pairs agreed."""

    depth: np.ndarray  # (H, W) float32
    confidence: np.ndarray  # (H, W) float32
    support: np.ndarray  # (H, W) uint8

    @property
    def valid(self) -> np.ndarray:
        return self.depth > 0


def fuse_depths(estimates: list[PairDepth], relative_tolerance: float = 0.02, min_support: int = 2) -> FusedDepth:
    """Per pixel, the largest group of pair depths that agree within ``relative_tolerance`` of one of them.

    A depth survives when at least ``min_support`` pairs agree; its value is the confidence-weighted mean of
    the agreeing depths and its confidence the mean confidence times the fraction of pairs that agree.
    """
    if not estimates:
        raise ValueError("no depth estimates to fuse")
    depth = np.stack([e.depth for e in estimates])  # (K, H, W)
    weight = np.stack([e.confidence for e in estimates])
    valid = depth > 0
    # agree[k, j]: estimate j lies within the tolerance of estimate k (both valid)
    ratio = np.abs(depth[None] - depth[:, None]) <= relative_tolerance * depth[:, None]
    agree = ratio & valid[None] & valid[:, None]
    count = agree.sum(axis=1)  # (K, H, W): how many estimates agree with estimate k (itself included)
    score = count + weight  # ties go to the surer estimate
    best = np.argmax(np.where(valid, score, -1.0), axis=0)  # (H, W)
    members = np.take_along_axis(agree, best[None, None], axis=0)[0]  # (K, H, W) agreeing with the best
    support = members.sum(axis=0)
    w = weight * members
    total = w.sum(axis=0)
    fused = np.where(total > 0, (w * depth).sum(axis=0) / np.maximum(total, 1e-12), 0.0)
    keep = support >= min_support
    confidence = np.where(keep, total / len(estimates), 0.0)  # mean agreeing confidence x fraction agreeing
    return FusedDepth(
        np.where(keep, fused, 0.0).astype(np.float32),
        confidence.astype(np.float32),
        np.where(keep, support, 0).astype(np.uint8),
    )
