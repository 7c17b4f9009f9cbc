"""One pair's work before the database: match, mask, verify. Pure (no database, no files written), so that it runs
the same in ``reconstruct``'s own process and on a Dask cluster's workers (:mod:`edm_sfm.sfm.distributed`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.gravity import estimate_gravity
from ..images import ImageInfo, mask_lookup
from ..matching.base import FeatureMatcher, Features, Matcher, Matches, is_dense, verify_pair


@dataclass
class PairResult:
    """A verified pair, ready for the database: ``status`` ("ok", "pure_rotation" or "failed"), the pose
    (``cam2_from_cam1``, None when failed), the inlier matches in full-resolution pixels (None when failed) and the
    verdict's one-line reason. A failed pair of a sparse matcher keeps its ``matches`` (at least ``min_inliers``),
    both panoramas' ``gravity`` and the inlier threshold in degrees, for :mod:`edm_sfm.sfm.weak_pairs` (not the
    database)."""

    status: str
    rotation: np.ndarray | None
    translation: np.ndarray | None
    inliers: Matches | None
    reason: str
    matches: Matches | None = None
    gravity: tuple | None = None
    max_error_deg: float = 0.0


def mask_matches(matches: Matches, info_a: ImageInfo, info_b: ImageInfo, masks: dict[str, np.ndarray]) -> Matches:
    """The matches (full-resolution pixels) whose both ends lie on kept mask pixels."""
    keep = np.ones(len(matches), bool)
    for name, points in ((info_a.name, matches.points_a), (info_b.name, matches.points_b)):
        if name in masks:
            keep &= mask_lookup(masks[name], points)
    return matches.select(keep)


def match_pair(
    matcher: Matcher, rgb_a: np.ndarray, rgb_b: np.ndarray, info_a: ImageInfo, info_b: ImageInfo,
    masks: dict[str, np.ndarray],
) -> Matches:
    """Match two panoramas and return the matches in full-resolution pixels, masked."""
    matches = matcher.match(rgb_a, rgb_b)
    matches = matches.rescaled(info_a.width / rgb_a.shape[1], info_b.width / rgb_b.shape[1])
    return mask_matches(matches, info_a, info_b, masks)


def extract_features(matcher: FeatureMatcher, rgb: np.ndarray) -> Features:
    """A panorama's features and its gravity (:func:`~edm_sfm.geometry.gravity.estimate_gravity`; NaN where its
    vertical lines give none), for the upright two-view pose (:func:`~edm_sfm.geometry.verify.verify_matches`)."""
    features = matcher.features(rgb)
    features.gravity = gravity_vector(rgb)
    return features


def gravity_vector(rgb: np.ndarray) -> np.ndarray:
    """:func:`~edm_sfm.geometry.gravity.estimate_gravity`'s direction, or NaNs when it finds none."""
    gravity = estimate_gravity(rgb)
    return np.full(3, np.nan) if gravity is None else gravity.down


def match_features(matcher: FeatureMatcher, features_a: Features, features_b: Features, width_a: int,
                   width_b: int) -> Matches:
    """Matches of two panoramas' (masked) features in full-resolution pixels, the panoramas ``width_*`` wide."""
    matches = matcher.match_features(features_a, features_b)
    return matches.rescaled(width_a / features_a.size[0], width_b / features_b.size[0])


def verify(matcher: object, matches: Matches, matching_width: int, max_error_px: float,
           min_inliers: int, gravity: tuple | None = None) -> PairResult:
    """Two-view verification (:func:`~edm_sfm.matching.base.verify_pair`) of one pair's matches, the inlier
    threshold ``max_error_px`` pixels at ``matching_width``; ``gravity``: both panoramas', if known."""
    if len(matches) < min_inliers:  # cannot reach min_inliers: the same failure, without a RANSAC
        return PairResult("failed", None, None, None, f"failed: {len(matches)} matches, fewer than {min_inliers}")
    max_error_deg = max_error_px * 360.0 / matching_width
    pose, verdict = verify_pair(matcher, matches, max_error_deg, min_inliers, gravity=gravity)
    if verdict.status == "failed":
        kept = None if is_dense(matcher) else matches  # a dense matcher's false matches agree with each other
        return PairResult("failed", None, None, None, verdict.reason, kept, gravity, max_error_deg)
    return PairResult(verdict.status, pose.rotation, pose.translation, matches.select(pose.inliers), verdict.reason)
