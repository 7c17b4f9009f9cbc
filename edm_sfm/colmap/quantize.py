"""Dense pixel matches of many pairs -> per-image keypoints, so that COLMAP can build multi-view tracks.

Each image has an append-only list of keypoints, one per occupied grid cell
``(floor(u / cell), floor(v / cell))`` in ERP pixels (:mod:`edm_sfm.sphere`). A match point that falls in an occupied
cell reuses that cell's keypoint, so the same scene point matched in pairs A-B and B-C gets one keypoint in B
and COLMAP chains the two matches into a 3-view track.

Decisions:
- **Location = running mean** of the matched points that fell in the cell (sub-cell jitter averages out).
  Keypoints therefore move slightly while pairs are added: write :meth:`KeypointQuantizer.keypoints` to the
  database after the last pair (the indices never change, only the locations). Seeded keypoints (resume)
  count as one observation.
- **Seam**: ``u`` is wrapped into ``[0, W)`` before quantising when the image width is known
  (:meth:`set_image_size`), so ``u = W`` (what ``bearing_to_pixel`` returns for theta = pi) and ``u = W + 0.1``
  land in column 0. Cells never straddle the seam: ``u = 0.1`` and ``u = W - 0.1`` are 0.2 px apart on the
  sphere but in the first and the last column, i.e. two keypoints, exactly as two points 0.2 px apart on either
  side of any other cell border. Rows are clamped to the image (``v = H`` joins the last row).
  Without a known size nothing wraps (``u = W`` becomes its own cell): pass ``image_sizes``, call
  :meth:`KeypointQuantizer.set_image_size`, or build it with :meth:`KeypointQuantizer.from_database`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

_ROW = np.int64(1) << np.int64(32)  # cell key = row * 2**32 + column (column >= 0 once wrapped)


class _ImageCells:
    """The keypoints of one image: cell key -> index, plus per-keypoint running sums (growable arrays)."""

    def __init__(self) -> None:
        self.index: dict[int, int] = {}
        self.sums = np.zeros((64, 2))
        self.counts = np.zeros(64)
        self.size = 0

    def append(self, points: np.ndarray) -> None:
        need = self.size + len(points)
        if need > len(self.counts):
            capacity = max(need, 2 * len(self.counts))
            self.sums = np.concatenate([self.sums, np.zeros((capacity - len(self.counts), 2))])
            self.counts = np.concatenate([self.counts, np.zeros(capacity - len(self.counts))])
        self.sums[self.size : need] = points
        self.counts[self.size : need] = 1.0
        self.size = need

    def accumulate(self, indices: np.ndarray, points: np.ndarray) -> None:
        np.add.at(self.sums, indices, points)
        np.add.at(self.counts, indices, 1.0)

    def locations(self) -> np.ndarray:
        sums, counts = self.sums[: self.size], self.counts[: self.size]
        return (sums / counts[:, None]).astype(np.float32)


class KeypointQuantizer:
    """Quantise dense matches into per-image keypoints on a ``cell_size``-pixel grid (see the module doc)."""

    def __init__(self, cell_size: float = 2.0, image_sizes: Mapping[int, tuple[int, int]] | None = None):
        if not cell_size > 0:
            raise ValueError("cell_size must be positive")
        self.cell_size = float(cell_size)
        self._sizes: dict[int, tuple[int, int]] = {}
        self._images: dict[int, _ImageCells] = {}
        for image_id, (width, height) in (image_sizes or {}).items():
            self.set_image_size(image_id, width, height)

    @classmethod
    def from_database(cls, database, cell_size: float = 2.0) -> KeypointQuantizer:
        """Resume from an :class:`~edm_sfm.colmap.database.ErpDatabase`: sizes and keypoints of every image."""
        quantizer = cls(cell_size, database.image_sizes())
        for image_id in quantizer._sizes:
            kps = database.keypoints(image_id)
            if len(kps):
                quantizer.seed(image_id, kps)
        return quantizer

    def set_image_size(self, image_id: int, width: int, height: int) -> None:
        """Tell the quantiser an image's size so that columns wrap at the seam and rows clamp."""
        size = (int(width), int(height))
        if self.num_keypoints(image_id) and self._sizes.get(int(image_id)) != size:
            raise ValueError(f"image {image_id} already has keypoints: set its size before adding any")
        self._sizes[int(image_id)] = size

    def _cells(self, image_id: int) -> _ImageCells:
        return self._images.setdefault(int(image_id), _ImageCells())

    def _wrap(self, image_id: int, points: np.ndarray) -> np.ndarray:
        """Points with ``u`` wrapped into [0, W) and ``v`` clipped into [0, H] when the size is known."""
        points = np.array(points, dtype=np.float64).reshape(-1, 2)
        if not np.isfinite(points).all():
            raise ValueError("points must be finite")
        size = self._sizes.get(int(image_id))
        if size is not None:
            width, height = size
            points[:, 0] = np.mod(points[:, 0], width)
            points[:, 0][points[:, 0] >= width] = 0.0  # np.mod(-tiny, W) can round to W
            points[:, 1] = np.clip(points[:, 1], 0.0, height)
        return points

    def _keys(self, image_id: int, points: np.ndarray) -> np.ndarray:
        """Cell keys (int64) of wrapped points."""
        col = np.floor(points[:, 0] / self.cell_size).astype(np.int64)
        row = np.floor(points[:, 1] / self.cell_size).astype(np.int64)
        size = self._sizes.get(int(image_id))
        if size is not None:
            width, height = size
            col = np.clip(col, 0, math.ceil(width / self.cell_size) - 1)
            row = np.clip(row, 0, math.ceil(height / self.cell_size) - 1)
        else:  # no wrapping: shift so that the column stays non-negative in the key
            col = col + (np.int64(1) << np.int64(31))
        return row * _ROW + col

    def seed(self, image_id: int, keypoints: np.ndarray) -> None:
        """Start an image from existing keypoints (e.g. a database's, to resume); their indices stay as given.

        Must come before any pair of that image. Seeds are stored seam-wrapped (``u = W`` becomes 0, the same
        ray). A seed whose cell is already taken by an earlier seed keeps its index, but new points in that cell
        map to the earlier one.
        """
        cells = self._cells(image_id)
        if cells.size:
            raise ValueError(f"image {image_id} already has keypoints; seed it before adding pairs")
        points = self._wrap(image_id, keypoints)
        for i, key in enumerate(self._keys(image_id, points).tolist()):
            cells.index.setdefault(key, i)
        cells.append(points)

    def add_pair(
        self,
        image_a: int,
        image_b: int,
        points_a: np.ndarray,
        points_b: np.ndarray,
        scores: np.ndarray | None = None,
    ) -> np.ndarray:
        """Quantise one pair's matches; returns uint32 (M, 2) keypoint-index matches (A, B).

        Each keypoint of A and each of B appears at most once: matches are taken greedily by descending
        score (ties keep input order) and one whose A or B keypoint is already used is dropped. The result is
        in that order (best first). Only kept matches create keypoints and move their running means.
        """
        if int(image_a) == int(image_b):
            raise ValueError("a pair needs two different images")
        pa, pb = self._wrap(image_a, points_a), self._wrap(image_b, points_b)
        if len(pa) != len(pb):
            raise ValueError("points_a and points_b must have the same length")
        if scores is None:
            order = np.arange(len(pa))
        else:
            scores = np.asarray(scores, dtype=np.float64).reshape(-1)
            if len(scores) != len(pa):
                raise ValueError("scores must have one value per match")
            order = np.argsort(-scores, kind="stable")
        keep = _greedy_one_to_one(self._keys(image_a, pa)[order], self._keys(image_b, pb)[order])
        kept = order[keep]
        ia = self._assign(image_a, pa[kept])
        ib = self._assign(image_b, pb[kept])
        return np.stack([ia, ib], axis=1).astype(np.uint32).reshape(-1, 2)

    def _assign(self, image_id: int, points: np.ndarray) -> np.ndarray:
        """Keypoint indices of points (each in a distinct cell), creating keypoints for new cells."""
        cells = self._cells(image_id)
        keys = self._keys(image_id, points).tolist()
        indices = np.empty(len(keys), dtype=np.int64)
        new = []
        for i, key in enumerate(keys):
            index = cells.index.get(key)
            if index is None:
                index = cells.index[key] = cells.size + len(new)
                new.append(i)
            indices[i] = index
        old = np.setdiff1d(np.arange(len(keys)), new, assume_unique=True)
        if len(new):
            cells.append(points[new])
        if len(old):
            cells.accumulate(indices[old], points[old])
        return indices

    def keypoints(self, image_id: int) -> np.ndarray:
        """float32 (K, 2) keypoints of an image (running means); (0, 2) if it has none."""
        cells = self._images.get(int(image_id))
        return cells.locations() if cells is not None else np.zeros((0, 2), dtype=np.float32)

    def image_ids(self) -> list[int]:
        """Images that have keypoints."""
        return sorted(i for i, c in self._images.items() if c.size)

    def num_keypoints(self, image_id: int) -> int:
        cells = self._images.get(int(image_id))
        return cells.size if cells is not None else 0


def _greedy_one_to_one(keys_a: np.ndarray, keys_b: np.ndarray) -> np.ndarray:
    """Indices (into the given order) of the matches kept so that no key of A or of B repeats."""
    used_a: set[int] = set()
    used_b: set[int] = set()
    keep = []
    for i, (ka, kb) in enumerate(zip(keys_a.tolist(), keys_b.tolist())):
        if ka in used_a or kb in used_b:
            continue
        used_a.add(ka)
        used_b.add(kb)
        keep.append(i)
    return np.asarray(keep, dtype=np.int64)
