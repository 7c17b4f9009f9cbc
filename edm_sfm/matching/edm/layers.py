"""Seam-aware building blocks: convolutions, sampling and upsampling on ERP feature maps.

Horizontally an ERP map is periodic (the seam x_n = +-1 joins its left and right edges), so every
spatial operation pads circularly in width and by replication in height (:mod:`edm_sfm.sphere`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ...sphere import bearing_to_grid, wrap_difference


def seam_pad(x: torch.Tensor, pad_w: int, pad_h: int | None = None) -> torch.Tensor:
    """Pad (B, C, H, W) circularly by ``pad_w`` columns and by replication by ``pad_h`` rows."""
    pad_h = pad_w if pad_h is None else pad_h
    if pad_w:
        x = torch.cat([x[..., -pad_w:], x, x[..., :pad_w]], dim=-1)
    if pad_h:
        x = F.pad(x, (0, 0, pad_h, pad_h), mode="replicate")
    return x


class SeamConv2d(nn.Conv2d):
    """``nn.Conv2d`` whose 'same' padding wraps across the seam (state dict identical to Conv2d)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1,
                 groups: int = 1, bias: bool = True) -> None:
        super().__init__(in_channels, out_channels, kernel_size, stride=stride, padding=0, groups=groups, bias=bias)
        self.seam = kernel_size // 2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(seam_pad(x, self.seam) if self.seam else x)


def conv_bn_relu(cin: int, cout: int, kernel: int = 3, stride: int = 1, groups: int = 1) -> nn.Sequential:
    """SeamConv2d (no bias) -> BatchNorm -> ReLU."""
    return nn.Sequential(SeamConv2d(cin, cout, kernel, stride, groups=groups, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


def base_grid(batch: int, height: int, width: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Network-grid coordinates (B, H, W, 2) of every cell centre (align_corners=False)."""
    x = (torch.arange(width, device=device, dtype=dtype) + 0.5) * (2.0 / width) - 1.0
    y = (torch.arange(height, device=device, dtype=dtype) + 0.5) * (2.0 / height) - 1.0
    grid = torch.stack(torch.meshgrid(x, y, indexing="xy"), dim=-1)
    return grid.expand(batch, height, width, 2)


def wrap_grid(grid: torch.Tensor) -> torch.Tensor:
    """Wrap x into (-1, 1] (seam) and clamp y to [-1, 1]."""
    return torch.stack([wrap_difference(grid[..., 0], 2.0), grid[..., 1].clamp(-1.0, 1.0)], dim=-1)


def sample_erp(features: torch.Tensor, grid: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """``grid_sample`` (align_corners=False) of (B, C, H, W) at grid (B, h, w, 2), exact across the seam.

    x is wrapped into (-1, 1] and the map padded by one column each side circularly, so a sample between
    the last and the first column interpolates between them; y outside [-1, 1] takes the border row.
    """
    width = features.shape[-1]
    padded = seam_pad(features, 1, 0)
    grid = wrap_grid(grid)
    grid = torch.stack([grid[..., 0] * (width / (width + 2.0)), grid[..., 1]], dim=-1)
    return F.grid_sample(padded, grid.to(padded.dtype), mode=mode, padding_mode="border", align_corners=False)


def upsample_erp(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear resize of (B, C, H, W) to ``size`` (h, w), continuous across the seam (exact for integer
    up-sampling factors and for down-sampling by 1/k: the seam padding must map to whole columns)."""
    h, w = size
    scale = w / x.shape[-1]
    pad = max(1, math.ceil(1.0 / scale - 1e-9))
    up = F.interpolate(seam_pad(x, pad, 0), size=(h, w + int(round(2 * pad * scale))), mode="bilinear",
                       align_corners=False)
    cut = int(round(pad * scale))
    return up[..., cut:cut + w]


def upsample_bearings(bearings: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Resize a map of unit bearings (B, 3, H, W): interpolated in 3-D, so seam-free, then renormalised."""
    return F.normalize(upsample_erp(bearings, size), dim=1)


def grid_of(bearings: torch.Tensor) -> torch.Tensor:
    """π: bearings (B, 3, H, W) -> network grid (B, H, W, 2)."""
    return bearing_to_grid(bearings.permute(0, 2, 3, 1).float())
