"""EDM's loss: at every stride Σ c_gt (1 − cos∠(S_gt, Ŝ)) / Σ c_gt + λ BCE(ĉ, c_gt), λ = 0.01.

``regression="robust"`` replaces 1 − cos θ (≈ θ²/2: a cell's gradient grows with its error, so the few cells
that the coarse stage got wrong, far beyond a refiner's correlation window, dominate a fine stride's loss)
by the chord |Ŝ − S_gt| = 2 sin(θ/2) ≈ θ, Charbonnier-smoothed: an end-point error on the sphere, as DKM's
regression, where every cell pulls with the same strength. A deviation from the paper, off by default."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..sphere import grid_to_bearing


def downsample_gt(flow: torch.Tensor, certainty: torch.Tensor, stride: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Full-resolution GT (flow (B, H, W, 2) network grid in the other image, certainty (B, H, W) 0/1) ->
    unit bearings (B, 3, h, w) and validity (B, 1, h, w) at ``stride``.

    A cell's bearing is the normalised mean of its pixels' GT bearings (3-D, so seam-free); the cell is
    valid only when all its pixels are.
    """
    valid = certainty.float().unsqueeze(1)
    bearings = grid_to_bearing(torch.nan_to_num(flow.float())).permute(0, 3, 1, 2) * valid
    if stride > 1:
        bearings = F.avg_pool2d(bearings, stride)
        valid = (F.avg_pool2d(valid, stride) > 0.999).float()
    return F.normalize(bearings, dim=1, eps=1e-6), valid


ROBUST_EPS = 1e-3  # radians (0.06°): the Charbonnier smoothing of the robust regression


def edm_loss(preds: dict[int, dict[str, torch.Tensor]], flow: torch.Tensor, certainty: torch.Tensor,
             lam: float = 0.01, regression: str = "paper") -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss over the strides of ``preds`` (from :meth:`EDM.forward`) and its parts for logging.

    ``flow``/``certainty`` are the GT of the prediction's batch (for a symmetric forward: [A→B; B→A]);
    ``regression`` is "paper" (1 − cos) or "robust" (smoothed chord distance).
    """
    if regression not in ("paper", "robust"):
        raise ValueError(f"unknown regression loss {regression!r}")
    total = flow.new_zeros(())
    parts: dict[str, float] = {}
    for stride, pred in preds.items():
        target, valid = downsample_gt(flow, certainty, stride)
        bearing = pred["bearing"].float()
        if regression == "paper":
            per_cell = 1.0 - (bearing * target).sum(1, keepdim=True)
        else:
            chord2 = ((bearing - target) ** 2).sum(1, keepdim=True)
            per_cell = torch.sqrt(chord2 + ROBUST_EPS ** 2) - ROBUST_EPS
        reg = (per_cell * valid).sum() / valid.sum().clamp(min=1.0)
        bce = F.binary_cross_entropy_with_logits(pred["logit"].float(), valid)
        total = total + reg + lam * bce
        parts[f"reg{stride}"] = float(reg.detach())
        parts[f"bce{stride}"] = float(bce.detach())
    return total, parts
