"""Materials and procedural textures for synthetic indoor scenes.

A :class:`Material` is an sRGB albedo image that covers ``size_m`` metres of a surface (it repeats beyond).
Textures are built from the scikit-image sample photos that ship with the wheel (no download) and from
procedural patterns (wood planks, tiles, bricks, ceiling panels, paint). Every generator takes a
``numpy.random.Generator``, so a seed gives the same pixels. Sizes are ``(height, width)`` in texels.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np

# scikit-image sample images that load without a network (checked with scikit-image 0.26).
COLOUR_PHOTOS = ("astronaut", "chelsea", "coffee", "rocket", "hubble_deep_field", "immunohistochemistry",
                 "retina", "cat")  # not colorwheel: smooth gradients give no features
GREY_PHOTOS = ("camera", "brick", "grass", "gravel", "moon", "coins", "clock", "page", "text", "cell")
DETAIL_PHOTOS = ("gravel", "grass", "brick", "moon")  # stochastic grey textures for surface detail

TEXELS_PER_M = 192.0  # default texture resolution; a 1024-wide ERP pixel spans ~6 mm at 1 m


@dataclass
class Material:
    """An albedo texture (uint8 sRGB, (h, w, 3)) covering ``size_m = (u, v)`` metres, repeating beyond.

    Texture rows follow the surface's v axis (down on walls), columns its u axis.
    ``emissive`` materials (lamps) are drawn unshaded.
    """

    name: str
    texture: np.ndarray
    size_m: tuple[float, float]
    emissive: bool = False
    _pyramid: list[np.ndarray] | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def texels_per_m(self) -> float:
        return self.texture.shape[1] / self.size_m[0]

    def pyramid(self) -> list[np.ndarray]:
        """Mip levels (level 0 = the texture), halved until the short side is below 8 texels."""
        if self._pyramid is None:
            levels = [self.texture]
            while min(levels[-1].shape[:2]) >= 16:
                levels.append(cv2.pyrDown(levels[-1], borderType=cv2.BORDER_WRAP))
            self._pyramid = levels
        return self._pyramid

    def mean_colour(self) -> np.ndarray:
        """Mean albedo in [0, 1] (3,), e.g. for vertex colours of an exported mesh."""
        return self.texture.reshape(-1, 3).mean(0) / 255.0


def texels(size_m: tuple[float, float], texels_per_m: float = TEXELS_PER_M) -> tuple[int, int]:
    """Texture shape (height, width) for a surface of ``size_m = (u, v)`` metres."""
    return max(8, round(size_m[1] * texels_per_m)), max(8, round(size_m[0] * texels_per_m))


# --- source photos ----------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def photo(name: str) -> np.ndarray:
    """A scikit-image sample image as uint8 RGB (grey ones replicated to 3 channels). Read-only."""
    import skimage.data

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        image = np.asarray(getattr(skimage.data, name)())
    if image.dtype != np.uint8:
        image = (255 * (image.astype(np.float64) / max(image.max(), 1e-9))).astype(np.uint8)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    image = np.ascontiguousarray(image[..., :3])
    image.setflags(write=False)
    return image


@functools.lru_cache(maxsize=None)
def available_photos(names: tuple[str, ...] = COLOUR_PHOTOS + GREY_PHOTOS) -> tuple[str, ...]:
    """The subset of ``names`` that loads on this machine (some scikit-image data needs a download)."""
    ok = []
    for name in names:
        try:
            photo(name)
            ok.append(name)
        except Exception:  # noqa: BLE001 - a missing optional data file
            pass
    return tuple(ok)


def random_crop(image: np.ndarray, shape: tuple[int, int], rng: np.random.Generator,
                min_fraction: float = 0.35) -> np.ndarray:
    """A randomly rotated (k * 90°), flipped crop of ``image`` with the aspect of ``shape``, resized to it."""
    image = np.rot90(image, int(rng.integers(4)))
    if rng.random() < 0.5:
        image = image[:, ::-1]
    h, w = image.shape[:2]
    aspect = shape[1] / shape[0]
    scale = rng.uniform(min_fraction, 1.0)
    ch = min(h, w / aspect) * scale
    cw = ch * aspect
    y0 = int(rng.uniform(0, h - ch + 1e-9))
    x0 = int(rng.uniform(0, w - cw + 1e-9))
    crop = image[y0:y0 + max(2, int(ch)), x0:x0 + max(2, int(cw))]
    interp = cv2.INTER_AREA if crop.shape[0] > shape[0] else cv2.INTER_CUBIC
    return cv2.resize(np.ascontiguousarray(crop), (shape[1], shape[0]), interpolation=interp)


def detail(shape: tuple[int, int], rng: np.random.Generator, names: tuple[str, ...] = DETAIL_PHOTOS) -> np.ndarray:
    """Grey stochastic detail in about [-1, 1] (h, w) from a random crop of a grey sample texture."""
    names = available_photos(names) or ("camera",)
    crop = random_crop(photo(names[int(rng.integers(len(names)))]), shape, rng, 0.5)[..., 0].astype(np.float32)
    return (crop - crop.mean()) / (2.0 * crop.std() + 1e-6)


# --- procedural patterns ---------------------------------------------------------------------


def smooth_noise(shape: tuple[int, int], rng: np.random.Generator, cell: tuple[float, float],
                 octaves: int = 3) -> np.ndarray:
    """Fractal value noise (h, w) in about [-1, 1]; ``cell = (cell_h, cell_w)`` texels of the coarsest octave."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    amplitude, total = 1.0, 0.0
    for octave in range(octaves):
        ch, cw = max(1.0, cell[0] / 2**octave), max(1.0, cell[1] / 2**octave)
        gh, gw = int(np.ceil(h / ch)) + 3, int(np.ceil(w / cw)) + 3
        grid = rng.uniform(-1.0, 1.0, (gh, gw)).astype(np.float32)
        big = cv2.resize(grid, (int(gw * cw), int(gh * ch)), interpolation=cv2.INTER_CUBIC)
        oy, ox = int(rng.integers(0, max(1, big.shape[0] - h))), int(rng.integers(0, max(1, big.shape[1] - w)))
        out += amplitude * big[oy:oy + h, ox:ox + w]
        total += amplitude
        amplitude *= 0.5
    return out / total


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Float RGB in [0, 1] -> uint8."""
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def jitter_colour(rgb: np.ndarray, rng: np.random.Generator, amount: float = 0.08) -> np.ndarray:
    """Multiply an RGB colour by a random gain per channel."""
    return np.clip(np.asarray(rgb, np.float32) * rng.uniform(1 - amount, 1 + amount, 3), 0.0, 1.0)


def paint(shape: tuple[int, int], rgb: tuple[float, float, float], rng: np.random.Generator,
          grain: float = 0.015) -> np.ndarray:
    """Plain paint: one colour with a faint low-frequency roller texture."""
    shade = 1.0 + grain * smooth_noise(shape, rng, (40.0, 40.0), 3)
    return to_uint8(shade[..., None] * np.asarray(rgb, np.float32))


def wood(shape: tuple[int, int], rng: np.random.Generator, plank_width: int = 34,
         plank_length: tuple[int, int] = (150, 380),
         base: tuple[float, float, float] = (0.55, 0.38, 0.22)) -> np.ndarray:
    """Wooden floor boards running along u (columns): staggered planks with grain and dark joints."""
    h, w = shape
    out = np.zeros((h, w, 3), np.float32)
    streaks = smooth_noise((h, w), rng, (plank_width / 3.0, plank_width * 4.0), 4)
    fine = smooth_noise((h, w), rng, (2.0, 24.0), 2)
    for y0 in range(0, h, plank_width):
        y1 = min(h, y0 + plank_width)
        x = -int(rng.integers(0, plank_length[1]))
        while x < w:
            length = int(rng.integers(*plank_length))
            xa, xb = max(0, x), min(w, x + length)
            if xb > xa:
                colour = jitter_colour(base, rng, 0.05) * rng.uniform(0.72, 1.2)
                rows = np.arange(y0, y1)[:, None] - y0
                phase = rng.uniform(0, 2 * np.pi)
                freq = rng.uniform(0.25, 0.6)
                rings = np.sin(freq * rows + phase + 4.0 * streaks[y0:y1, xa:xb])
                tone = 1.0 + 0.12 * rings + 0.06 * fine[y0:y1, xa:xb]
                out[y0:y1, xa:xb] = tone[..., None] * colour
                out[y0:y1, xa:min(xb, xa + 2)] *= 0.45  # butt joint
            x += length
        out[y0:min(h, y0 + 2)] *= 0.4  # long joint
    return to_uint8(out)


def tiles(shape: tuple[int, int], rng: np.random.Generator, tile: int = 58, grout: int = 3,
          palette: tuple[tuple[float, float, float], ...] = ((0.82, 0.80, 0.75), (0.55, 0.57, 0.60),
                                                             (0.70, 0.62, 0.52)),
          stone: float = 0.25, names: tuple[str, ...] = DETAIL_PHOTOS) -> np.ndarray:
    """Square ceramic / stone tiles with per-tile colour and stone detail, and grey grout lines."""
    h, w = shape
    out = np.empty((h, w, 3), np.float32)
    for y0 in range(0, h, tile):
        for x0 in range(0, w, tile):
            th, tw = min(tile, h - y0), min(tile, w - x0)
            colour = jitter_colour(palette[int(rng.integers(len(palette)))], rng, 0.06)
            tone = 1.0 + stone * detail((tile, tile), rng, names)[:th, :tw]
            out[y0:y0 + th, x0:x0 + tw] = tone[..., None] * colour
    lines = (np.arange(h) % tile < grout)[:, None] | (np.arange(w) % tile < grout)[None, :]
    out[lines] = np.array([0.35, 0.34, 0.33], np.float32) * rng.uniform(0.9, 1.1)
    return to_uint8(out)


def bricks(shape: tuple[int, int], rng: np.random.Generator, brick: tuple[int, int] = (14, 42), mortar: int = 2,
           base: tuple[float, float, float] = (0.62, 0.30, 0.22), names: tuple[str, ...] = DETAIL_PHOTOS) -> np.ndarray:
    """A brick wall in running bond: per-brick colour and texture, light mortar joints."""
    h, w = shape
    bh, bw = brick
    out = np.empty((h, w, 3), np.float32)
    out[:] = np.array([0.78, 0.76, 0.72], np.float32)
    texture = detail((h, w), rng, names)
    for row, y0 in enumerate(range(0, h, bh)):
        offset = (bw // 2) * (row % 2) + int(rng.integers(-3, 4))
        for x0 in range(-offset, w, bw):
            ya, yb = y0 + mortar, min(h, y0 + bh)
            xa, xb = max(0, x0 + mortar), min(w, x0 + bw)
            if yb <= ya or xb <= xa:
                continue
            colour = jitter_colour(base, rng, 0.15) * rng.uniform(0.75, 1.2)
            tone = 1.0 + 0.3 * texture[ya:yb, xa:xb]
            out[ya:yb, xa:xb] = tone[..., None] * colour
    return to_uint8(out)


def tinted(shape: tuple[int, int], rng: np.random.Generator, rgb: tuple[float, float, float],
           strength: float = 0.3, names: tuple[str, ...] = DETAIL_PHOTOS) -> np.ndarray:
    """One colour modulated by grey photo detail (e.g. printed cardboard, stone, fabric)."""
    tone = 1.0 + strength * detail(shape, rng, names)
    return to_uint8(tone[..., None] * np.asarray(rgb, np.float32))


def ceiling_panels(shape: tuple[int, int], rng: np.random.Generator, panel: int = 115,
                   rgb: tuple[float, float, float] = (0.88, 0.87, 0.84)) -> np.ndarray:
    """Suspended-ceiling panels: pitted mineral-fibre tiles in a grey metal grid."""
    h, w = shape
    pits = rng.random((h, w)) < 0.02
    pits = cv2.dilate(pits.astype(np.uint8), np.ones((2, 2), np.uint8)).astype(bool)
    tone = 1.0 + 0.06 * smooth_noise(shape, rng, (12.0, 12.0), 3) - 0.35 * pits
    per_panel = rng.uniform(0.93, 1.05, (h // panel + 1, w // panel + 1)).astype(np.float32)
    tone *= np.kron(per_panel, np.ones((panel, panel), np.float32))[:h, :w]
    out = tone[..., None] * np.asarray(rgb, np.float32)
    grid = (np.arange(h) % panel < 3)[:, None] | (np.arange(w) % panel < 3)[None, :]
    out[grid] = np.array([0.55, 0.55, 0.57], np.float32)
    return to_uint8(out)


def collage(shape: tuple[int, int], rng: np.random.Generator, names: tuple[str, ...] | None = None,
            max_cell: int = 200, min_cell: int = 60, gap: int = 8,
            background: tuple[float, float, float] = (0.86, 0.84, 0.78)) -> np.ndarray:
    """Framed pictures packed onto a painted wall: a random guillotine split of the texture, each cell a
    rotated / flipped / colour-jittered crop of a random photo, so no two regions repeat."""
    names = names or available_photos()
    out = paint(shape, background, rng).astype(np.float32) / 255.0

    def fill(y0: int, x0: int, y1: int, x1: int) -> None:
        h, w = y1 - y0, x1 - x0
        if max(h, w) > max_cell and min(h, w) > 2 * min_cell:
            axis = 0 if h > w else 1
            extent = (h, w)[axis]
            cut = int(extent * rng.uniform(0.3, 0.7))
            if axis == 0:
                fill(y0, x0, y0 + cut, x1), fill(y0 + cut, x0, y1, x1)
            else:
                fill(y0, x0, y1, x0 + cut), fill(y0, x0 + cut, y1, x1)
            return
        frame = int(rng.integers(2, 6))
        ya, xa, yb, xb = y0 + gap, x0 + gap, y1 - gap, x1 - gap
        if yb - ya <= 2 * frame + 4 or xb - xa <= 2 * frame + 4:
            return
        out[ya:yb, xa:xb] = jitter_colour((0.15, 0.12, 0.1) if rng.random() < 0.6 else (0.95, 0.95, 0.93), rng)
        inner = (yb - ya - 2 * frame, xb - xa - 2 * frame)
        picture = random_crop(photo(names[int(rng.integers(len(names)))]), inner, rng).astype(np.float32) / 255.0
        gain = rng.uniform(0.8, 1.15, 3).astype(np.float32)
        out[ya + frame:yb - frame, xa + frame:xb - frame] = np.clip(picture * gain, 0.0, 1.0)

    fill(0, 0, shape[0], shape[1])
    return to_uint8(out)


def photo_tiles(shape: tuple[int, int], rng: np.random.Generator, tile: int = 128,
                names: tuple[str, ...] | None = None) -> np.ndarray:
    """A patchwork of abutting photo crops (``tile`` texels square), each from a random photo and pose."""
    names = names or available_photos()
    h, w = shape
    out = np.empty((h, w, 3), np.uint8)
    for y0 in range(0, h, tile):
        for x0 in range(0, w, tile):
            crop = random_crop(photo(names[int(rng.integers(len(names)))]), (tile, tile), rng)
            out[y0:y0 + tile, x0:x0 + tile] = crop[:h - y0, :w - x0]
    return out


def carpet(shape: tuple[int, int], rng: np.random.Generator, rgb: tuple[float, float, float] = (0.45, 0.40, 0.36),
           pile: float = 0.10) -> np.ndarray:
    """Carpet: a fine, low-contrast random pile with a faint mottle (weak texture, like real carpets)."""
    fine = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), 0.7)
    fine /= fine.std() + 1e-6
    tone = 1.0 + pile * fine + 0.05 * smooth_noise(shape, rng, (50.0, 50.0), 2)
    return to_uint8(tone[..., None] * jitter_colour(rgb, rng, 0.1))


# --- train / test split of the texture sources ---------------------------------------------

SPLITS = ("train", "test")
SPLIT_SEED = {"train": 0x7EA1, "test": 0x7E57}  # separate seed streams for procedural materials


def split_names(names: tuple[str, ...], split: str, every: int = 4) -> tuple[str, ...]:
    """A deterministic, disjoint partition of ``names``: every ``every``-th name (sorted) is held out for ``test``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, not {split!r}")
    ordered = sorted(names)
    held = {n for k, n in enumerate(ordered) if k % every == every - 1}
    return tuple(n for n in ordered if (n in held) == (split == "test"))


@dataclass(frozen=True)
class TexturePool:
    """The texture sources of one split: colour photos (pictures, murals), grey photos and detail textures,
    disjoint between ``train`` and ``test``; ``seed_tag`` separates the procedural seed streams."""

    split: str = "train"

    @property
    def colour(self) -> tuple[str, ...]:
        return split_names(available_photos(COLOUR_PHOTOS), self.split)

    @property
    def grey(self) -> tuple[str, ...]:
        return split_names(available_photos(GREY_PHOTOS), self.split)

    @property
    def detail(self) -> tuple[str, ...]:
        return tuple(n for n in self.grey if n in DETAIL_PHOTOS) or self.grey

    @property
    def seed_tag(self) -> int:
        return SPLIT_SEED[self.split]
