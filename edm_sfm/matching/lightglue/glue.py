"""LightGlue (Lindenberger et al., 2023): attention over two sets of keypoints, here written for edm-sfm so
that it loads the authors' real-image weights (``aliked_lightglue``, ``disk_lightglue``).

Each layer is self-attention within an image (rotary encoding of keypoint positions) followed by
cross-attention between the images; an assignment layer scores every keypoint pair by a double softmax of
descriptor similarities plus per-keypoint matchability. Matches are mutual best assignments above a
threshold. Adaptive depth and width (the paper's inference scheme, on by default): after each layer a small
head says how sure every keypoint is; the network stops once nearly all are sure (``depth_confidence``), and
keypoints that are sure and unmatchable leave the attention (``width_confidence``). On a CPU that is most of
the time of a pair that matches easily or not at all.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .weights import load_state_dict


def _rotate_pairs(x: torch.Tensor) -> torch.Tensor:
    """(x1, x2) -> (-x2, x1) for consecutive channel pairs."""
    pairs = x.unflatten(-1, (-1, 2))
    return torch.stack((-pairs[..., 1], pairs[..., 0]), dim=-1).flatten(start_dim=-2)


class PositionEncoding(nn.Module):
    """Learned Fourier features of 2-D positions as rotary (cos, sin) pairs, one per head channel."""

    def __init__(self, head_dim: int):
        super().__init__()
        self.Wr = nn.Linear(2, head_dim // 2, bias=False)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """(B, N, 2) normalised positions -> (2, B, 1, N, head_dim) cosines and sines."""
        projected = self.Wr(points)
        return torch.stack([projected.cos(), projected.sin()]).unsqueeze(-3).repeat_interleave(2, dim=-1)


def _rotary(encoding: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return x * encoding[0] + _rotate_pairs(x) * encoding[1]


def _ffn(dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(2 * dim, 2 * dim), nn.LayerNorm(2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))


class SelfBlock(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.Wqkv = nn.Linear(dim, 3 * dim)
        self.out_proj = nn.Linear(dim, dim)
        self.ffn = _ffn(dim)

    def forward(self, x: torch.Tensor, encoding: torch.Tensor) -> torch.Tensor:
        qkv = self.Wqkv(x).unflatten(-1, (self.heads, -1, 3)).transpose(1, 2)  # (B, heads, N, head_dim, 3)
        q, k, v = _rotary(encoding, qkv[..., 0]), _rotary(encoding, qkv[..., 1]), qkv[..., 2]
        context = F.scaled_dot_product_attention(q.contiguous(), k.contiguous(), v.contiguous())
        message = self.out_proj(context.transpose(1, 2).flatten(start_dim=-2))
        return x + self.ffn(torch.cat([x, message], -1))


class CrossBlock(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.to_qk, self.to_v, self.to_out = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.ffn = _ffn(dim)

    def forward(self, x0: torch.Tensor, x1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        def heads(t: torch.Tensor) -> torch.Tensor:
            return t.unflatten(-1, (self.heads, -1)).transpose(1, 2)

        qk0, qk1 = heads(self.to_qk(x0)), heads(self.to_qk(x1))  # shared: the similarity is symmetric
        v0, v1 = heads(self.to_v(x0)), heads(self.to_v(x1))
        m0 = F.scaled_dot_product_attention(qk0, qk1, v1)  # fused kernels: 2x faster than the explicit matrix
        m1 = F.scaled_dot_product_attention(qk1, qk0, v0)
        m0, m1 = (self.to_out(m.transpose(1, 2).flatten(start_dim=-2)) for m in (m0, m1))
        return x0 + self.ffn(torch.cat([x0, m0], -1)), x1 + self.ffn(torch.cat([x1, m1], -1))


class TransformerLayer(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.self_attn, self.cross_attn = SelfBlock(dim, heads), CrossBlock(dim, heads)

    def forward(self, d0, d1, e0, e1):
        return self.cross_attn(self.self_attn(d0, e0), self.self_attn(d1, e1))


class MatchAssignment(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.matchability = nn.Linear(dim, 1)
        self.final_proj = nn.Linear(dim, dim)

    def forward(self, d0: torch.Tensor, d1: torch.Tensor) -> torch.Tensor:
        """Log assignment (B, M, N) of matched pairs (without the dustbin row and column)."""
        scale = d0.shape[-1] ** -0.25
        sim = torch.einsum("bmd,bnd->bmn", self.final_proj(d0) * scale, self.final_proj(d1) * scale)
        z0, z1 = self.matchability(d0), self.matchability(d1)
        certainty = F.logsigmoid(z0) + F.logsigmoid(z1).transpose(1, 2)
        return F.log_softmax(sim, 2) + F.log_softmax(sim, 1) + certainty


class LightGlue(nn.Module):
    """``LightGlue("aliked")`` or ``LightGlue("disk")``: the matcher trained for that detector's descriptors
    (128-d), in eval mode."""

    input_dims = {"aliked": 128, "disk": 128}

    def __init__(self, features: str = "aliked", dim: int = 256, heads: int = 4, layers: int = 9,
                 depth_confidence: float = 0.95, width_confidence: float = 0.99):
        super().__init__()
        self.depth_confidence, self.width_confidence = depth_confidence, width_confidence
        self.input_proj = nn.Linear(self.input_dims[features], dim)
        self.posenc = PositionEncoding(dim // heads)
        self.transformers = nn.ModuleList(TransformerLayer(dim, heads) for _ in range(layers))
        self.log_assignment = nn.ModuleList(MatchAssignment(dim) for _ in range(layers))
        self.token_confidence = nn.ModuleList(nn.Sequential(nn.Linear(dim, 1), nn.Sigmoid()) for _ in range(layers - 1))
        state = load_state_dict(f"{features}_lightglue")
        for i in range(layers):  # older files name the blocks self_attn.i / cross_attn.i
            state = {k.replace(f"self_attn.{i}.", f"transformers.{i}.self_attn.")
                      .replace(f"cross_attn.{i}.", f"transformers.{i}.cross_attn."): v for k, v in state.items()}
        # older files also hold an unused scale per assignment layer (log_assignment.i.r, all 1)
        unused = {k for k in state
                  if k == "confidence_thresholds" or (k.startswith("log_assignment.") and k.endswith(".r"))}
        state = {k.replace(".token.", "."): v for k, v in state.items() if k not in unused}
        self.load_state_dict(state)
        self.eval()

    def _sure(self, layer: int) -> float:
        """The confidence above which a keypoint counts as sure after ``layer`` (stricter early on)."""
        return min(0.8 + 0.1 * math.exp(-4.0 * layer / len(self.transformers)), 1.0)

    @staticmethod
    def normalize(points: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """Pixel positions (.., N, 2) of an image (width, height) -> centred, divided by half the long side."""
        size_t = torch.tensor(size, dtype=points.dtype, device=points.device)
        return (points - size_t / 2) / (size_t.max() / 2)

    @torch.no_grad()
    def forward(self, points0: torch.Tensor, desc0: torch.Tensor, points1: torch.Tensor, desc1: torch.Tensor,
                threshold: float = 0.1) -> tuple[torch.Tensor, torch.Tensor]:
        """Match normalised positions (M,2)/(N,2) with descriptors (M,D)/(N,D): index pairs (K,2), scores (K,)."""
        if len(points0) == 0 or len(points1) == 0:
            return torch.zeros((0, 2), dtype=torch.long), torch.zeros(0)
        d0, d1 = self.input_proj(desc0[None]), self.input_proj(desc1[None])
        e0, e1 = self.posenc(points0[None]), self.posenc(points1[None])
        ids0 = torch.arange(len(points0), device=d0.device)  # the keypoints still in the attention
        ids1 = torch.arange(len(points1), device=d0.device)
        total = len(points0) + len(points1)
        for i, layer in enumerate(self.transformers):
            d0, d1 = layer(d0, d1, e0, e1)
            if i == len(self.transformers) - 1 or self.depth_confidence < 0:
                continue
            sure = self._sure(i)
            c0, c1 = self.token_confidence[i](d0)[0, :, 0], self.token_confidence[i](d1)[0, :, 0]
            if 1.0 - float((c0 < sure).sum() + (c1 < sure).sum()) / total > self.depth_confidence:
                break  # pruned keypoints count as sure
            if self.width_confidence > 0:
                matchable = 1.0 - self.width_confidence
                keep0 = (torch.sigmoid(self.log_assignment[i].matchability(d0))[0, :, 0] > matchable) | (c0 <= sure)
                keep1 = (torch.sigmoid(self.log_assignment[i].matchability(d1))[0, :, 0] > matchable) | (c1 <= sure)
                d0, e0, ids0 = d0[:, keep0], e0[..., keep0, :], ids0[keep0]
                d1, e1, ids1 = d1[:, keep1], e1[..., keep1, :], ids1[keep1]
            if len(ids0) == 0 or len(ids1) == 0:
                return torch.zeros((0, 2), dtype=torch.long), torch.zeros(0)
        scores = self.log_assignment[i](d0, d1)[0]
        best0, best1 = scores.max(dim=1), scores.max(dim=0)
        index0 = torch.arange(len(ids0), device=scores.device)
        mutual = best1.indices[best0.indices] == index0
        probability = best0.values.exp()
        keep = mutual & (probability > threshold)
        return torch.stack([ids0[keep], ids1[best0.indices[keep]]], dim=1), probability[keep]
