"""SIFT on the ERP image: the baseline matcher.

Features are detected on the panorama padded circularly across the seam so that keypoints near
longitude ±180° see their true neighbourhood; descriptors are RootSIFT; matches pass Lowe's ratio
test and a mutual nearest-neighbour check.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import cv2
import numpy as np

from .base import Matches


class SiftMatcher:
    """``load_matcher("sift", max_features=8000, ratio=0.8)``."""

    name = "sift"

    def __init__(self, max_features: int = 8000, ratio: float = 0.8, seam_padding: int = 32, cache_size: int = 16):
        self.max_features = max_features
        self.ratio = ratio
        self.seam_padding = seam_padding
        self._sift = cv2.SIFT_create(nfeatures=max_features)
        self._cache: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._cache_size = cache_size

    def features(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints (N,2) in pixels (DESIGN.md §2) and RootSIFT descriptors (N,128) of one panorama."""
        key = hashlib.blake2b(rgb.tobytes(), digest_size=16).digest() + str(rgb.shape).encode()
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        width = gray.shape[1]
        pad = min(self.seam_padding, width)
        padded = np.concatenate([gray[:, -pad:], gray, gray[:, :pad]], axis=1)
        keypoints, descriptors = self._sift.detectAndCompute(padded, None)
        if descriptors is None or not keypoints:
            result = (np.zeros((0, 2)), np.zeros((0, 128), np.float32))
        else:
            # OpenCV puts pixel centres at integers; DESIGN.md §2 at +0.5.
            points = np.array([kp.pt for kp in keypoints], dtype=np.float64) + [0.5 - pad, 0.5]
            inside = (points[:, 0] >= 0) & (points[:, 0] < width)  # padded copies are duplicates
            descriptors = descriptors[inside]
            descriptors = descriptors / np.maximum(descriptors.sum(axis=1, keepdims=True), 1e-9)
            result = (points[inside], np.sqrt(descriptors).astype(np.float32))
        self._cache[key] = result
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return result

    def match(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> Matches:
        points_a, desc_a = self.features(rgb_a)
        points_b, desc_b = self.features(rgb_b)
        size_a, size_b = (rgb_a.shape[1], rgb_a.shape[0]), (rgb_b.shape[1], rgb_b.shape[0])
        if len(points_a) < 2 or len(points_b) < 2:
            return Matches.from_points(np.zeros((0, 2)), np.zeros((0, 2)), size_a, size_b)
        matcher = cv2.BFMatcher(cv2.NORM_L2)
        forward = matcher.knnMatch(desc_a, desc_b, k=2)
        backward = matcher.knnMatch(desc_b, desc_a, k=1)
        best_in_a = np.array([m[0].trainIdx for m in backward])
        idx_a, idx_b, scores = [], [], []
        for first, second in (pair for pair in forward if len(pair) == 2):
            if first.distance < self.ratio * second.distance and best_in_a[first.trainIdx] == first.queryIdx:
                idx_a.append(first.queryIdx)
                idx_b.append(first.trainIdx)
                scores.append(1.0 - first.distance / max(second.distance, 1e-9))
        return Matches.from_points(points_a[idx_a], points_b[idx_b], size_a, size_b, np.array(scores))
