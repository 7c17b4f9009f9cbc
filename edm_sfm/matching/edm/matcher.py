"""The EDM matcher: this package's network (``edm_small.safetensors`` by default) behind :class:`WarpMatcher`."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ...errors import InputError
from .model import EDM, load_model
from .warp import WarpMatcher, prepare_images

WEIGHTS_DIR = Path(__file__).parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "edm_small.safetensors"


class EdmMatcher(WarpMatcher):
    """``load_matcher("edm", weights=None, device="auto", sample="paper", threshold=0.8, num_matches=5000,
    dense_step=4, size=None, precision="auto", seed=0)``.

    ``weights``: a safetensors file from ``edm-sfm train`` (default: the shipped ``edm_small.safetensors``);
    ``model``: an :class:`EDM` instance instead (tests, benchmarks); ``size``: the matching resolution
    (default: the one the weights were trained at, ``config.size``); ``precision``: "auto" (bf16 on CUDA,
    fp32 on CPU), "fp32", "fp16", "bf16".
    """

    name = "edm"

    def __init__(self, weights: str | Path | None = None, model: EDM | None = None, precision: str = "auto",
                 size: tuple[int, int] | None = None, **options) -> None:
        if model is None:
            path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
            if not path.exists():
                raise InputError(f"EDM weights not found: {path} (train some with `edm-sfm train`, or pass "
                                 "weights=PATH; a TorchScript model.pt of the authors goes through the "
                                 "official adapter)")
            model = load_model(path)
        super().__init__(size=tuple(size or model.config.size), **options)
        self.model = model.to(self.device).eval()
        if precision == "auto":
            precision = "bf16" if self.device.type == "cuda" else "fp32"
        self.dtype = {"fp32": None, "fp16": torch.float16, "bf16": torch.bfloat16}[precision]

    def _warp(self, image_a: torch.Tensor, image_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.autocast(self.device.type, dtype=self.dtype or torch.float32, enabled=self.dtype is not None):
            warp, certainty = self.model.match(image_a, image_b)
        return warp[0], certainty[0]

    def match_batch(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Warps and certainties of several pairs in one forward pass (network size)."""
        a = prepare_images([p[0] for p in pairs], self.size, self.device)
        b = prepare_images([p[1] for p in pairs], self.size, self.device)
        with torch.inference_mode(), torch.autocast(self.device.type, dtype=self.dtype or torch.float32,
                                                    enabled=self.dtype is not None):
            warp, certainty = self.model.match(a, b)
        return [(w.float().cpu().numpy(), c.float().cpu().numpy()) for w, c in zip(warp, certainty)]
