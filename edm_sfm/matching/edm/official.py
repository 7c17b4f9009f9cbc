"""The authors' EDM release (a TorchScript ``model.pt``, trained on Matterport3D, not redistributable)
behind the matcher protocol: ``load_matcher("edm", weights="model.pt")``.

The release takes ImageNet-normalised RGB at 640x320, batch 1, and answers
``warp, certainty = model.match(A, B, device=dev, DK_erp=True)`` with warp (H, 2W, 4) and certainty (H, 2W)
in DKM's symmetric layout (A->B and B->A side by side, see :mod:`edm_sfm.matching.edm.model`) - the layout this
package's own network returns, so both share the sampling of :class:`~edm_sfm.matching.edm.warp.WarpMatcher`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ...errors import InputError
from .warp import WarpMatcher


class OfficialEdmMatcher(WarpMatcher):
    """``OfficialEdmMatcher(weights, device="auto", sample="paper", threshold=0.8, num_matches=5000, ...)``."""

    name = "edm-official"

    def __init__(self, weights: str | Path, **options) -> None:
        super().__init__(**options)
        path = Path(weights)
        if not path.exists():
            raise InputError(f"EDM release not found: {path}")
        try:
            self.model = torch.jit.load(str(path), map_location=self.device).eval()
        except RuntimeError as error:
            raise InputError(f"{path} is not a TorchScript module: {error}") from error
        if not hasattr(self.model, "match"):
            raise InputError(f"{path} has no match(A, B, device=, DK_erp=) method")

    def _warp(self, image_a: torch.Tensor, image_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        try:
            warp, certainty = self.model.match(image_a, image_b, device=self.device, DK_erp=True)
        except RuntimeError:  # a release scripted with `device: str`
            warp, certainty = self.model.match(image_a, image_b, device=str(self.device), DK_erp=True)
        warp, certainty = warp.squeeze(0) if warp.ndim == 4 else warp, certainty.squeeze(0)
        if certainty.ndim == 3:
            certainty = certainty.squeeze(-1)
        height, width = image_a.shape[-2:]
        if warp.shape != (height, 2 * width, 4) or certainty.shape != (height, 2 * width):
            raise InputError(f"the release returned warp {tuple(warp.shape)} and certainty "
                             f"{tuple(certainty.shape)}; expected ({height}, {2 * width}, 4) and "
                             f"({height}, {2 * width})")
        return warp.float(), certainty.float()
