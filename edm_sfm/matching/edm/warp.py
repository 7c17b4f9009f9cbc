"""Dense matchers that predict a warp between two ERP panoramas (EDM, and the authors' TorchScript release):
the shared :class:`WarpMatcher` that turns a warp into :class:`~edm_sfm.matching.base.Matches`, with the image
preparation, warp resizing and photometric refinement they share."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
import torch

from ...errors import InputError
from ...sphere import bearing_to_grid, grid_to_bearing, grid_to_pixel
from ..base import Matches
from ..device import resolve_device
from ..refine import refine_warp
from .layers import base_grid, upsample_bearings, upsample_erp
from .model import normalise_images
from .sampling import SAMPLE_MODES, sample_warp

REFINE_WIDTH = 640  # the width the photometric refinement of matches works at


def prepare_images(rgbs: Sequence[np.ndarray], size: tuple[int, int], device: torch.device) -> torch.Tensor:
    """HxWx3 uint8 RGB ERP images -> ImageNet-normalised (B, 3, h, w) at ``size`` (w, h)."""
    out = []
    for rgb in rgbs:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise InputError(f"expected an HxWx3 RGB image, got shape {rgb.shape}")
        if (rgb.shape[1], rgb.shape[0]) != tuple(size):
            rgb = cv2.resize(rgb, tuple(size), interpolation=cv2.INTER_AREA)
        out.append(torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1))
    return normalise_images(torch.stack(out).to(device).float() / 255.0)


def resize_warp(warp: torch.Tensor, certainty: torch.Tensor, size_a: tuple[int, int],
                size_b: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Upsample one warp (H, 2W, 4) / certainty (H, 2W) so its A half has A's size and its B half B's
    ((w, h) each, equal heights); matches are interpolated as 3-D bearings, so across the seam too."""
    if size_a[1] != size_b[1]:
        raise InputError("the two panoramas must have the same height to share one warp")
    width = warp.shape[1] // 2
    halves = []
    for matched, cert, (w, h), own_first in ((warp[:, :width, 2:], certainty[:, :width], size_a, True),
                                             (warp[:, width:, :2], certainty[:, width:], size_b, False)):
        bearings = grid_to_bearing(matched.float()).permute(2, 0, 1)[None]
        matched = bearing_to_grid(upsample_bearings(bearings, (h, w))[0].permute(1, 2, 0))
        own = base_grid(1, h, w, warp.device)[0]
        halves.append((torch.cat([own, matched] if own_first else [matched, own], -1),
                       upsample_erp(cert[None, None].float(), (h, w))[0, 0]))
    return torch.cat([halves[0][0], halves[1][0]], 1), torch.cat([halves[0][1], halves[1][1]], 1)


class WarpMatcher:
    """A dense matcher: subclasses give ``_warp(A, B)`` on prepared (1, 3, h, w) tensors; this class samples
    the warp into :class:`Matches` in the pixels of the input images.

    ``refine`` (pixels at ``REFINE_WIDTH``; 0: off): before sampling, both halves of the warp are refined
    photometrically at that width (:func:`~edm_sfm.matching.refine.refine_warp`) and only the matches that
    moved to a sure correlation peak are sampled (all, when fewer than ``refine_min_kept`` certain ones did:
    a textureless pair keeps the network's matches)."""

    name = "warp"
    dense_matches = True  # sampled from a dense warp: false matches are locally coherent (see is_dense)

    def __init__(self, device: str | None = "auto", size: tuple[int, int] = (640, 320), sample: str = "paper",
                 threshold: float = 0.8, num_matches: int | None = 5000, dense_step: int = 4, seed: int = 0,
                 upsample: bool = True, refine: int = 4, refine_window: int = 9, refine_min_ncc: float = 0.6,
                 refine_min_kept: int = 500) -> None:
        if sample not in SAMPLE_MODES:
            raise InputError(f"unknown sampling {sample!r} (choose from {', '.join(SAMPLE_MODES)})")
        if refine < 0 or refine_window < 3 or refine_window % 2 == 0:
            raise InputError("refine must be >= 0 pixels and refine_window odd and >= 3")
        self.device = resolve_device(device)
        self.size, self.sample, self.threshold = tuple(size), sample, threshold
        self.num_matches, self.dense_step, self.seed, self.upsample = num_matches, dense_step, seed, upsample
        self.refine, self.refine_window, self.refine_min_ncc = refine, refine_window, refine_min_ncc
        self.refine_min_kept = refine_min_kept

    def _warp(self, image_a: torch.Tensor, image_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def match_warp(self, rgb_a: np.ndarray, rgb_b: np.ndarray,
                   upsample: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Warp (h, 2w, 4) and certainty (h, 2w) in the release layout; (h, w) the network size, or with
        ``upsample`` (default: the matcher's) and larger inputs, the inputs' size (the warp upsampled)."""
        images = prepare_images([rgb_a, rgb_b], self.size, self.device)
        with torch.inference_mode():
            warp, certainty = self._warp(images[:1], images[1:])
            size_a, size_b = (rgb_a.shape[1], rgb_a.shape[0]), (rgb_b.shape[1], rgb_b.shape[0])
            if (self.upsample if upsample is None else upsample) and (size_a != self.size or size_b != self.size) \
                    and size_a[1] == size_b[1] and size_a[0] >= self.size[0]:
                warp, certainty = resize_warp(warp, certainty, size_a, size_b)
        return warp.float().cpu().numpy(), certainty.float().cpu().numpy()

    def dense(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A -> B half of the warp for dense triangulation: the network-grid coordinate in B of every pixel
        centre of A (h, w, 2) and its certainty (h, w)."""
        warp, certainty = self.match_warp(rgb_a, rgb_b)
        width = warp.shape[1] // 2
        return warp[:, :width, 2:], certainty[:, :width]

    def refined_warp(self, warp: np.ndarray, certainty: np.ndarray, rgb_a: np.ndarray,
                     rgb_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both halves of a warp refined photometrically at ``REFINE_WIDTH`` (or the images' width if less);
        the certainty of the matches that did not move is set to 0 when enough did."""
        width = min(REFINE_WIDTH, rgb_a.shape[1], rgb_b.shape[1]) // 2 * 2
        size = (width, width // 2)
        if warp.shape[1] != 2 * width:
            resized = resize_warp(torch.from_numpy(warp), torch.from_numpy(certainty), size, size)
            warp, certainty = (t.numpy() for t in resized)
        a, b = (rgb if rgb.shape[1] == width else cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
                for rgb in (rgb_a, rgb_b))
        options = dict(radius=self.refine, window=self.refine_window, min_ncc=self.refine_min_ncc)
        forward, backward = (refine_warp(warp[:, :width, 2:], a, b, **options),
                             refine_warp(warp[:, width:, :2], b, a, **options))
        warp = warp.copy()
        warp[:, :width, 2:], warp[:, width:, :2] = forward.flow, backward.flow
        moved = np.concatenate([forward.moved, backward.moved], axis=1)
        if (moved & (certainty > self.threshold)).sum() >= self.refine_min_kept:
            certainty = np.where(moved, certainty, 0.0).astype(np.float32)
        return warp, certainty

    def match(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> Matches:
        if self.refine:  # from the network's warp, resized once to the refinement's width
            warp, certainty = self.refined_warp(*self.match_warp(rgb_a, rgb_b, upsample=False), rgb_a, rgb_b)
        else:
            warp, certainty = self.match_warp(rgb_a, rgb_b)
        grid_a, grid_b, scores = sample_warp(warp, certainty, self.sample, self.threshold, self.num_matches,
                                             self.dense_step, self.seed)
        size_a, size_b = (rgb_a.shape[1], rgb_a.shape[0]), (rgb_b.shape[1], rgb_b.shape[0])
        return Matches.from_points(grid_to_pixel(grid_a, *size_a), grid_to_pixel(grid_b, *size_b), size_a, size_b,
                                   scores)
