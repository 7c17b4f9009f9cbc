"""The matcher protocol: two RGB panoramas in, spherical correspondences out."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from ..fileio import atomic_path
from ..geometry.two_view import RelativePose
from ..geometry.verify import Verdict, VerifyOptions, verify_matches
from ..sphere import pixel_to_bearing


@dataclass
class Matches:
    """Correspondences between panoramas A and B.

    ``points_*`` are ERP pixel coordinates (N,2) in the convention of :mod:`edm_sfm.sphere` (pixel centres at +0.5),
    ``bearings_*`` the unit vectors (N,3) of those pixels, ``scores`` (N,) in [0, 1] (higher = surer);
    ``groups`` (N,) int, only for pooled matchers (:mod:`edm_sfm.matching.union`): which part found each match.
    """

    points_a: np.ndarray
    points_b: np.ndarray
    bearings_a: np.ndarray
    bearings_b: np.ndarray
    scores: np.ndarray
    groups: np.ndarray | None = None

    @classmethod
    def from_points(
        cls,
        points_a: np.ndarray,
        points_b: np.ndarray,
        size_a: tuple[int, int],
        size_b: tuple[int, int],
        scores: np.ndarray | None = None,
    ) -> "Matches":
        """Build from pixel coordinates; ``size_*`` is (width, height) of each image."""
        points_a = np.asarray(points_a, dtype=np.float64).reshape(-1, 2)
        points_b = np.asarray(points_b, dtype=np.float64).reshape(-1, 2)
        scores = np.ones(len(points_a)) if scores is None else np.asarray(scores, dtype=np.float64)
        return cls(
            points_a,
            points_b,
            pixel_to_bearing(points_a, *size_a),
            pixel_to_bearing(points_b, *size_b),
            scores,
        )

    def __len__(self) -> int:
        return len(self.points_a)

    def select(self, keep: np.ndarray) -> "Matches":
        """The subset given by a boolean mask or index array."""
        return Matches(self.points_a[keep], self.points_b[keep], self.bearings_a[keep], self.bearings_b[keep],
                       self.scores[keep], None if self.groups is None else self.groups[keep])

    def rescaled(self, scale_a: float, scale_b: float) -> "Matches":
        """Pixel coordinates multiplied by per-image factors (bearings are unchanged by a resize)."""
        return Matches(self.points_a * scale_a, self.points_b * scale_b, self.bearings_a, self.bearings_b, self.scores,
                       self.groups)


@runtime_checkable
class Matcher(Protocol):
    """Anything with a ``name`` and ``match(rgb_a, rgb_b) -> Matches`` (HxWx3 uint8 RGB ERP images)."""

    name: str

    def match(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> Matches: ...


def is_dense(matcher: object) -> bool:
    """Whether a matcher's matches are sampled from a dense warp (its ``dense_matches`` attribute: EDM), so its
    false matches are locally coherent, not independent (:mod:`edm_sfm.geometry.verify` asks more of them)."""
    return bool(getattr(matcher, "dense_matches", False))


def verify_traits(matcher: object) -> dict[str, bool]:
    """Keyword arguments of :func:`edm_sfm.geometry.verify.verify_matches` for this matcher's matches: ``dense``
    (:func:`is_dense`) and ``probabilities`` (its ``match_probabilities`` attribute: the match scores are
    probabilities, LightGlue's, that the verifier weighs)."""
    return {"dense": is_dense(matcher), "probabilities": bool(getattr(matcher, "match_probabilities", False))}


def verify_pair(matcher: object, matches: Matches, max_error_deg: float, min_inliers: int = 15,
                options: VerifyOptions | None = None, gravity: tuple | None = None) -> tuple[RelativePose, Verdict]:
    """Two-view verification of one pair's matches as this matcher's matches ask: the matcher's own ``verify``
    where it has one (a pooled matcher, :mod:`edm_sfm.matching.union`), else
    :func:`~edm_sfm.geometry.verify.verify_matches` with its :func:`verify_traits`; ``gravity``: both panoramas'
    (:attr:`Features.gravity`), if known."""
    own = getattr(matcher, "verify", None)
    if own is not None:
        return own(matches, max_error_deg, min_inliers, options, gravity)
    return verify_matches(matches.bearings_a, matches.bearings_b, matches.scores, max_error_deg, min_inliers, options,
                          **verify_traits(matcher), gravity=gravity)


@dataclass
class Features:
    """Local features of one panorama: ``points`` (N,2) ERP pixels of an image of ``size`` (width, height),
    ``descriptors`` (N,D) float32, ``scores`` (N,) detection scores; ``source``: what they were extracted from
    (a cache's validity tag, e.g. the file's size and time); ``groups`` (N,) int, only for several extractors'
    features side by side (:mod:`edm_sfm.matching.union`): which extractor found each; ``gravity`` (3,): the
    panorama's gravity in its camera frame (:mod:`edm_sfm.geometry.gravity`) where the pipeline found one."""

    points: np.ndarray
    descriptors: np.ndarray
    scores: np.ndarray
    size: tuple[int, int]
    source: str = ""
    groups: np.ndarray | None = None
    gravity: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)

    def select(self, keep: np.ndarray) -> "Features":
        """The subset given by a boolean mask or index array."""
        groups = None if self.groups is None else self.groups[keep]
        return Features(self.points[keep], self.descriptors[keep], self.scores[keep], self.size, self.source, groups,
                        self.gravity)

    def group(self, k: int) -> "Features":
        """The features of extractor ``k`` (all of them when there are no groups)."""
        return self if self.groups is None else self.select(self.groups == k)

    def save(self, path: str | Path) -> None:
        """Write as ``.npz`` atomically (an interrupted run never leaves half a file)."""
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                extra = {name: value for name, value in (("groups", self.groups), ("gravity", self.gravity))
                         if value is not None}
                np.savez(f, points=self.points, descriptors=self.descriptors, scores=self.scores,
                         size=np.asarray(self.size), source=np.asarray(self.source), **extra)

    @classmethod
    def load(cls, path: str | Path) -> "Features":
        with np.load(path) as data:
            width, height = (int(v) for v in data["size"])
            source = str(data["source"]) if "source" in data else ""
            groups = data["groups"] if "groups" in data else None
            gravity = data["gravity"] if "gravity" in data else None
            return cls(data["points"], data["descriptors"], data["scores"], (width, height), source, groups, gravity)


@runtime_checkable
class FeatureMatcher(Matcher, Protocol):
    """A matcher whose work splits into features once per image and a cheap match per pair.

    ``feature_key`` names the features (extractor and its options) so that cached ones are reused only by
    the same extractor. ``match(a, b)`` must equal ``match_features(features(a), features(b))``.
    """

    feature_key: str

    def features(self, rgb: np.ndarray) -> Features: ...

    def match_features(self, features_a: Features, features_b: Features) -> Matches: ...
