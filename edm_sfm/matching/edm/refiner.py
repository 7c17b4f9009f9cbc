"""Geodesic Flow Refinement: one refiner per fine stride, working on ERP coordinates u = π(Ŝ).

Input per cell of A: f_A ⊕ f_B⟨u⟩ ⊕ local correlation of f_A with f_B in a (2k+1)² window around u ⊕ an
embedding of the seam-wrapped displacement u − grid_A ⊕ the certainty logit. Output: Δu in cells of this
stride and Δc; u ← wrap(u + Δu), c ← c + Δc, Ŝ = π⁻¹(u).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ...sphere import wrap_difference
from .layers import SeamConv2d, base_grid, sample_erp, wrap_grid


def local_correlation(feat_a: torch.Tensor, feat_b: torch.Tensor, grid: torch.Tensor, radius: int) -> torch.Tensor:
    """⟨f_A, f_B(u + δ)⟩ / √C for δ in a (2r+1)² window of cells around u: (B, (2r+1)², h, w), seam-wrapped."""
    b, c, h, w = feat_a.shape
    steps = torch.arange(-radius, radius + 1, device=grid.device, dtype=grid.dtype)
    dy, dx = torch.meshgrid(steps * (2.0 / h), steps * (2.0 / w), indexing="ij")
    offsets = torch.stack([dx.flatten(), dy.flatten()], -1)  # (K, 2)
    k = len(offsets)
    windows = (grid[:, :, :, None, :] + offsets).reshape(b, h, w * k, 2)
    sampled = sample_erp(feat_b, windows).reshape(b, c, h, w, k)
    return torch.einsum("bchw,bchwk->bkhw", feat_a, sampled) / math.sqrt(c)


class DepthwiseBlock(nn.Module):
    """Residual depthwise-separable block: 5x5 depthwise, BN, ReLU, 1x1."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.body = nn.Sequential(SeamConv2d(dim, dim, 5, groups=dim, bias=False), nn.BatchNorm2d(dim),
                                  nn.ReLU(inplace=True), nn.Conv2d(dim, dim, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(x + self.body(x))


class Refiner(nn.Module):
    """One stride's refiner; ``feat_dim`` is the channel count of f_A and f_B at that stride."""

    def __init__(self, feat_dim: int, dim: int, blocks: int, radius: int, disp_dim: int = 16) -> None:
        super().__init__()
        self.radius = radius
        self.disp = nn.Conv2d(2, disp_dim, 1)
        in_dim = 2 * feat_dim + (2 * radius + 1) ** 2 + disp_dim + 1
        self.inp = nn.Sequential(SeamConv2d(in_dim, dim, 3, bias=False), nn.BatchNorm2d(dim), nn.ReLU(inplace=True))
        self.blocks = nn.Sequential(*[DepthwiseBlock(dim) for _ in range(blocks)])
        self.out = nn.Conv2d(dim, 3, 1)
        nn.init.zeros_(self.out.weight)  # start as the identity refinement
        nn.init.zeros_(self.out.bias)

    def forward(self, feat_a: torch.Tensor, feat_b: torch.Tensor, grid: torch.Tensor,
                logit: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """grid (B, h, w, 2): current matches u in B at A's cells; logit (B, 1, h, w). Returns refined (grid, logit)."""
        b, _, h, w = feat_a.shape
        grid = grid.to(feat_a.dtype)
        warped = sample_erp(feat_b, grid)
        corr = local_correlation(feat_a, feat_b, grid, self.radius)
        displacement = grid - base_grid(b, h, w, grid.device, grid.dtype)
        displacement = torch.stack([wrap_difference(displacement[..., 0], 2.0), displacement[..., 1]], -1)
        disp = self.disp(displacement.permute(0, 3, 1, 2))
        x = torch.cat([feat_a, warped, corr, disp, logit.to(feat_a.dtype)], 1)
        delta = self.out(self.blocks(self.inp(x))).float()
        step = torch.tensor([2.0 / w, 2.0 / h], device=grid.device)
        new_grid = wrap_grid(grid.float() + delta[:, :2].permute(0, 2, 3, 1) * step)
        return new_grid, logit.float() + delta[:, 2:]
