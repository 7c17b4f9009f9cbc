"""Several feature matchers on one pair, their matches pooled: ``load_matcher("aliked+sift")``.

Detectors fail on different pairs: on the rendered empty homes (plain, blown-out walls) ALIKED + LightGlue
and SIFT each verify pairs the other rejects (tour 0 at 2048: 19 and 22 pairs, 26 by either), so pooling their
matches gives the two-view solver and the verifier more right matches on the weak pairs that decide whether a
room joins the model (measured in the README's tour table).

The pool alone could also pass a pair that neither part passes alone, wrongly at times (2 of 30 same-home pairs
with < 5 % overlap on those tours; their few right-looking matches from each part add up). So a pair is accepted
only when the pooled matches verify *and* at least one part's own matches verify the pair alone with the same
motion (:meth:`UnionMatcher.verify`); the pose and inliers are the pooled ones.

Each part extracts its own features once per image (kept side by side in one
:class:`~edm_sfm.matching.base.Features` with ``groups``) and matches only its own; the pair's matches are the
concatenation, each match tagged with its part (``Matches.groups``). Scores: a part's match probabilities where
it gives them (LightGlue), else 1 (a match counts as one sure match, as it does when that matcher verifies alone).
"""

from __future__ import annotations

import inspect

import numpy as np

from ..errors import InputError
from ..geometry.poses import motions_agree
from ..geometry.two_view import RelativePose
from ..geometry.verify import Verdict, VerifyOptions, verify_matches
from .base import FeatureMatcher, Features, Matches, verify_pair, verify_traits


AGREE_DEG = 5.0  # a part's own pose must be this close to the pooled one (as resection's pair check)


def _same_motion(a: RelativePose, b: RelativePose) -> bool:
    """Two verified poses of one pair agree within :data:`AGREE_DEG` (:func:`~edm_sfm.geometry.poses.motions_agree`;
    a pure rotation has no baseline)."""
    if a.rotation is None or b.rotation is None:
        return False
    return motions_agree(a.rotation, b.rotation, a.translation if a.status == "ok" else None,
                         b.translation if b.status == "ok" else None, AGREE_DEG)


def _accepted(cls_or_fn, options: dict) -> dict:
    names = inspect.signature(cls_or_fn).parameters
    return {k: v for k, v in options.items() if k in names}


class UnionMatcher:
    """Features of every part, each pair matched by every part on its own features, matches concatenated."""

    def __init__(self, parts: list[FeatureMatcher]):
        if len(parts) < 2:
            raise InputError("a union of matchers needs at least two (e.g. aliked+sift)")
        for part in parts:
            if not isinstance(part, FeatureMatcher):
                raise InputError(f"{part.name}: only matchers with per-image features can be pooled (not dense ones)")
        self.parts = parts
        self.name = "+".join(part.name for part in parts)
        self.match_probabilities = any(getattr(part, "match_probabilities", False) for part in parts)
        self.feature_key = "+".join(part.feature_key for part in parts)

    def features(self, rgb: np.ndarray) -> Features:
        found = [part.features(rgb) for part in self.parts]
        widths = {f.descriptors.shape[1] for f in found if len(f)}
        if len(widths) > 1:
            raise InputError(f"{self.name}: the parts' descriptors differ in length ({sorted(widths)})")
        descriptors = [f.descriptors.astype(np.float32) for f in found if len(f)] or [found[0].descriptors]
        return Features(np.concatenate([f.points.reshape(-1, 2) for f in found]), np.concatenate(descriptors),
                        np.concatenate([f.scores for f in found]), found[0].size,
                        groups=np.concatenate([np.full(len(f), k, np.int8) for k, f in enumerate(found)]))

    def match_features(self, features_a: Features, features_b: Features) -> Matches:
        if features_a.groups is None or features_b.groups is None:
            raise ValueError("UnionMatcher.match_features needs features from UnionMatcher.features")
        pooled = []
        for k, part in enumerate(self.parts):
            matches = part.match_features(features_a.group(k), features_b.group(k))
            if not getattr(part, "match_probabilities", False):
                matches.scores = np.ones(len(matches))
            matches.groups = np.full(len(matches), k, np.int8)
            pooled.append(matches)
        return Matches(*(np.concatenate([getattr(m, field) for m in pooled])
                         for field in ("points_a", "points_b", "bearings_a", "bearings_b", "scores", "groups")))

    def verify(self, matches: Matches, max_error_deg: float, min_inliers: int = 15,
               options: VerifyOptions | None = None, gravity: tuple | None = None) -> tuple[RelativePose, Verdict]:
        """The pooled matches verified together, and the verdict kept only if some part's own matches also
        verify the pair alone (each as that part verifies on its own) with the same motion (rotation and baseline
        direction within :data:`AGREE_DEG`: a part must vouch for the pooled pose, not for another one); else a
        failed verdict that says so."""
        if matches.groups is None:
            raise ValueError("UnionMatcher.verify needs matches from UnionMatcher.match_features (with groups)")
        pose, verdict = verify_matches(matches.bearings_a, matches.bearings_b, matches.scores, max_error_deg,
                                       min_inliers, options, **verify_traits(self), gravity=gravity)
        if not verdict.accepted:
            return pose, verdict
        for k, part in enumerate(self.parts):
            own = matches.select(matches.groups == k)
            if len(own) < min_inliers:
                continue
            alone, own_verdict = verify_pair(part, own, max_error_deg, min_inliers, options, gravity)
            if own_verdict.accepted and _same_motion(alone, pose):
                verdict.stats["verified_alone_by"] = part.name
                return pose, verdict
        reason = (f"failed: {pose.num_inliers} pooled inliers, but no part alone verifies the pair with that pose "
                  f"({', '.join(part.name for part in self.parts)})")
        return pose, Verdict(False, "failed", reason, verdict.stats)

    def match(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> Matches:
        return self.match_features(self.features(rgb_a), self.features(rgb_b))


def route_options(name: str, classes: list, options: dict) -> list[dict]:
    """The options of each part of the union ``name`` (``classes``: what loads each part, see
    ``matching.matcher_class``): every option goes to every part whose constructor takes it; an option that no
    part takes is an error."""
    routed = [_accepted(cls, options) for cls in classes]
    if unknown := sorted(set(options) - {k for part in routed for k in part}):
        raise InputError(f"{name}: no part takes the option(s) {', '.join(unknown)}")
    return routed
