"""Camera-fixed content: detection on captures with and without a composited tripod, and its use in reconstruct."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from edm_sfm.data.camera_fixed import composite_tripod, tripod_alpha
from edm_sfm.data.generate import SynthConfig, render_scene
from edm_sfm.images import ImageInfo, read_rgb, scan_folder
from edm_sfm.masking import MIN_IMAGES, detect_camera_fixed
from edm_sfm.matching import load_matcher
from edm_sfm.sfm.pipeline import FeatureStore, ReconstructOptions, _ImageCache, _masks, match_pair

POLYHAVEN = Path("/work/shared/data/polyhaven_indoor")  # 14 CC0 real indoor panoramas, 1024x512


def with_tripod(rgbs: list[np.ndarray], seed: int = 0, detail: bool = False) -> tuple[list[np.ndarray], np.ndarray]:
    """The panoramas with one tripod composited (a random exposure gain each); and where it is (bool)."""
    height, width = rgbs[0].shape[:2]
    alpha = tripod_alpha(width, height)
    rng = np.random.default_rng(seed)
    gains = np.exp(rng.uniform(np.log(0.7), np.log(1.4), len(rgbs)))
    return [composite_tripod(rgb, alpha, gain=g, detail=detail, rng=rng) for rgb, g in zip(rgbs, gains)], alpha > 0.5


def masked_area(rgbs: list[np.ndarray]) -> np.ndarray:
    result = detect_camera_fixed(rgbs)
    height, width = rgbs[0].shape[:2]
    keep = result.keep(width, height)
    return np.zeros((height, width), bool) if keep is None else ~keep


@pytest.fixture(scope="module")
def synthetic_capture(tmp_path_factory) -> list[np.ndarray]:
    """A data-engine walk-through: 8 panoramas, 384x192, mixed finishes, test split."""
    out = tmp_path_factory.mktemp("synth")
    render_scene(out, 3, SynthConfig(views=8, width=384, height=192, split="test"), threads=2)
    return [read_rgb(info.path) for info in scan_folder(out / "scene_0003" / "images")]


def test_detects_a_tripod_on_a_synthetic_capture(synthetic_capture):
    rgbs, tripod = with_tripod(synthetic_capture)
    masked = masked_area(rgbs)
    assert masked[tripod].mean() >= 0.9 and masked[~tripod].mean() < 0.02
    result = detect_camera_fixed(rgbs)
    assert result.detected and 20 < result.from_nadir_deg < 40 and result.latitudes_deg[1] == 90.0
    assert 0.01 < result.fraction < 0.06 and result.report()["camera_fixed"] is True


def test_masks_nothing_without_a_tripod(synthetic_capture, sample):
    assert masked_area(synthetic_capture).mean() < 0.002
    result = detect_camera_fixed([info.path for info in scan_folder(sample["out_dir"] / "images")])
    assert not result.detected and result.fraction == 0.0


def test_detects_a_textured_tripod_on_the_sample(sample):
    rgbs, tripod = with_tripod([read_rgb(path) for path in sample["images"]], seed=1, detail=True)
    masked = masked_area(rgbs)
    assert masked[tripod].mean() >= 0.9 and masked[~tripod].mean() < 0.02


def test_abstains_with_too_few_images_or_a_camera_that_did_not_move(synthetic_capture):
    rgbs, _ = with_tripod(synthetic_capture)
    few = detect_camera_fixed(rgbs[:MIN_IMAGES - 1])
    assert not few.detected and f"at least {MIN_IMAGES}" in few.reason
    still = detect_camera_fixed([rgbs[0]] * 6)  # everything is "camera-fixed": no mask rather than all
    assert not still.detected and "did not move" in still.reason
    assert detect_camera_fixed(rgbs[:MIN_IMAGES]).detected


@pytest.mark.skipif(not POLYHAVEN.is_dir(), reason="no ../shared/data/polyhaven_indoor")
def test_real_panoramas_with_and_without_a_tripod():
    paths = sorted(POLYHAVEN.glob("*.jpg"))
    result = detect_camera_fixed(paths)
    assert not result.detected, result.reason
    rgbs, tripod = with_tripod([read_rgb(path) for path in paths])
    masked = masked_area(rgbs)
    assert masked[tripod].mean() >= 0.9 and masked[~tripod].mean() < 0.02


def test_masked_keypoints_produce_no_matches(synthetic_capture, tmp_path):
    rgbs, _ = with_tripod(synthetic_capture, detail=True)
    infos = []
    for k, rgb in enumerate(rgbs):
        path = tmp_path / f"pano_{k}.png"
        cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        infos.append(ImageInfo(path.name, path, rgb.shape[1], rgb.shape[0]))
    masks = _masks(infos, ReconstructOptions())
    assert set(masks) == {info.name for info in infos}

    def on_mask(matches):
        return sum(int((~masks[info.name][points[:, 1].astype(int), points[:, 0].astype(int)]).sum())
                   for info, points in ((infos[0], matches.points_a), (infos[1], matches.points_b)))

    sift = load_matcher("sift")
    assert on_mask(match_pair(sift, rgbs[0], rgbs[1], infos[0], infos[1], masks={})) > 20  # the tripod matches
    assert on_mask(match_pair(sift, rgbs[0], rgbs[1], infos[0], infos[1], masks)) == 0
    store = FeatureStore(sift, tmp_path / "features", _ImageCache(None), masks)  # SIFT is a FeatureMatcher
    features = store.get(infos[0])
    assert len(features) > 100 and masks[infos[0].name][features.points[:, 1].astype(int),
                                                        features.points[:, 0].astype(int)].all()
    assert on_mask(store.match(infos[0], infos[1])) == 0
    assert not _masks(infos, ReconstructOptions(auto_mask=False))


def edm_sfm(*args):
    result = subprocess.run([sys.executable, "-m", "edm_sfm.cli", *map(str, args)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
    return result


def test_reconstruct_masks_by_default_and_reports_the_extent(synthetic_capture, tmp_path):
    rgbs, tripod = with_tripod(synthetic_capture, detail=True)
    images = tmp_path / "images"
    images.mkdir()
    for k, rgb in enumerate(rgbs):
        cv2.imwrite(str(images / f"pano_{k:03d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    edm_sfm("reconstruct", images, tmp_path / "auto", "--matcher", "sift", "-q")
    report = json.loads((tmp_path / "auto" / "report.json").read_text())
    mask = report["mask"]
    assert mask["camera_fixed"] and mask["file"] == "masks/camera_fixed.png" and mask["images"] == 8
    assert 20 < mask["from_nadir_deg"] < 40 and 0.01 < mask["sphere_fraction"] < 0.06
    written = cv2.imread(str(tmp_path / "auto" / mask["file"]), cv2.IMREAD_GRAYSCALE)
    assert written.shape == tripod.shape and (written[tripod] == 0).mean() > 0.9  # COLMAP style: 0 = ignore
    assert report["options"]["auto_mask"] is True and "mask_detection" in report["timings_s"]

    # (colmap: on this database the gtsam mapper's bundle adjustment stops with gtsam's "unknown exception")
    edm_sfm("reconstruct", images, tmp_path / "off", "--matcher", "sift", "--no-auto-mask",
            "--mapper", "colmap-incremental", "-q")
    off = json.loads((tmp_path / "off" / "report.json").read_text())
    assert off["mask"]["camera_fixed"] is False and off["mask"]["file"] is None
    assert off["options"]["auto_mask"] is False and not (tmp_path / "off" / "masks").exists()
    # the tripod matched itself: pairs verified as a pure rotation (it supports the identity) without the mask
    assert off["pairs"]["pure_rotation"] > report["pairs"]["pure_rotation"]


def test_detected_mask_combines_with_mask_folder_and_nadir_cap(synthetic_capture, tmp_path):
    rgbs, tripod = with_tripod(synthetic_capture)
    infos = []
    for k, rgb in enumerate(rgbs):
        path = tmp_path / f"pano_{k}.png"
        cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        infos.append(ImageInfo(path.name, path, rgb.shape[1], rgb.shape[0]))
    height, width = tripod.shape
    folder = tmp_path / "masks"
    folder.mkdir()
    left = np.zeros((height, width), np.uint8)
    left[:, width // 2:] = 255  # the left half ignored, for the first image only
    cv2.imwrite(str(folder / f"{infos[0].name}.png"), left)
    auto = _masks(infos, ReconstructOptions())[infos[0].name]
    both = _masks(infos, ReconstructOptions(mask_dir=folder, mask_nadir=10.0))
    assert not both[infos[0].name][:, : width // 2].any() and (both[infos[0].name] == (auto & (left > 0))).mean() > 0.99
    other = both[infos[1].name]
    assert not other[tripod].any() and not other[-height // 18:].any()  # the tripod and the bottom 10 degrees
    assert other[: height // 2].all()
