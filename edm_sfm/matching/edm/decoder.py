"""Embedding decoder (DKM's: residual blocks with channel attention) -> coarse bearings and certainty."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .layers import SeamConv2d


class ChannelAttentionBlock(nn.Module):
    """x + SE(conv-BN-ReLU-conv-BN(x)), squeeze-and-excitation channel attention."""

    def __init__(self, dim: int, reduction: int = 4) -> None:
        super().__init__()
        self.body = nn.Sequential(SeamConv2d(dim, dim, 3, bias=False), nn.BatchNorm2d(dim), nn.ReLU(inplace=True),
                                  SeamConv2d(dim, dim, 3, bias=False), nn.BatchNorm2d(dim))
        self.attention = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(dim, dim // reduction, 1),
                                       nn.ReLU(inplace=True), nn.Conv2d(dim // reduction, dim, 1), nn.Sigmoid())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.body(x)
        return torch.relu(x + y * self.attention(y))


class EmbeddingDecoder(nn.Module):
    """(μ ⊕ f_A ⊕ previous bearing and logit) -> unit bearings Ŝ (B, 3, h, w) and certainty logits (B, 1, h, w)."""

    def __init__(self, in_dim: int, dim: int, blocks: int) -> None:
        super().__init__()
        self.inp = nn.Sequential(nn.Conv2d(in_dim + 4, dim, 1), nn.BatchNorm2d(dim), nn.ReLU(inplace=True))
        self.blocks = nn.Sequential(*[ChannelAttentionBlock(dim) for _ in range(blocks)])
        self.out = nn.Conv2d(dim, 4, 1)

    def forward(self, mu: torch.Tensor, feat_a: torch.Tensor, prev_bearing: torch.Tensor | None,
                prev_logit: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        b, _, h, w = feat_a.shape
        if prev_bearing is None:
            prev_bearing = feat_a.new_zeros(b, 3, h, w)
            prev_logit = feat_a.new_zeros(b, 1, h, w)
        out = self.out(self.blocks(self.inp(torch.cat([mu, feat_a, prev_bearing, prev_logit], 1))))
        bearing = F.normalize(out[:, :3].float() + prev_bearing.float(), dim=1, eps=1e-6)
        return bearing, out[:, 3:].float() + prev_logit.float()
