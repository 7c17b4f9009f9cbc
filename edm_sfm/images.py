"""Loading and validating folders of equirectangular panoramas, resizing, and masks.

Every non-hidden file in an image folder must be a decodable 2:1 (±1 px) image; gray, RGBA and
16-bit images are converted to 8-bit RGB. Errors are :class:`~edm_sfm.errors.InputError` naming the file.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError

IGNORED_NAMES = {"Thumbs.db", "desktop.ini"}


@dataclass(frozen=True)
class ImageInfo:
    """A validated panorama: its name relative to the folder (COLMAP's image name) and its size."""

    name: str
    path: Path
    width: int
    height: int


def _decode(path: Path) -> np.ndarray:
    """Decode any image file as stored (gray, RGB(A), 8 or 16 bit) or raise InputError."""
    if not path.is_file():
        raise InputError(f"{path}: no such image file")
    data = np.fromfile(path, dtype=np.uint8)
    if data.size == 0:
        raise InputError(f"{path}: empty file, not an image")
    if path.suffix.lower() in {".jpg", ".jpeg"} and b"\xff\xd9" not in data[-64:].tobytes():
        raise InputError(f"{path}: corrupt or truncated JPEG (no end-of-image marker)")
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim not in (2, 3) or image.size == 0:
        raise InputError(f"{path}: not a decodable image")
    return image


def to_rgb8(image: np.ndarray) -> np.ndarray:
    """OpenCV-decoded image (gray / BGR / BGRA, uint8 / uint16 / float) -> HxWx3 uint8 RGB."""
    if image.dtype == np.uint16:
        image = (image.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif image.dtype != np.uint8:
        scale = 255.0 if image.max(initial=0) <= 1.0 else 1.0
        image = np.clip(image.astype(np.float32) * scale + 0.5, 0, 255).astype(np.uint8)
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    if image.shape[2] == 1:
        return cv2.cvtColor(image[:, :, 0], cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def check_erp_size(width: int, height: int, where: str) -> None:
    """Raise InputError unless width is twice the height (±1 px)."""
    if abs(width - 2 * height) > 1:
        raise InputError(f"{where}: {width}x{height} is not an equirectangular panorama (width must be 2x height)")


def read_rgb(path: str | Path, max_width: int | None = None) -> np.ndarray:
    """Read one panorama as HxWx3 uint8 RGB, downscaled (area filter) so its width is at most ``max_width``."""
    path = Path(path)
    rgb = to_rgb8(_decode(path))
    check_erp_size(rgb.shape[1], rgb.shape[0], str(path))
    return resize_erp(rgb, max_width) if max_width else rgb


def resize_erp(rgb: np.ndarray, max_width: int) -> np.ndarray:
    """Downscale an ERP image to width ``max_width`` (height width/2); images already small are kept."""
    height, width = rgb.shape[:2]
    if width <= max_width:
        return rgb
    new_width = int(max_width) // 2 * 2
    return cv2.resize(rgb, (new_width, new_width // 2), interpolation=cv2.INTER_AREA)


def scan_folder(folder: str | Path) -> list[ImageInfo]:
    """Validate every panorama in ``folder`` (sorted by name; sub-folders are not searched)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of images")
    files = sorted(
        p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".") and p.name not in IGNORED_NAMES
    )
    if not files:
        raise InputError(f"{folder}: no images found")
    return [image_info(path) for path in files]


def image_info(path: str | Path) -> ImageInfo:
    """One validated panorama file (decoded once: InputError if unreadable or not 2:1)."""
    path = Path(path)
    height, width = _decode(path).shape[:2]
    check_erp_size(width, height, str(path))
    return ImageInfo(name=path.name, path=path, width=width, height=height)


def scan_paths(paths: list[str | Path]) -> list[ImageInfo]:
    """Validated panoramas from files and folders (each folder as :func:`scan_folder`), in the order given."""
    infos = []
    for path in map(Path, paths):
        infos.extend(scan_folder(path) if path.is_dir() else [image_info(path)])
    return infos


# --- masks ------------------------------------------------------------------------------


def nadir_mask(width: int, height: int, degrees: float) -> np.ndarray:
    """Bool HxW mask, False within ``degrees`` of the nadir (bottom cap: tripod, photographer)."""
    if not 0.0 <= degrees < 180.0:
        raise InputError(f"--mask-nadir {degrees}: must be in [0, 180) degrees")
    latitude = (np.arange(height) + 0.5) / height * math.pi - math.pi / 2  # positive downwards
    keep_rows = latitude < math.pi / 2 - math.radians(degrees)
    return np.repeat(keep_rows[:, None], width, axis=1)


def load_mask(mask_dir: str | Path, image: ImageInfo) -> np.ndarray | None:
    """Bool mask (True = use) for ``image`` from ``mask_dir``, COLMAP style: ``<name>.png`` or ``<stem>.png``.

    Non-zero pixels are kept; a mask at another resolution is resized. Returns None when the folder has no mask
    for this image; InputError for a mask that is not 2:1 like its panorama.
    """
    mask_dir = Path(mask_dir)
    for candidate in (mask_dir / f"{image.name}.png", mask_dir / f"{Path(image.name).stem}.png"):
        if candidate.is_file():
            mask = _decode(candidate)
            mask = mask if mask.ndim == 2 else mask.max(axis=2)
            if mask.shape[1] * image.height != mask.shape[0] * image.width:
                raise InputError(f"mask {candidate} is {mask.shape[1]}x{mask.shape[0]}, its panorama {image.name} "
                                 f"{image.width}x{image.height}: a mask needs its panorama's shape (2:1)")
            if mask.shape != (image.height, image.width):  # another resolution of the same shape
                mask = cv2.resize(mask, (image.width, image.height), interpolation=cv2.INTER_NEAREST)
            return mask > 0
    return None


def mask_lookup(mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Whether each pixel coordinate (N,2) (the convention of :mod:`edm_sfm.sphere`) falls on a kept mask pixel."""
    height, width = mask.shape
    cols = np.clip(np.floor(points[:, 0]).astype(np.int64), 0, width - 1)
    rows = np.clip(np.floor(points[:, 1]).astype(np.int64), 0, height - 1)
    return mask[rows, cols]


def parse_size(text: str, multiple: int = 1, option: str = "--size") -> tuple[int, int]:
    """``"640x320"`` -> (640, 320): an ERP size (twice as wide as high), both sides multiples of ``multiple``;
    InputError naming ``option`` otherwise."""
    match = re.fullmatch(r"(\d+)[xX](\d+)", text.strip())
    if not match:
        raise InputError(f"{option} must look like 640x320, not {text!r}")
    width, height = int(match.group(1)), int(match.group(2))
    if width != 2 * height or width < 16:
        raise InputError(f"{option} {text}: an equirectangular image is twice as wide as high (e.g. 640x320)")
    if width % multiple or height % multiple:
        raise InputError(f"{option} {text}: both sides must be multiples of {multiple}")
    return width, height
