"""Camera-fixed content (tripod, monopod, hand, stitching logo) detected from a capture's own panoramas.

Content that moves with the camera sits at the same pixel in every panorama, so it matches itself and
supports the identity rotation. It is found before matching, at 256x128 (each image read once, small):

1. each panorama is blurred and divided by its median grey level (global exposure);
2. a pixel is a *seed* when, in most panoramas (:data:`AGREEMENT` of them, at least 4), its gradient is
   strong and points the same way as the per-pixel median gradient, and the normalised intensity around it
   is the same: fixed structure, the kind that makes matches (a plain carpet or ceiling that looks the same
   everywhere has no gradient and is no seed; an edge that moves between panoramas agrees in few);
3. seed components are kept when long (an outline) or when many of their seeds are *identical* (the same
   gradient vector, not only its direction), and only where they reach :data:`POLE_REACH_DEG` from the horizon
   (mounts and logos sit at the poles); they are closed, the cap between a pole and a component that
   rings it is filled (a tripod's hub: open to the nadir), so are the regions they enclose (wrapping round
   the seam; the largest region is the scene and never filled), and the result eroded by a pixel (the
   gradient reaches a pixel beyond an edge).

Captures of more than :data:`MAX_IMAGES` panoramas use an evenly spaced subset. Detection abstains (no
mask) with fewer than :data:`MIN_IMAGES` panoramas, and when the result would cover
more than :data:`MAX_FRACTION` of the sphere (panoramas that are nearly all the same: a camera that did
not move). Masks are in the convention of :mod:`edm_sfm.sphere`: row v at latitude (v + 0.5) / H * 180° - 90°, positive
downwards, so the nadir is the bottom row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
from scipy import ndimage

from .errors import InputError
from .images import ImageInfo, _decode, to_rgb8
from .sphere import row_solid_angles

WIDTH, HEIGHT = 256, 128  # the detection grid
MIN_IMAGES = 4
MAX_IMAGES = 150  # larger captures: an evenly spaced subset of this many
MAX_FRACTION = 0.25  # of the sphere; more than this is no tripod but a camera that did not move
MIN_COMPONENT = 150  # seed pixels of a component kept for its length (256x128: 1 px = 1.4 deg) ...
MIN_IDENTICAL = 20  # ... or for this many identical seeds in it
# camera-fixed content sits around the mount or at a pole (a tripod, a hand, a logo): a component is kept only where
# it reaches this far from the horizon (a room's wall-ceiling edge, at about the same elevation in every panorama of
# a small, box-shaped room, is no such thing)
POLE_REACH_DEG = 45.0
AGREEMENT = 0.6  # fraction of the panoramas (and at least MIN_IMAGES) that must agree at a seed
MIN_GRADIENT = 0.03  # of the exposure-normalised grey level, per pixel at 256x128


@dataclass(frozen=True)
class CameraFixedMask:
    """Result of :func:`detect_camera_fixed`. ``mask``: bool (128, 256), True = camera-fixed (to ignore),
    or None when detection abstained or found nothing; ``reason`` says which."""

    images: int
    reason: str
    mask: np.ndarray | None = field(default=None, repr=False)

    @property
    def detected(self) -> bool:
        return self.mask is not None

    @property
    def fraction(self) -> float:
        """Masked fraction of the sphere (solid angle)."""
        return 0.0 if self.mask is None else sphere_fraction(self.mask)

    @property
    def latitudes_deg(self) -> tuple[float, float] | None:
        """(top, bottom) latitude of the masked rows, degrees, positive downwards (nadir = 90)."""
        if self.mask is None:
            return None
        latitude = row_latitudes_deg(self.mask.shape[0])[self.mask.any(axis=1)]
        return float(latitude.min() - 90.0 / self.mask.shape[0]), float(latitude.max() + 90.0 / self.mask.shape[0])

    @property
    def from_nadir_deg(self) -> float:
        """Degrees from the nadir the mask reaches up to (what ``--mask-nadir`` would need to cover it)."""
        lat = self.latitudes_deg
        return 0.0 if lat is None else 90.0 - lat[0]

    def keep(self, width: int, height: int) -> np.ndarray | None:
        """Bool (height, width) mask, True = use (the pipeline's convention), or None when nothing is masked."""
        if self.mask is None:
            return None
        big = cv2.resize(self.mask.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR)
        return big < 0.5

    def report(self) -> dict:
        """The extent for ``report.json``."""
        lat = self.latitudes_deg
        return {
            "camera_fixed": self.detected, "reason": self.reason, "images": self.images,
            "sphere_fraction": round(self.fraction, 5), "from_nadir_deg": round(self.from_nadir_deg, 2),
            "latitudes_deg": None if lat is None else [round(lat[0], 2), round(lat[1], 2)],
        }


def row_latitudes_deg(height: int) -> np.ndarray:
    """The latitude of each row's centre, degrees, positive downwards (the convention of :mod:`edm_sfm.sphere`)."""
    return (np.arange(height) + 0.5) / height * 180.0 - 90.0


def sphere_fraction(mask: np.ndarray) -> float:
    """Fraction of the sphere's solid angle covered by a bool ERP mask."""
    height = mask.shape[0]
    weight = row_solid_angles(height)
    return float((mask.mean(axis=1) * weight).sum() / weight.sum())


def read_small_gray(path: str | Path, width: int | None = None) -> np.ndarray:
    """A panorama as float32 grey (128, 256) in [0, 1]. JPEGs are decoded at 1/2 to 1/8 of their size
    directly (``width``: the full width, when known; else a 1/8 decode tells it)."""
    path = Path(path)
    image = None
    if path.suffix.lower() in {".jpg", ".jpeg"}:
        data = np.fromfile(path, dtype=np.uint8)
        eighth = None if width else cv2.imdecode(data, cv2.IMREAD_REDUCED_GRAYSCALE_8)
        width = width or (eighth.shape[1] * 8 if eighth is not None else 0)
        factor = max((f for f in (1, 2, 4, 8) if width // f >= 2 * WIDTH), default=1)
        if factor == 8 and eighth is not None:
            image = eighth
        elif width:
            image = cv2.imdecode(data, {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2,
                                        4: cv2.IMREAD_REDUCED_GRAYSCALE_4, 8: cv2.IMREAD_REDUCED_GRAYSCALE_8}[factor])
    if image is None:
        image = to_rgb8(_decode(path))
    return _small(image)


def _small(image: np.ndarray) -> np.ndarray:
    """An RGB or grey ERP array (uint8, uint16 or float in [0, 1]) -> float32 grey (128, 256) in [0, 1]."""
    if image.ndim not in (2, 3) or abs(image.shape[1] - 2 * image.shape[0]) > 1:
        raise InputError(f"an array of shape {image.shape} is not an equirectangular panorama (width = 2x height)")
    scale = {np.dtype(np.uint8): 1 / 255, np.dtype(np.uint16): 1 / 65535}.get(image.dtype, 1.0)
    gray = image.astype(np.float32) * np.float32(scale)
    if gray.ndim == 3:
        gray = gray[..., :3] @ np.float32([0.299, 0.587, 0.114]) if gray.shape[2] >= 3 else gray[..., 0]
    return cv2.resize(np.clip(gray, 0, 1), (WIDTH, HEIGHT), interpolation=cv2.INTER_AREA)


def _wrap(op, image: np.ndarray, pad: int, **kwargs) -> np.ndarray:
    """Apply an image operation on the sphere: ``pad`` columns wrapped round the seam, ``pad`` rows continued
    across each pole (the row beyond a pole is the same row, half a turn round)."""
    half = image.shape[1] // 2
    top, bottom = np.roll(image[pad - 1::-1], half, axis=1), np.roll(image[:-pad - 1:-1], half, axis=1)
    padded = np.pad(np.concatenate([top, image, bottom]), ((0, 0), (pad, pad)), mode="wrap")
    return op(padded, **kwargs)[pad:-pad, pad:-pad]


def _disk(radius: int) -> np.ndarray:
    y, x = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    return x * x + y * y <= radius * radius + radius


def _label_wrapped(mask: np.ndarray, connectivity: int = 8) -> tuple[np.ndarray, int]:
    """Components of a bool ERP mask (8- or 4-connected), joined across the seam; labels 1..n (0 = not in it)."""
    structure = np.ones((3, 3), bool) if connectivity == 8 else ndimage.generate_binary_structure(2, 1)
    labels, count = ndimage.label(mask, structure=structure)
    if count == 0:
        return labels, 0
    parent = np.arange(count + 1)

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    height = mask.shape[0]
    reach = (-1, 0, 1) if connectivity == 8 else (0,)
    for row in np.flatnonzero(labels[:, -1]):
        for other in row + np.array(reach):
            if 0 <= other < height and labels[other, 0]:
                ra, rb = root(labels[row, -1]), root(labels[other, 0])
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([root(a) for a in range(count + 1)])
    _, relabel = np.unique(roots, return_inverse=True)
    return relabel.reshape(-1)[labels], int(relabel.max())


def _fill_caps(mask: np.ndarray, min_columns: float = 0.5) -> np.ndarray:
    """Fill a pole's cap up to a component that rings it (in one hemisphere, over ``min_columns`` of the
    longitudes): each column from the pole to the component's pixel farthest from it; columns the ring
    misses take the nearer extent of their neighbours on either side (a tripod hub, open to the nadir)."""
    height, width = mask.shape
    labels, count = _label_wrapped(mask)
    out = mask.copy()
    for label in range(1, count + 1):
        rows, cols = np.nonzero(labels == label)
        for nadir in (True, False):
            if (rows < height // 2).any() if nadir else (rows >= height // 2).any():
                continue
            depth = (height - rows) if nadir else rows + 1  # rows to the pole, counting the pole row
            extent = np.zeros(width, int)
            np.maximum.at(extent, cols, depth)
            covered = np.flatnonzero(extent)
            if len(covered) < min_columns * width:
                continue
            ahead = np.searchsorted(covered, np.arange(width)) % len(covered)
            behind = (ahead - 1) % len(covered)
            gaps = extent == 0
            extent[gaps] = np.minimum(extent[covered[ahead]], extent[covered[behind]])[gaps]
            depth_of_row = (height - np.arange(height)) if nadir else np.arange(height) + 1
            out |= depth_of_row[:, None] <= extent[None, :]
    return out


def _seeds(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Seeds of normalised images (N, H, W): pixels whose gradient points the same way (within 32 deg of the
    per-pixel median) in most images with a constant intensity around them, and the *identical* seeds among
    them, whose gradient vector is within half its length of the median's."""
    count = len(stack)
    need = max(MIN_IMAGES, math.ceil(AGREEMENT * count))
    gx = 0.5 * (np.roll(stack, -1, axis=2) - np.roll(stack, 1, axis=2))
    gy = np.zeros_like(stack)
    gy[:, 1:-1] = 0.5 * (stack[:, 2:] - stack[:, :-2])
    mx, my = np.median(gx, axis=0), np.median(gy, axis=0)
    norm = np.hypot(mx, my)
    magnitude = np.hypot(gx, gy)
    along = (gx * mx + gy * my) / np.maximum(norm, 1e-9)
    same_way = ((magnitude > MIN_GRADIENT) & (along > 0.85 * magnitude)).sum(axis=0) >= need
    identical = (norm > MIN_GRADIENT) & ((np.hypot(gx - mx, gy - my) < 0.5 * norm).sum(axis=0) >= need)

    level = np.median(stack, axis=0)
    tolerance = np.maximum(0.08, 0.4 * level)  # exposure follows the scene, not the tripod: loose
    constant = (np.abs(stack - level) < tolerance).sum(axis=0) >= need
    near_constant = ndimage.binary_dilation(constant, structure=np.ones((3, 3), bool))
    return same_way & near_constant, identical & near_constant


def _clean(seeds: np.ndarray, identical: np.ndarray, close_radius: int = 2) -> np.ndarray:
    """Seed components kept when long (:data:`MIN_COMPONENT` pixels) or holding :data:`MIN_IDENTICAL`
    identical seeds, and reaching :data:`POLE_REACH_DEG` from the horizon; then closed, their polar caps and the
    regions they enclose filled, eroded by a pixel."""
    labels, count = _label_wrapped(seeds)
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    strong = np.bincount(labels[identical], minlength=count + 1)
    polar = np.abs(row_latitudes_deg(seeds.shape[0])) >= POLE_REACH_DEG
    reaches = np.bincount(labels[polar].ravel(), minlength=count + 1) > 0
    keep = (((sizes >= MIN_COMPONENT) | (strong >= MIN_IDENTICAL)) & reaches)[labels] & (labels > 0)
    if not keep.any():
        return keep
    closed = _fill_caps(_wrap(ndimage.binary_closing, keep, close_radius + 1, structure=_disk(close_radius)) | keep)
    regions, n = _label_wrapped(~closed, connectivity=4)
    if n > 1:  # the largest region is the scene; the rest are enclosed
        height = closed.shape[0]
        weight = row_solid_angles(height)
        area = ndimage.sum(np.broadcast_to(weight[:, None], closed.shape), regions, index=np.arange(1, n + 1))
        closed |= (regions > 0) & (regions != 1 + int(np.argmax(area)))
    # a gradient reaches a pixel beyond its edge on either side: take the outer one back
    return _wrap(ndimage.binary_erosion, closed, 2, structure=ndimage.generate_binary_structure(2, 1))


def detect_camera_fixed(images: Sequence[ImageInfo | str | Path | np.ndarray]) -> CameraFixedMask:
    """Camera-fixed content of a capture, from its panoramas: :class:`~edm_sfm.images.ImageInfo`, paths
    (each read once, small) or arrays (RGB or grey)."""
    total = len(images)
    if total < MIN_IMAGES:
        return CameraFixedMask(total, f"abstained: {total} panoramas, at least {MIN_IMAGES} are needed to tell "
                               "camera-fixed content from the scene")
    chosen = np.unique(np.linspace(0, total - 1, min(total, MAX_IMAGES)).round().astype(int))
    stack = np.empty((len(chosen), HEIGHT, WIDTH), np.float32)
    for k, index in enumerate(chosen):
        item = images[index]
        if isinstance(item, np.ndarray):
            gray = _small(item)
        elif isinstance(item, ImageInfo):
            gray = read_small_gray(item.path, item.width)
        else:
            gray = read_small_gray(item)
        gray = _wrap(lambda image: cv2.GaussianBlur(image, (0, 0), 1.0), gray, 4)
        stack[k] = gray / max(float(np.median(gray)), 0.02)  # global exposure
    mask = _clean(*_seeds(stack))
    fraction = sphere_fraction(mask)
    if fraction > MAX_FRACTION:
        return CameraFixedMask(total, f"abstained: {100 * fraction:.0f} % of the sphere looks the same in every "
                               "panorama (a camera that did not move?)")
    if not mask.any():
        return CameraFixedMask(total, "nothing camera-fixed found")
    return CameraFixedMask(total, "detected", mask)
