"""Image-folder validation, conversion to 8-bit RGB, masks."""

import cv2
import numpy as np
import pytest

from edm_sfm.errors import InputError
from edm_sfm.images import ImageInfo, load_mask, mask_lookup, nadir_mask, read_rgb, scan_folder


def write(path, image):
    assert cv2.imwrite(str(path), image)
    return path


def test_scan_converts_gray_rgba_and_16_bit(tmp_path):
    rng = np.random.default_rng(0)
    write(tmp_path / "a_gray.png", rng.integers(0, 255, (32, 64), dtype=np.uint8))
    write(tmp_path / "b_rgba.png", rng.integers(0, 255, (32, 64, 4), dtype=np.uint8))
    deep = rng.integers(0, 65535, (32, 65, 3), dtype=np.uint16)  # 65 x 32: within the ±1 px tolerance
    write(tmp_path / "c_16bit.png", deep)
    (tmp_path / ".DS_Store").write_bytes(b"junk")  # hidden files are ignored
    infos = scan_folder(tmp_path)
    assert [i.name for i in infos] == ["a_gray.png", "b_rgba.png", "c_16bit.png"]
    for info in infos:
        rgb = read_rgb(info.path)
        assert rgb.dtype == np.uint8 and rgb.shape == (info.height, info.width, 3)
    rgb16 = read_rgb(tmp_path / "c_16bit.png")
    np.testing.assert_allclose(rgb16[..., ::-1].astype(float), deep / 257.0, atol=1.0)


def test_read_rgb_downscales_keeping_2_to_1(tmp_path):
    path = write(tmp_path / "p.jpg", np.full((512, 1024, 3), 128, np.uint8))
    assert read_rgb(path, max_width=640).shape == (320, 640, 3)
    assert read_rgb(path, max_width=4096).shape == (512, 1024, 3)


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("wide.png", "nonerp", "not an equirectangular"),
        ("broken.jpg", "truncated", "corrupt or truncated JPEG"),
        ("notes.txt", "text", "not a decodable image"),
        ("empty.png", "empty", "empty file"),
    ],
)
def test_bad_files_are_named(tmp_path, name, content, message):
    write(tmp_path / "good.png", np.zeros((16, 32, 3), np.uint8))
    bad = tmp_path / name
    if content == "nonerp":
        write(bad, np.zeros((30, 40, 3), np.uint8))
    elif content == "truncated":
        ok, data = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (64, 128, 3), dtype=np.uint8))
        bad.write_bytes(data.tobytes()[: len(data) // 2])
    elif content == "text":
        bad.write_text("hello")
    else:
        bad.write_bytes(b"")
    with pytest.raises(InputError, match=message) as error:
        scan_folder(tmp_path)
    assert name in str(error.value)


def test_empty_and_missing_folders(tmp_path):
    with pytest.raises(InputError, match="no images"):
        scan_folder(tmp_path)
    with pytest.raises(InputError, match="not a folder"):
        scan_folder(tmp_path / "missing")


def test_nadir_mask_drops_the_bottom_cap():
    mask = nadir_mask(64, 32, 30.0)  # 30 deg of 180 deg = the bottom 1/6 of the rows
    assert mask[:26].all() and not mask[27:].any()
    points = np.array([[10.5, 2.5], [10.5, 31.5]])
    np.testing.assert_array_equal(mask_lookup(mask, points), [True, False])
    with pytest.raises(InputError):
        nadir_mask(64, 32, 200.0)


def test_mask_folder_colmap_naming(tmp_path):
    mask = np.zeros((16, 32), np.uint8)
    mask[:, :16] = 255
    write(tmp_path / "pano.jpg.png", mask)
    info = ImageInfo("pano.jpg", tmp_path / "pano.jpg", 64, 32)  # mask at half resolution is upsampled
    loaded = load_mask(tmp_path, info)
    assert loaded.shape == (32, 64) and loaded[:, :32].all() and not loaded[:, 32:].any()
    assert load_mask(tmp_path, ImageInfo("other.jpg", tmp_path / "other.jpg", 64, 32)) is None
