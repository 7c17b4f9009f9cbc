"""Spherical positional embedding χ = cos(scale · (W π⁻¹(grid) + b)) of ERP cells (EDM, Sec. 3.2)."""

from __future__ import annotations

import torch
from torch import nn

from ...sphere import grid_to_bearing
from .layers import base_grid


class SphericalEmbedding(nn.Module):
    """Unit bearings of a cell grid -> 1x1 conv -> cos: (B, dim, h, w), continuous across seam and poles."""

    def __init__(self, dim: int, scale: float = 8.0) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, dim, 1)
        self.scale = scale

    def forward(self, batch: int, height: int, width: int, device=None) -> torch.Tensor:
        bearings = grid_to_bearing(base_grid(1, height, width, device)).permute(0, 3, 1, 2)
        return torch.cos(self.scale * self.proj(bearings.to(self.proj.weight.dtype))).expand(batch, -1, -1, -1)
