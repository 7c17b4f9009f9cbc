"""Pipeline pieces: masks applied to matches, pair selection."""

import math

import numpy as np

from edm_sfm.images import nadir_mask, read_rgb, scan_folder
from edm_sfm.matching import load_matcher, select_pairs
from edm_sfm.sfm.pipeline import match_pair
from edm_sfm.sphere import bearing_to_angles


def test_nadir_mask_removes_matches_near_the_floor(sample):
    infos = scan_folder(sample["out_dir"] / "images")[:2]
    rgbs = [read_rgb(info.path, 512) for info in infos]
    matcher = load_matcher("sift")
    free = match_pair(matcher, *rgbs, *infos, masks={})
    masks = {info.name: nadir_mask(info.width, info.height, 45.0) for info in infos}
    masked = match_pair(matcher, *rgbs, *infos, masks=masks)
    _, latitude_free = bearing_to_angles(free.bearings_a)
    _, latitude = bearing_to_angles(np.concatenate([masked.bearings_a, masked.bearings_b]))
    assert (latitude_free > math.radians(45)).sum() > 10  # the floor has matches to lose
    assert latitude.max() < math.radians(45) and 0 < len(masked) < len(free)
    assert masked.points_a[:, 0].max() > 512  # rescaled to full-resolution pixels


def test_pair_selection():
    assert len(select_pairs(10, "exhaustive")) == 45
    assert select_pairs(4, "sequential", window=2) == [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3)]
