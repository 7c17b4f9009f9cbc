"""The EDM network (Spherical Spatial Alignment + Geodesic Flow Refinement), its configurations and weights I/O.

``EDM.forward(image_a, image_b)`` matches symmetrically: the batch is run as queries [A; B] against
references [B; A], so every prediction has batch 2B (first half A→B, second half B→A). ``EDM.match``
returns the authors' release layout: warp (B, H, 2W, 4) and certainty (B, H, 2W), the A->B half of the
width then the B->A half, each warp row (x_A, y_A, x_B, y_B) in network-grid coordinates.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
from torch import nn

from ...errors import InputError
from ...sphere import grid_to_bearing
from .decoder import EmbeddingDecoder
from .embedding import SphericalEmbedding
from .encoder import build_encoder
from .gp import GaussianProcess
from .layers import base_grid, grid_of, upsample_bearings, upsample_erp
from .refiner import Refiner

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class EdmConfig:
    """Sizes of an EDM network; per-stride tuples follow ``coarse_strides`` / ``fine_strides``."""

    name: str
    encoder: str  # "small" (XFeat layout) | "resnet50"
    coarse_strides: tuple[int, ...] = (32, 16)
    fine_strides: tuple[int, ...] = (8, 4, 2, 1)
    coarse_dims: tuple[int, ...] = (64, 64)  # projected feature channels at the coarse strides
    gp_dims: tuple[int, ...] = (64, 64)  # spherical embedding channels
    decoder_dims: tuple[int, ...] = (96, 96)
    decoder_blocks: tuple[int, ...] = (3, 3)
    fine_dims: tuple[int, ...] = (32, 16, 8, 8)  # projected feature channels at the fine strides
    refiner_dims: tuple[int, ...] = (64, 48, 24, 16)
    refiner_blocks: tuple[int, ...] = (3, 2, 1, 1)
    corr_radius: tuple[int, ...] = (3, 2, 1, 1)
    tau: float = 5.0
    sigma_n: float = 0.1
    eps: float = 1e-6
    embed_scale: float = 8.0
    size: tuple[int, int] = (640, 320)  # (width, height) the network matches at

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> "EdmConfig":
        raw = json.loads(text)
        return cls(**{f.name: tuple(raw[f.name]) if isinstance(raw[f.name], list) else raw[f.name]
                      for f in fields(cls) if f.name in raw})


CONFIGS: dict[str, EdmConfig] = {
    # CPU-sized: XFeat-layout encoder; <= 1.5 s a 640x320 pair on 2 CPU cores.
    "small": EdmConfig(name="small", encoder="small"),
    # The paper's: ResNet50 encoder, DKM-sized decoders and refiners (GPU training on Matterport3D).
    "paper": EdmConfig(name="paper", encoder="resnet50", coarse_dims=(512, 512), gp_dims=(512, 256),
                       decoder_dims=(512, 384), decoder_blocks=(5, 5), fine_dims=(512, 256, 64, 9),
                       refiner_dims=(512, 256, 64, 24), refiner_blocks=(5, 5, 3, 2), corr_radius=(3, 3, 2, 1)),
}


def _projection(cin: int, cout: int) -> nn.Module:
    return nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout))


class EDM(nn.Module):
    """Dense spherical matcher; inputs are ImageNet-normalised RGB (B, 3, H, W), H and W multiples of 32."""

    def __init__(self, config: EdmConfig | str = "small") -> None:
        super().__init__()
        self.config = CONFIGS[config] if isinstance(config, str) else config
        c = self.config
        self.encoder = build_encoder(c.encoder)
        channels = self.encoder.channels
        dims = dict(zip(c.coarse_strides + c.fine_strides, c.coarse_dims + c.fine_dims))
        self.proj = nn.ModuleDict({str(s): _projection(channels[s], d) for s, d in dims.items()})
        self.gp = GaussianProcess(c.tau, c.sigma_n, c.eps)
        self.embed = nn.ModuleDict({str(s): SphericalEmbedding(g, c.embed_scale)
                                    for s, g in zip(c.coarse_strides, c.gp_dims)})
        self.decoder = nn.ModuleDict({
            str(s): EmbeddingDecoder(g + dims[s], d, n)
            for s, g, d, n in zip(c.coarse_strides, c.gp_dims, c.decoder_dims, c.decoder_blocks)})
        self.refiner = nn.ModuleDict({
            str(s): Refiner(dims[s], d, n, r)
            for s, d, n, r in zip(c.fine_strides, c.refiner_dims, c.refiner_blocks, c.corr_radius)})

    def encoder_parameters(self) -> list[nn.Parameter]:
        return list(self.encoder.parameters())

    def stride_modules(self, stride: int) -> list[nn.Module]:
        """The head of one stride: its feature projection and its decoder (+ embedding) or refiner."""
        key = str(stride)
        heads = (self.proj, self.embed, self.decoder, self.refiner)
        found = [head[key] for head in heads if key in head]
        if not found:
            raise ValueError(f"no stride {stride} in this network (strides "
                             f"{self.config.coarse_strides + self.config.fine_strides})")
        return found

    def head_parameters(self) -> list[nn.Parameter]:
        ids = {id(p) for p in self.encoder.parameters()}
        return [p for p in self.parameters() if id(p) not in ids]

    def forward(self, image_a: torch.Tensor, image_b: torch.Tensor,
                min_stride: int = 1) -> dict[int, dict[str, torch.Tensor]]:
        """Predictions per stride: ``bearing`` (2B, 3, h, w) unit vectors in the other image, ``logit``
        (2B, 1, h, w) certainty logits, and at fine strides ``grid`` (2B, h, w, 2).

        ``min_stride`` stops after that stride (training the coarse stages first is ~3x faster without the
        stride-2 and stride-1 refiners, which cost most of the time at full resolution)."""
        b = image_a.shape[0]
        feats = self.encoder(torch.cat([image_a, image_b]))
        query = {int(s): proj(feats[int(s)]) for s, proj in self.proj.items()}
        ref = {s: torch.cat([f[b:], f[:b]]) for s, f in query.items()}
        preds: dict[int, dict[str, torch.Tensor]] = {}
        bearing = logit = None
        for s in self.config.coarse_strides:
            if s < min_stride:
                break
            fa, fb = query[s], ref[s]
            h, w = fa.shape[-2:]
            if bearing is not None:
                bearing, logit = upsample_bearings(bearing.detach(), (h, w)), upsample_erp(logit.detach(), (h, w))
            mu = self.gp(fa, fb, self.embed[str(s)](2 * b, fb.shape[-2], fb.shape[-1], fb.device))
            bearing, logit = self.decoder[str(s)](mu.to(fa.dtype), fa, bearing, logit)
            preds[s] = {"bearing": bearing, "logit": logit}
        for s in self.config.fine_strides:
            if s < min_stride:
                break
            fa, fb = query[s], ref[s]
            h, w = fa.shape[-2:]
            bearing, logit = upsample_bearings(bearing.detach(), (h, w)), upsample_erp(logit.detach(), (h, w))
            grid, logit = self.refiner[str(s)](fa, fb, grid_of(bearing), logit)
            bearing = grid_to_bearing(grid).permute(0, 3, 1, 2)
            preds[s] = {"bearing": bearing, "logit": logit, "grid": grid}
        return preds

    @torch.inference_mode()
    def match(self, image_a: torch.Tensor, image_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Warp (B, H, 2W, 4) and certainty (B, H, 2W) in the release layout: ``[:, :, :W]`` = (grid in A,
        match in B), ``[:, :, W:]`` = (match in A, grid in B); normalised ERP coordinates, x = θ/π, y = 2φ/π."""
        b, _, height, width = image_a.shape
        final = self(image_a, image_b)[min(self.config.coarse_strides + self.config.fine_strides)]
        bearing, logit = final["bearing"].float(), final["logit"].float()
        if bearing.shape[-2:] != (height, width):
            bearing, logit = upsample_bearings(bearing, (height, width)), upsample_erp(logit, (height, width))
        grid = grid_of(bearing)
        certainty = torch.sigmoid(logit[:, 0])
        own = base_grid(b, height, width, grid.device)
        warp = torch.cat([torch.cat([own, grid[:b]], -1), torch.cat([grid[b:], own], -1)], dim=2)
        return warp, torch.cat([certainty[:b], certainty[b:]], dim=2)


def normalise_images(images: torch.Tensor) -> torch.Tensor:
    """RGB in [0, 1] (B, 3, H, W) -> ImageNet-normalised, the network's (and the release's) input."""
    mean = torch.tensor(IMAGENET_MEAN, device=images.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=images.device).view(1, 3, 1, 1)
    return (images - mean) / std


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def save_weights(model: EDM, path: str | Path, metadata: dict[str, str] | None = None) -> None:
    """safetensors file with the state dict and the config (metadata ``config``)."""
    from safetensors.torch import save_file

    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(path), metadata={"config": model.config.to_json(), **(metadata or {})})


def load_model(path: str | Path, device: str | torch.device = "cpu") -> EDM:
    """An :class:`EDM` from a safetensors file written by :func:`save_weights` (no pickle)."""
    from safetensors import SafetensorError, safe_open
    from safetensors.torch import load_file

    try:
        with safe_open(str(path), framework="pt") as f:
            config = EdmConfig.from_json((f.metadata() or {})["config"])
        model = EDM(config)
        model.load_state_dict(load_file(str(path)))
    except (OSError, ValueError, KeyError, RuntimeError, SafetensorError) as error:
        reason = f"no config ({error})" if isinstance(error, KeyError) else str(error).splitlines()[0]
        raise InputError(f"{path}: not EDM weights written by `edm-sfm train` (safetensors: {reason})") from None
    return model.to(device).eval()
