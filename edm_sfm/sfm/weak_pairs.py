"""Failed pairs, kept: the matches of every pair a sparse matcher matched but verification turned away, beside the
database (``OUT/weak_pairs/<id1>-<id2>.npz``, one atomic file each), with both panoramas' gravity, for joining
groups of panoramas that no verified pair connects (:mod:`edm_sfm.sfm.group_join`).

They are *not* in the database: COLMAP's mappers would use a pair's matches as it finds them. A pair's file is
written before its (empty) database record, so a run stopped between the two matches the pair again.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..fileio import atomic_path

log = logging.getLogger(__name__)

FOLDER = "weak_pairs"


@dataclass
class WeakPair:
    """Images ``a`` and ``b`` (database ids, by name too), their matches in full-resolution pixels (``scores``
    the matcher's), both gravity vectors (NaN: none found) and the inlier threshold of the pair's verification."""

    a: int
    b: int
    name_a: str
    name_b: str
    points_a: np.ndarray
    points_b: np.ndarray
    scores: np.ndarray
    gravity_a: np.ndarray
    gravity_b: np.ndarray
    max_error_deg: float

    def swapped(self) -> WeakPair:
        """The same pair from ``b``."""
        return WeakPair(self.b, self.a, self.name_b, self.name_a, self.points_b, self.points_a, self.scores,
                        self.gravity_b, self.gravity_a, self.max_error_deg)


def folder_of(database_path: str | Path) -> Path:
    """Where the failed pairs of a database are kept (beside it)."""
    return Path(database_path).parent / FOLDER


def _vector(value) -> np.ndarray:
    return np.full(3, np.nan) if value is None else np.asarray(value, np.float64).reshape(3)


def save(folder: Path, pair: WeakPair) -> None:
    """Write one pair atomically (it replaces an earlier file of the same two images)."""
    low, high = sorted((pair.a, pair.b))
    with atomic_path(folder / f"{low}-{high}.npz") as tmp:
        np.savez(tmp, ids=np.array([pair.a, pair.b]), names=np.array([pair.name_a, pair.name_b]),
                 points_a=pair.points_a.astype(np.float32), points_b=pair.points_b.astype(np.float32),
                 scores=pair.scores.astype(np.float32), gravity=np.stack([_vector(pair.gravity_a),
                                                                          _vector(pair.gravity_b)]),
                 max_error_deg=np.float64(pair.max_error_deg))


def files(folder: Path) -> list[Path]:
    """The pair files in ``folder`` (not the hidden temporary files of a write a stop interrupted)."""
    return sorted(p for p in folder.glob("*-*.npz") if not p.name.startswith(".")) if folder.is_dir() else []


def load(folder: Path, names: dict[int, str]) -> list[WeakPair]:
    """The pairs kept in ``folder`` whose two images are still ``names`` (database id -> name)."""
    pairs = []
    for path in files(folder):
        try:
            data = np.load(path)
        except (OSError, ValueError, EOFError) as error:  # not one of ours, or damaged: the pair is lost, not the run
            log.warning("skipping %s: %s", path, error)
            continue
        with data:
            (a, b), (name_a, name_b) = (int(v) for v in data["ids"]), (str(v) for v in data["names"])
            if names.get(a) != name_a or names.get(b) != name_b:
                continue  # a panorama removed (or its id reused) since
            gravity = data["gravity"].astype(np.float64)
            pairs.append(WeakPair(a, b, name_a, name_b, data["points_a"].astype(np.float64),
                                  data["points_b"].astype(np.float64), data["scores"].astype(np.float64),
                                  gravity[0], gravity[1], float(data["max_error_deg"])))
    return pairs
