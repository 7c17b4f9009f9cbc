"""SIFT: features once per image (and from disk on a re-run), exact mutual-ratio matching, the seam."""

import shutil

import cv2
import numpy as np
import pytest

from conftest import small_sample_copy
from edm_sfm.errors import InputError
from edm_sfm.images import read_rgb, scan_folder
from edm_sfm.matching.base import FeatureMatcher
from edm_sfm.matching.sift import SiftMatcher, mutual_ratio_matches


@pytest.fixture(scope="module")
def four(sample, tmp_path_factory):
    """Four panoramas of the sample, at 512 wide, in a folder of their own."""
    return small_sample_copy(sample, tmp_path_factory.mktemp("four"), 4)


def _counting_matcher(monkeypatch) -> list:
    """Make ``match_into_database`` use a real SiftMatcher whose ``features`` calls are recorded."""
    import edm_sfm.sfm.pipeline as pipeline

    calls = []
    matcher = SiftMatcher()
    real = matcher.features

    def features(rgb):
        calls.append(rgb.shape)
        return real(rgb)

    matcher.features = features
    monkeypatch.setattr(pipeline, "load_matcher", lambda name, **options: matcher)
    return calls


def test_match_into_database_extracts_each_image_once_and_reuses_them_from_disk(four, tmp_path, monkeypatch):
    from edm_sfm.colmap import ErpDatabase
    from edm_sfm.sfm.pipeline import ReconstructOptions, match_into_database

    assert isinstance(SiftMatcher(), FeatureMatcher)
    calls = _counting_matcher(monkeypatch)
    infos = scan_folder(four)
    counts = match_into_database(infos, tmp_path / "database.db", ReconstructOptions(matcher="sift"), progress=False)
    assert counts["matched"] == 6 and len(calls) == 4 and counts["features_extracted"] == 4
    assert counts["ok"] + counts["pure_rotation"] >= 3  # neighbouring views of one room verify
    assert len(list((tmp_path / "features").glob("sift-*/*.npz"))) == 4
    with ErpDatabase(tmp_path / "database.db") as db:
        first = {pair: len(db.read_matches(*pair)) for pair in db.pairs()}

    (tmp_path / "database.db").unlink()  # all pairs again, features from disk
    again = match_into_database(infos, tmp_path / "database.db", ReconstructOptions(matcher="sift"), progress=False)
    assert again["matched"] == 6 and again["features_extracted"] == 0 and len(calls) == 4
    with ErpDatabase(tmp_path / "database.db") as db:
        assert {pair: len(db.read_matches(*pair)) for pair in db.pairs()} == first


def test_features_of_other_options_are_not_reused(four, tmp_path):
    from edm_sfm.sfm.pipeline import FeatureStore, _ImageCache

    info = scan_folder(four)[0]
    FeatureStore(SiftMatcher(), tmp_path, _ImageCache(None), {}).get(info)
    other = FeatureStore(SiftMatcher(contrast_threshold=0.04), tmp_path, _ImageCache(None), {})
    other.get(info)
    assert other.extracted == 1 and len(list(tmp_path.glob("*/*.npz"))) == 2


def test_features_carry_the_panorama_s_gravity_and_an_older_cache_gets_it(four, tmp_path):
    """The pipeline's features hold the panorama's gravity (for the upright pose); a cache written before they
    did is given it when read, without extracting the features again."""
    from edm_sfm.matching.base import Features
    from edm_sfm.sfm.pipeline import FeatureStore, _ImageCache

    info = scan_folder(four)[0]
    store = FeatureStore(SiftMatcher(), tmp_path, _ImageCache(None), {})
    gravity = store.get(info).gravity
    assert gravity is not None and np.all(np.isfinite(gravity)) and gravity[1] > 0.99  # the sample walks upright
    path = next(tmp_path.glob("*/*.npz"))
    old = Features.load(path)
    assert np.allclose(old.gravity, gravity)
    old.gravity = None
    old.save(path)
    again = FeatureStore(SiftMatcher(), tmp_path, _ImageCache(None), {})
    assert np.allclose(again.get(info).gravity, gravity) and again.extracted == 0
    assert Features.load(path).gravity is not None


def test_cached_features_follow_the_image_the_mask_and_the_matching_width(four, tmp_path):
    """A re-run never serves stale features: a changed image file is extracted again, a matching width of its own
    has its own cache, and a mask (added or lifted) applies to the cached features without re-extraction."""
    import os

    from edm_sfm.images import nadir_mask
    from edm_sfm.sfm.pipeline import FeatureStore, _ImageCache

    folder = tmp_path / "images"
    shutil.copytree(four, folder)
    info = scan_folder(folder)[0]
    matcher = SiftMatcher()
    full = FeatureStore(matcher, tmp_path / "features", _ImageCache(None), {}).get(info)
    mask = {info.name: nadir_mask(info.width, info.height, 90.0)}  # the whole lower half ignored
    masked_store = FeatureStore(matcher, tmp_path / "features", _ImageCache(None), mask)
    masked = masked_store.get(info)
    assert masked_store.extracted == 0 and 0 < len(masked) < len(full) and masked.points[:, 1].max() < info.height / 2
    lifted = FeatureStore(matcher, tmp_path / "features", _ImageCache(None), {})
    assert len(lifted.get(info)) == len(full) and lifted.extracted == 0
    smaller = FeatureStore(matcher, tmp_path / "features", _ImageCache(256), {})
    assert smaller.get(info).size == (256, 128) and smaller.extracted == 1
    image = cv2.imread(str(info.path))
    cv2.imwrite(str(info.path), np.ascontiguousarray(image[:, ::-1]))  # same name, new content
    os.utime(info.path, ns=(info.path.stat().st_atime_ns, info.path.stat().st_mtime_ns + 10**9))
    changed = FeatureStore(matcher, tmp_path / "features", _ImageCache(None), {})
    changed.get(info)
    assert changed.extracted == 1


def test_match_equals_match_features_of_features(four):
    a, b = (read_rgb(info.path) for info in scan_folder(four)[:2])
    matcher = SiftMatcher()
    direct = matcher.match(a, b)
    split = matcher.match_features(matcher.features(a), matcher.features(b))
    assert len(direct) > 20
    np.testing.assert_array_equal(direct.points_a, split.points_a)
    np.testing.assert_array_equal(direct.points_b, split.points_b)
    np.testing.assert_array_equal(direct.scores, split.scores)


def _reference_matches(desc_a, desc_b, ratio):
    """Brute force with OpenCV: mutual nearest neighbours passing the ratio test."""
    bf = cv2.BFMatcher(cv2.NORM_L2)
    backward = {m.queryIdx: m.trainIdx for m in bf.match(desc_b, desc_a)}
    return {(f.queryIdx, f.trainIdx) for f, s in bf.knnMatch(desc_a, desc_b, k=2)
            if f.distance < ratio * s.distance and backward[f.trainIdx] == f.queryIdx}


def test_mutual_ratio_matches_equal_brute_force():
    rng = np.random.default_rng(0)
    desc_b = rng.random((3000, 128), dtype=np.float32)
    desc_a = np.concatenate([desc_b[:1500] + rng.normal(0, 0.05, (1500, 128)).astype(np.float32),
                             rng.random((2700, 128), dtype=np.float32)])  # > 2048 rows: several chunks
    desc_a /= np.linalg.norm(desc_a, axis=1, keepdims=True)
    desc_b /= np.linalg.norm(desc_b, axis=1, keepdims=True)
    idx_a, idx_b, scores = mutual_ratio_matches(desc_a, desc_b, 0.8)
    assert set(zip(idx_a.tolist(), idx_b.tolist())) == _reference_matches(desc_a, desc_b, 0.8)
    assert len(idx_a) > 1000 and np.all((scores > 0) & (scores <= 1))
    assert len(mutual_ratio_matches(desc_a, desc_b[:1], 0.8)[0]) == 0


def test_keypoints_across_the_seam_map_to_the_right_place(four):
    """A panorama against itself turned by half a turn: every match lands W/2 away, also the ones that
    detected across the seam (in the padding); the padded duplicates are dropped."""
    rgb = read_rgb(scan_folder(four)[0].path)
    width = rgb.shape[1]
    rolled = np.roll(rgb, width // 2, axis=1)
    matcher = SiftMatcher()
    features = matcher.features(rgb)
    assert np.all((features.points[:, 0] >= 0) & (features.points[:, 0] < width))
    matches = matcher.match(rgb, rolled)
    shift = (matches.points_b[:, 0] - matches.points_a[:, 0]) % width
    assert len(matches) > 100 and np.median(np.abs(shift - width / 2)) < 0.05
    assert np.mean(np.abs(shift - width / 2) < 1.0) > 0.95
    near_seam = np.minimum(matches.points_a[:, 0], width - matches.points_a[:, 0]) < 8
    assert near_seam.sum() >= 3
    assert np.all(np.abs(shift[near_seam] - width / 2) < 1.0)
    np.testing.assert_allclose(matches.points_a[:, 1], matches.points_b[:, 1], atol=0.05)


def test_no_features_and_bad_options():
    matcher = SiftMatcher()
    empty = matcher.features(np.full((128, 256, 3), 128, np.uint8))
    assert len(empty) == 0 and empty.descriptors.shape == (0, 128) and empty.size == (256, 128)
    assert len(matcher.match_features(empty, empty)) == 0
    with pytest.raises(InputError):
        SiftMatcher(max_features=0)
    with pytest.raises(InputError):
        matcher.features(np.zeros((128, 256), np.uint8))


def test_bench_sift_runs_both_sides(four, tmp_path, capsys):
    from edm_sfm.cli import main

    shutil.copytree(four, tmp_path / "images")
    assert main(["bench", "sift", str(tmp_path / "images"), "--work", str(tmp_path / "work"), "--mapper", "none",
                 "--sift", "contrast_threshold=0.02", "-q"]) == 0
    out = capsys.readouterr().out
    assert "ours" in out and "colmap" in out and "time ours / colmap" in out
    assert main(["bench", "sift", str(tmp_path / "images"), "--work", str(tmp_path / "w"), "--sift", "bogus"]) == 2


def test_pair_correctness_against_true_poses():
    from edm_sfm.bench.sift import pair_is_correct
    from edm_sfm.sphere import rotation_about_y

    ra, rb = rotation_about_y(0.3), rotation_about_y(-1.0)
    ca, cb = np.zeros(3), np.array([1.0, 0.0, 2.0])
    truth = {"a": (ra, -ra @ ca), "b": (rb, -rb @ cb)}
    rotation = rb @ ra.T
    direction = -rb @ cb - rotation @ (-ra @ ca)
    assert pair_is_correct(truth, "a", "b", rotation, 3.0 * direction)  # the scale of t is free
    assert pair_is_correct(truth, "a", "b", rotation, np.zeros(3))  # pure rotation: the rotation alone
    assert not pair_is_correct(truth, "a", "b", rotation, -direction)  # the twisted pair
    assert not pair_is_correct(truth, "a", "b", rotation_about_y(0.05) @ rotation, direction)  # 2.9° off
    assert not pair_is_correct(truth, "a", "b", None, None)
