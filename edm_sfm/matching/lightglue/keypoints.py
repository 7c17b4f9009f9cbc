"""What the detectors (ALIKED, DISK) return, and how both pick their keypoints from a score map."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Keypoints:
    """One image's keypoints (N,2) in pixels (centres at +0.5), descriptors (N,D) and scores (N,)."""

    points: torch.Tensor
    descriptors: torch.Tensor
    scores: torch.Tensor


def strongest(scores: torch.Tensor, candidates: torch.Tensor, threshold: float, limit: int) -> torch.Tensor:
    """Flat indices into ``scores`` (H, W) of the candidates (bool (H, W): e.g. the local maxima) scoring above
    ``threshold``: all of them in raster order, or the ``limit`` best by score."""
    flat = scores.reshape(-1)
    index = torch.nonzero(candidates.reshape(-1) & (flat > threshold))[:, 0]
    if len(index) > limit:
        index = index[flat[index].topk(limit).indices]
    return index
