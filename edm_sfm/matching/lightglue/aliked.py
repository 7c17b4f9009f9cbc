"""ALIKED (Zhao et al., 2023): a small keypoint detector and descriptor, here written for edm-sfm so that
it loads the authors' real-image weights without torchvision.

Network: four encoder blocks (two plain, two with deformable 3x3 convolutions) at strides 1, 2, 8 and 32,
their features projected to ``dim/4`` channels each, upsampled and concatenated into a dense ``dim``-channel
map; a score head gives the keypoint score map. Keypoints are local maxima of the score map (NMS), refined
by a soft-argmax in their 5x5 window; each descriptor is sampled at ``M`` learned offsets around its keypoint
(the sparse deformable descriptor head) and aggregated by ``M`` learned matrices.

Coordinates: :meth:`Aliked.detect` returns keypoints in pixels with pixel centres at +0.5 (:mod:`edm_sfm.sphere`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .keypoints import Keypoints, strongest
from .weights import load_state_dict

# name: (c1, c2, c3, c4 = dim, descriptor kernel K, sample positions M)
CONFIGS = {
    "aliked-t16": (8, 16, 32, 64, 3, 16),
    "aliked-n16": (16, 32, 64, 128, 3, 16),
    "aliked-n16rot": (16, 32, 64, 128, 3, 16),
    "aliked-n32": (16, 32, 64, 128, 3, 32),
}


def deform_conv2d(x: torch.Tensor, offset: torch.Tensor, weight: torch.Tensor, padding: int = 1) -> torch.Tensor:
    """Deformable convolution (stride 1, no mask) by bilinear sampling, zero outside the image.

    ``offset`` (B, 2*kh*kw, H, W) holds (dy, dx) per kernel tap in row-major tap order, the layout of
    torchvision's ``deform_conv2d``; ``weight`` is (Cout, Cin, kh, kw).
    """
    b, c, h, w = x.shape
    c_out, _, kh, kw = weight.shape
    taps = kh * kw
    offset = offset.view(b, taps, 2, h, w)
    ky, kx = torch.meshgrid(torch.arange(kh, device=x.device), torch.arange(kw, device=x.device), indexing="ij")
    ys = torch.arange(h, device=x.device, dtype=x.dtype).view(1, 1, h, 1)
    xs = torch.arange(w, device=x.device, dtype=x.dtype).view(1, 1, 1, w)
    sample_y = ys + (ky.reshape(1, taps, 1, 1) - padding) + offset[:, :, 0]  # (B, taps, H, W), pixel rows
    sample_x = xs + (kx.reshape(1, taps, 1, 1) - padding) + offset[:, :, 1]
    grid = torch.stack([(2 * sample_x + 1) / w - 1, (2 * sample_y + 1) / h - 1], dim=-1)  # align_corners=False
    sampled = F.grid_sample(x, grid.view(b, taps * h, w, 2), mode="bilinear", padding_mode="zeros",
                            align_corners=False).view(b, c, taps, h, w)
    return torch.einsum("bcthw,oct->bohw", sampled, weight.reshape(c_out, c, taps))


class DeformConv(nn.Module):
    """3x3 deformable convolution whose offsets come from a plain 3x3 convolution of the input."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.offset_conv = nn.Conv2d(c_in, 18, 3, padding=1, bias=True)
        self.regular_conv = nn.Conv2d(c_in, c_out, 3, padding=1, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        limit = max(x.shape[2:]) / 4.0
        offset = self.offset_conv(x).clamp(-limit, limit)
        return deform_conv2d(x, offset, self.regular_conv.weight)


def _conv3x3(c_in: int, c_out: int, deformable: bool) -> nn.Module:
    return DeformConv(c_in, c_out) if deformable else nn.Conv2d(c_in, c_out, 3, padding=1, bias=False)


class ConvBlock(nn.Module):
    """Two 3x3 convolutions with batch norm and SELU."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.conv1, self.bn1 = _conv3x3(c_in, c_out, False), nn.BatchNorm2d(c_out)
        self.conv2, self.bn2 = _conv3x3(c_out, c_out, False), nn.BatchNorm2d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.selu(self.bn2(self.conv2(F.selu(self.bn1(self.conv1(x))))))


class ResBlock(nn.Module):
    """A residual block of two 3x3 (optionally deformable) convolutions and a 1x1 projection shortcut."""

    def __init__(self, c_in: int, c_out: int, deformable: bool):
        super().__init__()
        self.conv1, self.bn1 = _conv3x3(c_in, c_out, deformable), nn.BatchNorm2d(c_out)
        self.conv2, self.bn2 = _conv3x3(c_out, c_out, deformable), nn.BatchNorm2d(c_out)
        self.downsample = nn.Conv2d(c_in, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.bn2(self.conv2(F.selu(self.bn1(self.conv1(x)))))
        return F.selu(out + self.downsample(x))


class DescriptorHead(nn.Module):
    """Sparse deformable descriptor head: ``M`` sample offsets from the KxK feature patch of a keypoint."""

    def __init__(self, dim: int, kernel: int, positions: int):
        super().__init__()
        self.kernel, self.positions = kernel, positions
        self.offset_conv = nn.Sequential(nn.Conv2d(dim, 2 * positions, kernel), nn.SELU(),
                                         nn.Conv2d(2 * positions, 2 * positions, 1))
        self.sf_conv = nn.Conv2d(dim, dim, 1, bias=False)
        self.agg_weights = nn.Parameter(torch.zeros(positions, dim, dim))

    def forward(self, features: torch.Tensor, keypoints: torch.Tensor) -> torch.Tensor:
        """Unit descriptors (N, dim) of one image's dense ``features`` (dim, H, W) at ``keypoints`` (N, 2),
        pixel coordinates with centres at integers."""
        dim, h, w = features.shape
        n, k = len(keypoints), self.kernel
        corner = (keypoints.long() - (k - 1) // 2)
        corner[:, 0] = corner[:, 0].clamp(0, w - 1 - k)
        corner[:, 1] = corner[:, 1].clamp(0, h - 1 - k)
        steps = torch.arange(k, device=features.device)
        rows = (corner[:, 1, None] + steps)[:, :, None].expand(n, k, k)
        cols = (corner[:, 0, None] + steps)[:, None, :].expand(n, k, k)
        patches = features[:, rows, cols].permute(1, 0, 2, 3)  # (N, dim, K, K)
        limit = max(h, w) / 4.0
        offsets = self.offset_conv(patches).clamp(-limit, limit)[:, :, 0, 0].view(n, 2, self.positions)
        positions = keypoints[:, :, None] + offsets  # (N, 2 = xy, M)
        scale = torch.tensor([w - 1, h - 1], dtype=features.dtype, device=features.device).view(1, 2, 1)
        grid = (2.0 * positions / scale - 1.0).permute(0, 2, 1).reshape(1, n * self.positions, 1, 2)
        sampled = F.grid_sample(features[None], grid, mode="bilinear", align_corners=True)  # (1, dim, N*M, 1)
        sampled = sampled.view(dim, n, self.positions, 1).permute(1, 0, 2, 3)
        sampled = F.selu(self.sf_conv(sampled))[..., 0]  # (N, dim, M)
        return F.normalize(torch.einsum("ncp,pcd->nd", sampled, self.agg_weights), dim=1)


def _nms(scores: torch.Tensor, radius: int) -> torch.Tensor:
    """Scores (B,1,H,W) kept only at local maxima of a (2r+1)^2 window (two suppression passes)."""
    def pool(t: torch.Tensor) -> torch.Tensor:
        return F.max_pool2d(t, 2 * radius + 1, stride=1, padding=radius)

    zeros = torch.zeros_like(scores)
    keep = scores == pool(scores)
    for _ in range(2):
        suppressed = pool(keep.float()) > 0
        rest = torch.where(suppressed, zeros, scores)
        keep = keep | ((rest == pool(rest)) & ~suppressed)
    return torch.where(keep, scores, zeros)


class Aliked(nn.Module):
    """``Aliked("aliked-n16")``: the network with the wheel's weights, in eval mode."""

    def __init__(self, name: str = "aliked-n16", nms_radius: int = 2, temperature: float = 0.1):
        super().__init__()
        if name not in CONFIGS:
            raise ValueError(f"unknown ALIKED model {name!r} (choose from: {', '.join(CONFIGS)})")
        c1, c2, c3, dim, kernel, positions = CONFIGS[name]
        self.name, self.radius, self.temperature = name, nms_radius, temperature
        self.block1 = ConvBlock(3, c1)
        self.block2 = ResBlock(c1, c2, deformable=False)
        self.block3 = ResBlock(c2, c3, deformable=True)
        self.block4 = ResBlock(c3, dim, deformable=True)
        self.conv1, self.conv2, self.conv3, self.conv4 = (nn.Conv2d(c, dim // 4, 1, bias=False)
                                                          for c in (c1, c2, c3, dim))
        self.score_head = nn.Sequential(
            nn.Conv2d(dim, 8, 1, bias=False), nn.SELU(), nn.Conv2d(8, 4, 3, padding=1, bias=False), nn.SELU(),
            nn.Conv2d(4, 4, 3, padding=1, bias=False), nn.SELU(), nn.Conv2d(4, 1, 3, padding=1, bias=False))
        self.desc_head = DescriptorHead(dim, kernel, positions)
        self.load_state_dict(load_state_dict(name))
        self.eval()

    def dense(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Unit feature map (B, dim, H, W) and score map (B, 1, H, W) of RGB images in [0, 1] (B, 3, H, W)."""
        h, w = image.shape[2:]
        pad_h, pad_w = (-h) % 32, (-w) % 32
        pads = (pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2)
        x1 = self.block1(F.pad(image, pads, mode="replicate"))
        x2 = self.block2(F.avg_pool2d(x1, 2))
        x3 = self.block3(F.avg_pool2d(x2, 4))
        x4 = self.block4(F.avg_pool2d(x3, 4))
        size = x1.shape[2:]
        parts = [F.selu(self.conv1(x1))]
        for conv, x in ((self.conv2, x2), (self.conv3, x3), (self.conv4, x4)):
            parts.append(F.interpolate(F.selu(conv(x)), size=size, mode="bilinear", align_corners=True))
        features = torch.cat(parts, dim=1)
        scores = torch.sigmoid(self.score_head(features))
        crop = (slice(None), slice(None), slice(pads[2], pads[2] + h), slice(pads[0], pads[0] + w))
        return F.normalize(features, dim=1)[crop], scores[crop]

    def _refine(self, scores: torch.Tensor, index: torch.Tensor, width: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Soft-argmax sub-pixel positions (centres at integers) and interpolated scores of NMS maxima."""
        r = self.radius
        windows = F.unfold(scores[None, None], 2 * r + 1, padding=r)[0].t()[index]  # (N, (2r+1)^2)
        steps = torch.arange(-r, r + 1, dtype=scores.dtype, device=scores.device)
        grid_y, grid_x = torch.meshgrid(steps, steps, indexing="ij")
        grid = torch.stack([grid_x.reshape(-1), grid_y.reshape(-1)], dim=1)  # (x, y) per window cell
        weights = ((windows - windows.max(dim=1, keepdim=True).values) / self.temperature).exp()
        residual = weights @ grid / weights.sum(dim=1, keepdim=True)
        points = torch.stack([index % width, index // width], dim=1).to(scores.dtype) + residual
        h, w = scores.shape
        norm = torch.stack([points[:, 0] / (w - 1), points[:, 1] / (h - 1)], dim=1) * 2 - 1
        values = F.grid_sample(scores[None, None], norm.view(1, 1, -1, 2), mode="bilinear", align_corners=True)
        return points, values.view(-1)

    @torch.no_grad()
    def detect(self, image: torch.Tensor, max_keypoints: int = 4096, threshold: float = 0.2,
               valid: torch.Tensor | None = None) -> Keypoints:
        """Keypoints of one RGB image in [0, 1] (3, H, W): NMS maxima above ``threshold`` (the best
        ``max_keypoints`` by score), optionally only where the bool map ``valid`` (H, W) is True."""
        features, score_map = self.dense(image[None])
        scores = score_map[0, 0]
        h, w = scores.shape
        nms = _nms(score_map, self.radius)[0, 0]
        r = self.radius
        nms[:r], nms[-r:], nms[:, :r], nms[:, -r:] = 0, 0, 0, 0
        if valid is not None:
            nms = torch.where(valid, nms, torch.zeros_like(nms))
        index = strongest(nms, nms > 0, threshold, max_keypoints)
        points, values = self._refine(scores, index, w)
        descriptors = self.desc_head(features[0], points) if len(points) else features.new_zeros((0, features.shape[1]))
        return Keypoints(points + 0.5, descriptors, values)
