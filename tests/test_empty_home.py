"""The ``empty-home`` finish and the capture effects: plain walls, no furniture, a fixed tripod, exposure changes,
shipped CC0 textures."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from edm_sfm.data import capture, cc0
from edm_sfm.data.scenes import generate_scene
from edm_sfm.data.generate import SynthConfig, render_scene
from edm_sfm.errors import InputError

W, H = 256, 128


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> dict[bool, Path]:
    """One small empty-home scene (4 views) rendered with and without the tripod."""
    root = tmp_path_factory.mktemp("empty_home")
    out = {}
    for with_tripod in (True, False):
        config = SynthConfig(views=4, width=W, height=H, split="test", finish="empty-home", tripod=with_tripod)
        render_scene(root / str(with_tripod), 1, config, threads=1)
        out[with_tripod] = root / str(with_tripod) / "scene_0001"
    return out


def _images(scene: Path) -> list[np.ndarray]:
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in sorted((scene / "images").glob("*.png"))]


def test_shipped_textures_load_from_the_package() -> None:
    """All six CC0 textures load from package data (no ../shared), each split has carpets and tiles, and each
    has its tile grid (cc0.aperiodic needs it)."""
    assert set(cc0.GRIDS) == set(cc0.TEXTURES)
    for name in cc0.TEXTURES:
        image = cc0.load(name)
        assert image.shape == (512, 512, 3) and image.dtype == np.uint8
        assert image.std() > 5  # a real photo, not a blank
    for split in ("train", "test"):
        assert cc0.names("carpet", split) and cc0.names("tiles", split)
        assert not set(cc0.names("tiles", split)) & set(cc0.names("tiles", "test" if split == "train" else "train"))
    readme = (Path(cc0.__file__).parent / "textures_cc0" / "README.md").read_text()
    assert all(name in readme for name in cc0.TEXTURES) and "CC0" in readme
    with pytest.raises(ValueError):
        cc0.load("zind_floor")


@pytest.mark.parametrize("name", sorted(cc0.GRIDS))
def test_floor_photos_do_not_repeat_pixel_for_pixel(name: str) -> None:
    """A floor photo laid out by cc0.aperiodic: the floor one photo period away differs from it nearly as much as
    another tile does (a tiled photo: not at all), and on a tile grid every tile is a whole tile of the
    photo, not a cut through one."""
    photo = cc0.load(name).astype(int)
    floor = cc0.aperiodic(cc0.load(name), cc0.GRIDS[name], np.random.default_rng(3), repeats=2).astype(int)
    assert floor.shape == (1024, 1024, 3)
    rows, cols = cc0.GRIDS[name]
    for axis, cells in ((0, rows), (1, cols)):
        period = np.abs(floor - np.roll(floor, 512, axis=axis)).mean()
        other_tile = np.abs(floor - np.roll(floor, round(512 / cells) if cells > 1 else 301, axis=axis)).mean()
        assert period > 0.5 * other_tile, f"{name}: the floor repeats along axis {axis}"
    if rows and cols:  # a tile of the floor (its border left out: the grid is a fraction of a pixel off)
        h, w = 512 // rows, 512 // cols
        crop = (slice(h + 3, 2 * h - 3), slice(w + 3, 2 * w - 3))
        shifts = [(round(i * 512 / rows) + dy, round(j * 512 / cols) + dx)
                  for i in range(rows) for j in range(cols) for dy in range(-1, 2) for dx in range(-1, 2)]
        best = min(np.abs(floor[crop] - np.roll(photo, shift, axis=(0, 1))[crop]).mean() for shift in shifts)
        assert best < 1.0, f"{name}: a tile of the floor is no whole tile of the photo"


def test_empty_home_has_plain_walls_real_floors_and_no_furniture() -> None:
    gen = generate_scene(3, 0, "test", finish="empty-home")
    names = [m.name for m in gen.scene.materials]
    assert len(set(gen.plan.room_of)) >= 3
    assert not any(n in names for n in ("wood", "fabric", "books", "print", "wall_pictures", "wall_bricks"))
    walls = [m for m in gen.scene.materials if m.name == "wall_white"]
    assert walls and all(m.texture.mean() > 0.85 * 255 and m.texture.reshape(-1, 3).std(0).max() < 3
                     for m in walls)
    floors = [n for n in names if n.startswith("floor_") and not n.endswith("_sun")]
    assert len(floors) == len(set(gen.plan.room_of))
    # over several homes, floors use the shipped photos, doors and windows appear, sun patches are cast
    seen = set()
    for index in range(6):
        seen |= {m.name for m in generate_scene(3, index, "test", finish="empty-home").scene.materials}
    assert {"floor_carpet_cc0", "floor_tiles_cc0", "door_leaf", "window_exterior"} <= seen
    assert any(n.endswith("_sun") for n in seen)


def test_rendered_walls_are_mostly_plain(scenes: dict[bool, Path]) -> None:
    """Pixels on the horizon band (walls, doors, windows) have far less local contrast than a mixed-finish room."""
    def band_gradient(images: list[np.ndarray]) -> float:
        grads = []
        for rgb in images:
            grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
            band = grey[int(0.35 * H):int(0.5 * H)]  # just above the horizon: walls
            gx = np.abs(np.diff(band, axis=1))
            grads.append(np.mean(gx < 4))  # share of flat pixels
        return float(np.mean(grads))

    assert band_gradient(_images(scenes[False])) > 0.6


def test_tripod_is_fixed_to_the_camera_and_switches_off(scenes: dict[bool, Path]) -> None:
    """Both scenes draw the same poses, exposures and noise, so where they differ is the tripod: at the same
    pixels in every view, within 25° of the nadir, dark; and no scene depth there."""
    on, off = _images(scenes[True]), _images(scenes[False])
    masks = [np.abs(a.astype(np.int16) - b.astype(np.int16)).max(2) > 25 for a, b in zip(on, off)]
    common, union = np.logical_and.reduce(masks), np.logical_or.reduce(masks)
    assert common.sum() > 0.85 * union.sum() > 0
    rows = np.nonzero(union.any(1))[0]
    assert rows.min() > H * (1 - 26 / 180)  # nothing above 26° from the nadir
    assert common[-(H * 5 // 180):].all()  # the hub covers the nadir
    for rgb, mask in zip(on, masks):
        assert rgb[common].mean() < 60 < rgb[~union].mean()
    depth = np.load(scenes[True] / "depth" / "pano_000.npy")
    assert np.all(depth[-(H * 5 // 180):] == 0)
    assert (np.load(scenes[False] / "depth" / "pano_000.npy")[-(H * 5 // 180):] > 0).all()
    meta = json.loads((scenes[True] / "scene.json").read_text())
    assert meta["config"]["finish"] == "empty-home" and meta["config"]["tripod"] is True


def test_tripod_reaches_15_to_25_degrees() -> None:
    rng = np.random.default_rng(0)
    for _ in range(3):
        alpha, colour = capture.tripod(512, 256, rng)
        rows = np.nonzero(alpha.max(1) > 0.5)[0]
        reach = 90.0 - ((rows.min() + 0.5) / 256 - 0.5) * 180.0  # degrees from the nadir of the top-most row
        assert 14.0 < reach < 26.0
        assert colour.max() < 0.25


def test_exposure_differs_between_panoramas_and_no_augment_is_clean() -> None:
    rng = np.random.default_rng(1)
    rig = capture.make_rig(W, H, rng, with_tripod=False)
    flat = np.full((H, W, 3), 0.5, np.float32)
    means = [capture.apply(flat, rig, np.random.default_rng(k)).mean() for k in range(6)]
    assert max(means) / min(means) > 1.2
    clean = capture.apply(flat, rig, rng, augment=False)
    assert np.all(clean == 128)
    # vignetting: the lens borders (longitude +-90°) are darker than the lens centres (0°, 180°)
    noisy = capture.apply(flat, rig, np.random.default_rng(7)).astype(np.float32).mean(2)
    mid = slice(H // 2 - 8, H // 2 + 8)
    centre = noisy[mid, W // 2 - 4:W // 2 + 4].mean()
    border = noisy[mid, W // 4 - 4:W // 4 + 4].mean()
    assert border < 0.93 * centre


def test_cli_takes_the_finish_and_the_tripod_flag(tmp_path: Path) -> None:
    from edm_sfm import cli
    from edm_sfm.images import parse_size

    with pytest.raises(InputError):
        parse_size("300x200")
    assert cli.main(["data", "synth", str(tmp_path / "d"), "--finish", "empty-home", "--scenes", "1",
                     "--views-per-scene", "2", "--size", "64x32", "--no-tripod", "--threads", "1", "-q"]) == 0
    scene = tmp_path / "d" / "scene_0000"
    meta = json.loads((scene / "scene.json").read_text())
    assert meta["config"]["finish"] == "empty-home" and meta["config"]["tripod"] is False
    assert len(list((scene / "images").glob("*.png"))) == 2 and (scene / "pairs.txt").exists()
    assert (scene / "sparse" / "images.bin").exists()
