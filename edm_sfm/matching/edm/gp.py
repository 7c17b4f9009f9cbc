"""Gaussian-process regression with the exponential cosine kernel (EDM's spatial alignment, DKM's GP)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def cosine_kernel(x: torch.Tensor, y: torch.Tensor, tau: float, eps: float = 1e-6) -> torch.Tensor:
    """K = exp(τ (cos_sim − 1)) between rows of x (B, N, C) and y (B, M, C) -> (B, N, M)."""
    x = F.normalize(x, dim=-1, eps=eps)
    y = F.normalize(y, dim=-1, eps=eps)
    return torch.exp(tau * (x @ y.transpose(1, 2) - 1.0))


class GaussianProcess(nn.Module):
    """Posterior mean μ_A|B = K_AB (K_BB + σ_n² I)⁻¹ χ_B of the embedding χ_B of B's cells at A's cells.

    Runs in float32 (Cholesky) whatever the autocast dtype.
    """

    def __init__(self, tau: float = 5.0, sigma_n: float = 0.1, eps: float = 1e-6) -> None:
        super().__init__()
        self.tau, self.sigma_n, self.eps = tau, sigma_n, eps

    def forward(self, feat_a: torch.Tensor, feat_b: torch.Tensor, embed_b: torch.Tensor) -> torch.Tensor:
        """feat_* (B, C, h, w), embed_b (B, D, h_b, w_b) -> μ (B, D, h, w)."""
        b, _, h, w = feat_a.shape
        with torch.autocast(feat_a.device.type, enabled=False):
            fa = feat_a.float().flatten(2).transpose(1, 2)
            fb = feat_b.float().flatten(2).transpose(1, 2)
            chi = embed_b.float().flatten(2).transpose(1, 2)
            k_ab = cosine_kernel(fa, fb, self.tau, self.eps)
            k_bb = cosine_kernel(fb, fb, self.tau, self.eps)
            k_bb = k_bb + (self.sigma_n ** 2) * torch.eye(k_bb.shape[-1], device=k_bb.device)
            chol = torch.linalg.cholesky(k_bb)
            mu = k_ab @ torch.cholesky_solve(chi, chol)
        return mu.transpose(1, 2).reshape(b, -1, h, w)
