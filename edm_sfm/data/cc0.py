"""The real photo textures shipped with the package (Poly Haven, CC0): floors for the ``empty-home`` finish.

Files live in ``edm_sfm/data/textures_cc0/`` (package data, 512x512 JPEG, tileable; sources and licence in its
README.md). Each has a kind (``carpet`` or ``tiles``) and a split, so train and test scenes floor their rooms
with disjoint photos. :func:`aperiodic` lays a photo out over a whole room without repeating it: a tileable
photo repeated every 2 m would give every pair of panoramas 2 m apart a second, false, floor that matches
perfectly (a real carpet or tiled floor never repeats pixel for pixel).
"""

from __future__ import annotations

import functools
from importlib import resources

import cv2
import numpy as np

from edm_sfm.data import textures as tx

# name -> (kind, split); carpets are fabric scans turned grey, flattened and tinted
TEXTURES: dict[str, tuple[str, str]] = {
    "denmin_fabric_02": ("carpet", "train"),
    "floor_tiles_08": ("tiles", "train"),
    "large_floor_tiles_02": ("tiles", "train"),
    "square_floor": ("carpet", "test"),
    "tiled_floor_001": ("tiles", "test"),
    "marble_01": ("tiles", "test"),
}
KINDS = ("carpet", "tiles")
# name -> (rows, columns) of the tile grid the photo is laid out on; 0 = no grid along that axis (any shift
# keeps the pattern); marble's slabs are in rows of unequal height, so it moves only sideways
GRIDS: dict[str, tuple[int, int]] = {
    "denmin_fabric_02": (0, 0),
    "floor_tiles_08": (5, 5),
    "large_floor_tiles_02": (3, 3),
    "square_floor": (22, 21),
    "tiled_floor_001": (5, 5),
    "marble_01": (1, 0),
}


def names(kind: str, split: str) -> tuple[str, ...]:
    """The shipped textures of ``kind`` in ``split`` (sorted)."""
    if split not in tx.SPLITS:
        raise ValueError(f"split must be one of {tx.SPLITS}, not {split!r}")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, not {kind!r}")
    return tuple(sorted(n for n, (k, s) in TEXTURES.items() if k == kind and s == split))


@functools.lru_cache(maxsize=None)
def load(name: str) -> np.ndarray:
    """A shipped texture as uint8 RGB (512, 512, 3), read-only."""
    if name not in TEXTURES:
        raise ValueError(f"no shipped texture {name!r} (have {', '.join(sorted(TEXTURES))})")
    data = (resources.files("edm_sfm.data") / "textures_cc0" / f"{name}.jpg").read_bytes()
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise RuntimeError(f"cannot decode the shipped texture {name}.jpg")
    image = np.ascontiguousarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
    image.setflags(write=False)
    return image


def carpet(photo: np.ndarray, rgb: tuple[float, float, float], contrast: float = 0.12) -> np.ndarray:
    """A carpet from a fabric scan (e.g. :func:`load`): its grey pattern scaled to ``contrast`` (std of the
    relative tone) and tinted ``rgb``. Tileable like the source."""
    grey = cv2.cvtColor(photo, cv2.COLOR_RGB2GRAY).astype(np.float32)
    tone = 1.0 + contrast * (grey - grey.mean()) / (grey.std() + 1e-6)
    return tx.to_uint8(tone[..., None] * np.asarray(rgb, np.float32))


def tiles(photo: np.ndarray, rng: np.random.Generator, gain: float = 0.1) -> np.ndarray:
    """A tile / stone scan (e.g. :func:`load`), randomly turned (k x 90°) or mirrored and brightness-jittered by
    up to ``gain``."""
    image = np.rot90(photo, int(rng.integers(4)))
    if rng.random() < 0.5:
        image = image[:, ::-1]
    scale = rng.uniform(1.0 - gain, 1.0 + gain, 3).astype(np.float32)
    return tx.to_uint8(np.ascontiguousarray(image).astype(np.float32) / 255.0 * scale)


def _periodic_blobs(shape: tuple[int, int], rng: np.random.Generator, size: float) -> np.ndarray:
    """Smooth random field (h, w) with unit spread that wraps around both axes (Gaussian-filtered noise in the
    Fourier domain), blobs about ``size`` texels across."""
    fy, fx = np.fft.fftfreq(shape[0])[:, None], np.fft.rfftfreq(shape[1])[None, :]
    gain = np.exp(-0.5 * (2 * np.pi * size / 4) ** 2 * (fy**2 + fx**2))
    field = np.fft.irfft2(np.fft.rfft2(rng.standard_normal(shape)) * gain, s=shape)
    return (field / (field.std() + 1e-12)).astype(np.float32)


def aperiodic(texture: np.ndarray, grid: tuple[int, int], rng: np.random.Generator, repeats: int = 4,
              copies: int = 5, patch_texels: float = 150.0) -> np.ndarray:
    """A tileable photo spread over ``repeats`` x ``repeats`` periods without repeating itself: ``copies``
    versions shifted by random whole grid cells (:data:`GRIDS`), each owning random patches about
    ``patch_texels`` across. With a grid on both axes every tile comes whole from one version (a floor of real,
    randomly laid tiles); otherwise the versions cross-fade at the patch borders. The result tiles seamlessly."""
    h, w = texture.shape[:2]
    big = np.tile(texture, (repeats, repeats, 1))
    size = (h * repeats, w * repeats)

    def shift(cells: int, period: int) -> int:
        total = period * repeats
        return int(rng.integers(total)) if cells == 0 else round(period / cells * int(rng.integers(cells * repeats)))

    versions = [np.roll(big, (shift(grid[0], h), shift(grid[1], w)), axis=(0, 1)) for _ in range(copies)]
    fields = np.stack([_periodic_blobs(size, rng, patch_texels) for _ in range(copies)])
    if grid[0] and grid[1]:  # one version per whole tile, chosen at the tile's centre
        rows = ((np.floor(np.arange(size[0]) * grid[0] / h) + 0.5) * h / grid[0]).astype(int) % size[0]
        cols = ((np.floor(np.arange(size[1]) * grid[1] / w) + 0.5) * w / grid[1]).astype(int) % size[1]
        owner = np.argmax(fields[:, rows][:, :, cols], axis=0)
        return np.choose(owner[..., None], versions).astype(np.uint8)
    weights = np.exp(6.0 * (fields - fields.max(axis=0)))
    weights /= weights.sum(axis=0)
    out = sum(wk[..., None] * v.astype(np.float32) for wk, v in zip(weights, versions))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
