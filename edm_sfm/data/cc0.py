"""The real photo textures shipped with the package (Poly Haven, CC0): floors for the ``empty-home`` finish.

Files live in ``edm_sfm/data/textures_cc0/`` (package data, 512x512 JPEG, tileable; sources and licence in its
README.md). Each has a kind (``carpet`` or ``tiles``) and a split, so train and test scenes floor their rooms
with disjoint photos.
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


def carpet(name: str, rgb: tuple[float, float, float], contrast: float = 0.12) -> np.ndarray:
    """A carpet from a fabric scan: its grey pattern scaled to ``contrast`` (std of the relative tone) and
    tinted ``rgb``. Tileable like the source."""
    grey = cv2.cvtColor(load(name), cv2.COLOR_RGB2GRAY).astype(np.float32)
    tone = 1.0 + contrast * (grey - grey.mean()) / (grey.std() + 1e-6)
    return tx.to_uint8(tone[..., None] * np.asarray(rgb, np.float32))


def tiles(name: str, rng: np.random.Generator, gain: float = 0.1) -> np.ndarray:
    """A tile / stone scan, randomly turned (k x 90°) or mirrored and brightness-jittered by up to ``gain``."""
    image = np.rot90(load(name), int(rng.integers(4)))
    if rng.random() < 0.5:
        image = image[:, ::-1]
    scale = rng.uniform(1.0 - gain, 1.0 + gain, 3).astype(np.float32)
    return tx.to_uint8(np.ascontiguousarray(image).astype(np.float32) / 255.0 * scale)
