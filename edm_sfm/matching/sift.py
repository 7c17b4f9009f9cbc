"""SIFT on the ERP image: the baseline matcher, features once per image, a cheap match per pair.

Features are detected on the panorama padded circularly across the seam, so keypoints near longitude ±180°
see their true neighbourhood (the padded duplicates are dropped); descriptors are RootSIFT, optionally
domain-size pooled (averaged over several support sizes, as COLMAP's ``domain_size_pooling``). A pair is
matched from one float32 matrix product of the descriptors: mutual nearest neighbours that pass Lowe's
ratio test.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import InputError
from ..sphere import seam_padded
from .base import Features, Matches

_CHUNK = 2048  # rows of the similarity matrix at a time (memory stays ~ _CHUNK x N floats)


class SiftMatcher:
    """``load_matcher("sift", max_features=8192, contrast_threshold=0.0125, ...)``.

    ``max_features`` caps keypoint locations, as COLMAP's ``max_num_features`` (a location with a second
    orientation gives two descriptors). ``contrast_threshold`` is OpenCV's, divided by the 3 layers per octave:
    0.02 is COLMAP's peak threshold 0.00667, OpenCV's default 0.04 twice that. OpenCV's SIFT always starts at
    the 2x upsampled octave (COLMAP's ``first_octave=-1``); ``precise_upscale`` makes that upsampling exact.
    ``dsp_scales`` > 1 pools each descriptor over that many support sizes from 1/6x to 3x (COLMAP's range).

    The default threshold is measured (``edm-sfm bench sift``, 6 textureless rendered tours at 1024 wide,
    correct verified pairs of 396): 0.04 gave 55 and 0.02 72 (first 3 tours of 198 pairs), 0.01 85 there and
    254 on all 6, 0.0125 244 (COLMAP's own SIFT 237). 0.0125 rather than 0.01 because at 512 wide 0.01 lets in
    a marginal pair that costs the mapper two panoramas on the tour test. 0.005 gave 89 of 198 at 1.7x the
    features; pooling over 5 sizes 88 at 2.5x the extraction time, so neither is the default.
    """

    name = "sift"

    def __init__(self, max_features: int = 8192, ratio: float = 0.8, contrast_threshold: float = 0.0125,
                 edge_threshold: float = 10.0, precise_upscale: bool = True, dsp_scales: int = 1,
                 seam_padding: int = 96):
        if max_features < 1 or not 0 < ratio <= 1 or contrast_threshold < 0 or dsp_scales < 1 or seam_padding < 0:
            raise InputError("sift: max_features and dsp_scales must be >= 1, ratio in (0, 1], "
                             "contrast_threshold and seam_padding >= 0")
        self.max_features, self.ratio, self.seam_padding = max_features, ratio, seam_padding
        self.contrast_threshold, self.edge_threshold = contrast_threshold, edge_threshold
        self.precise_upscale, self.dsp_scales = precise_upscale, dsp_scales

    @property
    def feature_key(self) -> str:
        """Names the extractor and every option that changes the features (not ``ratio``: matching only)."""
        return (f"sift-n{self.max_features}-c{self.contrast_threshold:g}-e{self.edge_threshold:g}"
                f"-u{int(self.precise_upscale)}-dsp{self.dsp_scales}-pad{self.seam_padding}")

    def _detector(self, nfeatures: int) -> cv2.SIFT:
        return cv2.SIFT_create(nfeatures=nfeatures, contrastThreshold=self.contrast_threshold,
                               edgeThreshold=self.edge_threshold, enable_precise_upscale=self.precise_upscale)

    def features(self, rgb: np.ndarray) -> Features:
        """Keypoints (N,2) in pixels (:mod:`edm_sfm.sphere`), RootSIFT descriptors (N,128) and responses of one
        panorama."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"sift: expected an HxWx3 uint8 RGB image, got {rgb.dtype} {rgb.shape}")
        height, width = rgb.shape[:2]
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        pad = min(self.seam_padding, width)
        padded = seam_padded(gray, pad)
        # The cap applies to the padded image and counts orientations: ask for more, cut after dropping duplicates.
        sift = self._detector(int(np.ceil(2 * self.max_features * padded.shape[1] / width)))
        keypoints = sift.detect(padded, None)
        # OpenCV puts pixel centres at integers; edm_sfm.sphere at +0.5.
        points = np.array([kp.pt for kp in keypoints], np.float64).reshape(-1, 2) + [0.5 - pad, 0.5]
        response = np.array([kp.response for kp in keypoints], np.float64)
        inside = np.flatnonzero((points[:, 0] >= 0) & (points[:, 0] < width))
        inside = inside[np.argsort(-response[inside], kind="stable")]
        # max_features counts locations, as COLMAP's max_num_features: a second orientation comes on top.
        _, first, location = np.unique(points[inside], axis=0, return_index=True, return_inverse=True)
        rank = np.empty(len(first), np.int64)
        rank[np.argsort(first)] = np.arange(len(first))  # locations in order of their best response
        inside = inside[rank[location.reshape(-1)] < self.max_features]
        keypoints = [keypoints[i] for i in inside]
        if not keypoints:
            return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0), (width, height))
        descriptors = self._describe(sift, padded, keypoints)
        return Features(points[inside], descriptors, response[inside], (width, height))

    def _describe(self, sift: cv2.SIFT, image: np.ndarray, keypoints: list) -> np.ndarray:
        """RootSIFT descriptors (unit L2 norm), pooled over ``dsp_scales`` support sizes when > 1."""
        if self.dsp_scales == 1:
            scales = [1.0]
        else:
            scales = np.linspace(1.0 / 6.0, 3.0, self.dsp_scales)
        total = np.zeros((len(keypoints), 128), np.float64)
        for scale in scales:
            scaled = [cv2.KeyPoint(kp.pt[0], kp.pt[1], kp.size * scale, kp.angle, kp.response, kp.octave,
                                   kp.class_id) for kp in keypoints] if scale != 1.0 else keypoints
            returned, descriptors = sift.compute(image, scaled)
            if len(returned) != len(keypoints):  # OpenCV drops none for SIFT; guard the row order anyway
                raise RuntimeError("sift: OpenCV dropped keypoints while computing descriptors")
            total += descriptors / np.maximum(descriptors.sum(axis=1, keepdims=True), 1e-9)
        return np.sqrt(total / np.maximum(total.sum(axis=1, keepdims=True), 1e-12)).astype(np.float32)

    def match_features(self, features_a: Features, features_b: Features) -> Matches:
        """Mutual nearest neighbours passing the ratio test; scores are 1 - d1/d2."""
        idx_a, idx_b, scores = mutual_ratio_matches(features_a.descriptors, features_b.descriptors, self.ratio)
        return Matches.from_points(features_a.points[idx_a], features_b.points[idx_b], features_a.size,
                                   features_b.size, scores)

    def match(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> Matches:
        return self.match_features(self.features(rgb_a), self.features(rgb_b))


def mutual_ratio_matches(desc_a: np.ndarray, desc_b: np.ndarray,
                         ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices (a, b) of mutual nearest neighbours of unit-norm descriptors whose nearest distance is below
    ``ratio`` times the second nearest (in A -> B), and their scores 1 - d1/d2."""
    n_a, n_b = len(desc_a), len(desc_b)
    empty = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    if n_a < 1 or n_b < 2:
        return empty
    desc_a = np.ascontiguousarray(desc_a, np.float32)
    desc_b_t = np.ascontiguousarray(np.asarray(desc_b, np.float32).T)
    best_b = np.empty(n_a, np.int64)
    sim1, sim2 = np.empty(n_a, np.float32), np.empty(n_a, np.float32)
    col_best = np.full(n_b, -np.inf, np.float32)
    for start in range(0, n_a, _CHUNK):
        sim = desc_a[start:start + _CHUNK] @ desc_b_t
        rows, stop = np.arange(len(sim)), start + len(sim)
        best = sim.argmax(axis=1)
        best_b[start:stop], sim1[start:stop] = best, sim[rows, best]
        np.maximum(col_best, sim.max(axis=0), out=col_best)  # max over axis 0 is fast, argmax is not
        sim[rows, best] = -np.inf
        sim2[start:stop] = sim.max(axis=1)
    # Unit vectors: squared distance = 2 - 2 similarity.
    d1 = np.sqrt(np.maximum(2.0 - 2.0 * sim1.astype(np.float64), 0.0))
    d2 = np.sqrt(np.maximum(2.0 - 2.0 * sim2.astype(np.float64), 0.0))
    # Mutual: A's best in B has A's row as its own best (the same float); of tied rows the first is kept.
    keep = (d1 < ratio * d2) & (sim1 >= col_best[best_b])
    idx_a = np.flatnonzero(keep)
    idx_a = np.sort(idx_a[np.unique(best_b[idx_a], return_index=True)[1]])
    return idx_a, best_b[idx_a], 1.0 - d1[idx_a] / np.maximum(d2[idx_a], 1e-9)
