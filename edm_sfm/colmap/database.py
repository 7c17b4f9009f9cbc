"""A COLMAP database of equirectangular (ERP) images, written through ``pycolmap.Database`` (4.x).

Every image gets COLMAP 4's full record: an ``EQUIRECTANGULAR`` camera (params ``[W, H]``) and a
trivial rig whose reference sensor is that camera (both one per distinct image size), the image, and a frame
of that rig holding the image. Keypoints are float32 ``(N, 2)`` ERP pixels (:mod:`edm_sfm.sphere`, pixel centres
at +0.5).

Pair ordering: COLMAP keys a pair by ``(min id, max id)``. ``pycolmap.Database`` itself swaps the match
columns, inverts ``cam2_from_cam1`` and transposes ``E`` when a pair is written or read as
``(larger id, smaller id)`` (measured on 4.2.1), so this wrapper passes the caller's order straight through:
whatever order you write, reading in any order gives matches and poses in *that* reading order.
"""

from __future__ import annotations

import os
import sqlite3
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from ..errors import InputError
from ..geometry.two_view import essential_from_pose

Config = pycolmap.TwoViewGeometryConfiguration

_NO_POSE = {int(Config.UNDEFINED), int(Config.DEGENERATE), int(Config.WATERMARK), int(Config.MULTIPLE)}


def _as_matches(matches: np.ndarray | None) -> np.ndarray:
    if matches is None:
        return np.zeros((0, 2), dtype=np.uint32)
    arr = np.asarray(matches)
    if arr.size and (arr.min() < 0 or arr.max() > np.iinfo(np.uint32).max):
        raise ValueError("match indices must fit uint32")
    return np.ascontiguousarray(arr.reshape(-1, 2), dtype=np.uint32)


@dataclass
class PairGeometry:
    """The two-view geometry of a pair as estimated by *our* solver, image 1 -> image 2.

    ``config``: ``CALIBRATED`` (a pose with a baseline), ``PANORAMIC`` (pure rotation; ``translation`` is 0)
    or ``DEGENERATE`` / ``UNDEFINED`` (failure: neither a pose nor inliers are stored, because COLMAP's
    correspondence graph would use the inliers of any config). ``rotation`` (3x3) and ``translation``
    (3,) are ``cam2_from_cam1``: ``x2 = R x1 + t``. ``inlier_matches`` are uint32 (M, 2) keypoint indices.
    """

    config: int | Config
    rotation: np.ndarray | None = None
    translation: np.ndarray | None = None
    inlier_matches: np.ndarray | None = None

    @property
    def is_valid(self) -> bool:
        """False for the failure configs (UNDEFINED, DEGENERATE, WATERMARK, MULTIPLE)."""
        return int(self.config) not in _NO_POSE

    @property
    def has_pose(self) -> bool:
        return self.is_valid and self.rotation is not None

    def to_pycolmap(self) -> pycolmap.TwoViewGeometry:
        """A ``pycolmap.TwoViewGeometry`` with config, ``cam2_from_cam1``, ``E = [t]x R`` and inliers."""
        geometry = pycolmap.TwoViewGeometry()
        geometry.config = int(self.config)  # the field is an int in 4.2, not the enum
        # COLMAP's DatabaseCache uses a pair's inliers whatever its config, so a failure keeps none.
        geometry.inlier_matches = _as_matches(self.inlier_matches if self.is_valid else None)
        if self.has_pose:
            rotation = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
            translation = (
                np.zeros(3) if self.translation is None else np.asarray(self.translation, np.float64).reshape(3)
            )
            geometry.cam2_from_cam1 = pycolmap.Rigid3d(pycolmap.Rotation3d(rotation), translation)
            if int(self.config) == int(Config.CALIBRATED):
                geometry.E = essential_from_pose(rotation, translation)
        return geometry

    @classmethod
    def from_pose(
        cls,
        status: str,
        rotation: np.ndarray | None,
        translation: np.ndarray | None,
        inlier_matches: np.ndarray | None = None,
    ) -> PairGeometry:
        """From a solver status: "ok" -> CALIBRATED, "pure_rotation" -> PANORAMIC (t = 0), else DEGENERATE."""
        if status == "ok":
            return cls(Config.CALIBRATED, rotation, translation, inlier_matches)
        if status == "pure_rotation":
            return cls(Config.PANORAMIC, rotation, np.zeros(3), inlier_matches)
        return cls(Config.DEGENERATE)

    @classmethod
    def from_pycolmap(cls, geometry: pycolmap.TwoViewGeometry) -> PairGeometry:
        pose = geometry.cam2_from_cam1
        return cls(
            config=Config(int(geometry.config)),
            rotation=None if pose is None else np.array(pose.rotation.matrix()),
            translation=None if pose is None else np.array(pose.translation),
            inlier_matches=np.array(geometry.inlier_matches, dtype=np.uint32).reshape(-1, 2),
        )

    def inverted(self) -> PairGeometry:
        """The same geometry seen from image 2 -> image 1 (pose inverted, match columns swapped)."""
        rotation = translation = None
        if self.rotation is not None:
            rotation = np.asarray(self.rotation, dtype=np.float64).T
            t = np.zeros(3) if self.translation is None else np.asarray(self.translation, np.float64)
            translation = -rotation @ t
        inliers = None if self.inlier_matches is None else _as_matches(self.inlier_matches)[:, ::-1].copy()
        return PairGeometry(self.config, rotation, translation, inliers)


def _check_sqlite(path: Path) -> None:
    """InputError naming SQLite's own cause when ``path`` is not a readable database (pycolmap's error only says
    that no database factory succeeded, the cause goes to its log)."""
    try:
        with closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as connection:
            connection.execute("PRAGMA schema_version").fetchone()
    except sqlite3.Error as error:
        raise InputError(f"{path}: not a readable COLMAP database ({error}); delete it (or re-run with --overwrite) "
                         "to match again") from None


def keep_only(path: Path, names: set[str]) -> list[str]:
    """Rewrite the database at ``path`` with only the images ``names`` (their keypoints, and the matches and
    two-view geometries among them): COLMAP's database cannot delete an image. Returns the names dropped."""
    with ErpDatabase(path) as old:
        ids, sizes = old.image_ids(), old.image_sizes()
        dropped = sorted(set(ids) - set(names))
        if not dropped:
            return []
        tmp = path.with_name(f".{path.name}.keep")
        tmp.unlink(missing_ok=True)
        with ErpDatabase(tmp) as new:
            renumbered = {}
            for name, image_id in sorted(ids.items(), key=lambda item: item[1]):  # ids keep their order
                if name not in dropped:
                    renumbered[image_id] = new.add_image(name, *sizes[image_id])
                    keypoints = old.keypoints(image_id)
                    if len(keypoints):
                        new.set_keypoints(renumbered[image_id], keypoints)
            with new.transaction():
                for a, b in old.pairs(include_empty=True):
                    if a in renumbered and b in renumbered:
                        new.write_pair(renumbered[a], renumbered[b], old.read_matches(a, b),
                                       old.read_two_view_geometry(a, b))
    os.replace(tmp, path)
    return dropped


class ErpDatabase:
    """A COLMAP database of ERP images; a context manager (closes on exit).

    ``path`` is the database file; an existing directory means ``<dir>/database.db``.
    """

    def __init__(self, path: str | os.PathLike):
        path = Path(path)
        if path.is_dir():
            path = path / "database.db"
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        if path.is_file() and path.stat().st_size:
            _check_sqlite(path)
        self.db = pycolmap.Database.open(str(path))
        self._image_ids: dict[str, int] = {im.name: int(im.image_id) for im in self.db.read_all_images()}
        self._cameras: dict[tuple[int, int], tuple[pycolmap.Camera, int]] = {}  # size -> (camera, rig id)
        rigs = {}
        for rig in self.db.read_all_rigs():
            rigs[int(rig.ref_sensor_id.id)] = int(rig.rig_id)
        for cam in self.db.read_all_cameras():
            if cam.model == pycolmap.CameraModelId.EQUIRECTANGULAR and int(cam.camera_id) in rigs:
                self._cameras.setdefault((int(cam.width), int(cam.height)), (cam, rigs[int(cam.camera_id)]))

    # --- lifetime ------------------------------------------------------------------------

    def close(self) -> None:
        if self.db is not None:
            self.db.close()
            self.db = None

    def __enter__(self) -> ErpDatabase:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def transaction(self) -> pycolmap.DatabaseTransaction:
        """``with db.transaction(): ...`` groups writes into one SQLite commit.

        It commits on exit even when the block raises (no rollback). Single writes are already fast
        (about 0.2 ms for a pair of 5000 matches on 4.2.1), so this is for atomicity of a group, not speed.
        """
        return pycolmap.DatabaseTransaction(self.db)

    # --- cameras, rigs, frames, images -------------------------------------------------------

    def _camera(self, width: int, height: int) -> tuple[pycolmap.Camera, int]:
        """The camera of an image size and its rig, created on first use.

        A sensor can be in one rig only (the database refuses a second rig with the same reference sensor),
        so images of one size share one camera and one trivial rig and each has its own frame, as COLMAP's
        feature extractor does.
        """
        key = (int(width), int(height))
        if key not in self._cameras:
            cam = pycolmap.Camera.create_from_model_id(0, pycolmap.CameraModelId.EQUIRECTANGULAR, 0, *key)
            camera_id = self.db.write_camera(cam)
            # write_camera does not set the Python object's id: re-read it so that sensor_id is right.
            cam = self.db.read_camera(camera_id)
            rig = pycolmap.Rig()
            rig.add_ref_sensor(cam.sensor_id)
            self._cameras[key] = (cam, int(self.db.write_rig(rig)))
        return self._cameras[key]

    def add_image(self, name: str, width: int, height: int) -> int:
        """Add an image and its frame; an existing name returns its id (the size must be the same)."""
        if name in self._image_ids:
            image_id = self._image_ids[name]
            if self.image_size(image_id) != (int(width), int(height)):
                raise ValueError(f"image {name!r} is already in the database with size {self.image_size(image_id)}")
            return image_id
        if width != 2 * height:
            raise ValueError(f"ERP image {name!r} must be 2:1, got {width}x{height}")
        cam, rig_id = self._camera(width, height)
        image_id = int(self.db.write_image(pycolmap.Image(name=name, camera_id=cam.camera_id)))
        frame = pycolmap.Frame()
        frame.rig_id = rig_id
        frame.add_data_id(pycolmap.data_t(cam.sensor_id, image_id))
        self.db.write_frame(frame)
        self._image_ids[name] = image_id
        return image_id

    def image_ids(self) -> dict[str, int]:
        """Image name -> image id."""
        return dict(self._image_ids)

    def image_size(self, image_id: int) -> tuple[int, int]:
        """(width, height) of an image."""
        cam = self.db.read_camera(self.db.read_image(image_id).camera_id)
        return int(cam.width), int(cam.height)

    def image_sizes(self) -> dict[int, tuple[int, int]]:
        """Image id -> (width, height), for every image."""
        cams = {int(c.camera_id): (int(c.width), int(c.height)) for c in self.db.read_all_cameras()}
        return {int(im.image_id): cams[int(im.camera_id)] for im in self.db.read_all_images()}

    # --- keypoints ----------------------------------------------------------------------------

    def keypoints(self, image_id: int) -> np.ndarray:
        """Keypoints (N, 2) float32 (only u, v even if more columns are stored); (0, 2) when none."""
        if not self.db.exists_keypoints(image_id):
            return np.zeros((0, 2), dtype=np.float32)
        kps = np.asarray(self.db.read_keypoints(image_id), dtype=np.float32)
        return kps[:, :2].copy() if kps.size else np.zeros((0, 2), dtype=np.float32)

    def set_keypoints(self, image_id: int, keypoints: np.ndarray) -> None:
        """Write or replace an image's keypoints.

        ``write_keypoints`` fails on an image that has keypoints and ``update_keypoints`` silently does
        nothing on one that has none, so choose by ``exists_keypoints``. Replacing must keep the indices that
        stored matches refer to (append only): a shorter array than one referenced by matches is refused.
        """
        kps = np.ascontiguousarray(np.asarray(keypoints, dtype=np.float32).reshape(-1, 2))
        if not np.isfinite(kps).all():
            raise ValueError("keypoints must be finite")
        if self.db.exists_keypoints(image_id):
            if len(kps) < self.db.num_keypoints_for_image(image_id) and self._max_match_index(image_id) >= len(kps):
                raise ValueError(f"image {image_id}: new keypoints would orphan stored matches")
            self.db.update_keypoints(image_id, kps)
        else:
            self.db.write_keypoints(image_id, kps)

    def _max_match_index(self, image_id: int) -> int:
        """The largest keypoint index of ``image_id`` used by any stored match (-1 if none)."""
        best = -1
        pair_ids, matches = self.db.read_all_matches()
        for pair_id, m in zip(pair_ids, matches):
            id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
            for col, other in ((0, id1), (1, id2)):
                if other == image_id and len(m):
                    best = max(best, int(np.max(m[:, col])))
        return best

    # --- matches and two-view geometries ------------------------------------------------------

    def has_pair(self, image_id1: int, image_id2: int) -> bool:
        """True if the pair (either order) has matches stored."""
        return bool(self.db.exists_matches(image_id1, image_id2))

    def pairs(self, include_empty: bool = True) -> list[tuple[int, int]]:
        """Pairs with a matches record, as (smaller id, larger id), sorted.

        ``include_empty`` also lists pairs written with zero matches (tried and failed), so that a resumed run
        skips them: pycolmap's ``read_num_matches`` / ``read_all_matches`` leave zero-row pairs out, so those are
        found with ``exists_matches`` over all image pairs (about 2 us a pair).
        """
        pair_ids, _ = self.db.read_num_matches()
        found = {tuple(int(i) for i in pycolmap.pair_id_to_image_pair(p)) for p in pair_ids}
        if include_empty:
            ids = sorted(self._image_ids.values())
            for k, id1 in enumerate(ids):
                for id2 in ids[k + 1 :]:
                    if (id1, id2) not in found and self.db.exists_matches(id1, id2):
                        found.add((id1, id2))
        return sorted(found)

    def write_pair(
        self,
        image_id1: int,
        image_id2: int,
        matches: np.ndarray,
        geometry: PairGeometry | None = None,
    ) -> None:
        """Write (or replace) a pair's matches and its two-view geometry, in the caller's order 1 -> 2.

        ``matches`` are uint32 (M, 2) keypoint indices (column 0 in image 1); zero matches record a pair
        that was tried and failed (see :meth:`pairs`). ``geometry`` is our solver's
        result; without one only the (unverified) matches are stored, as COLMAP does before verification.
        A valid geometry without inliers of its own takes all ``matches`` as inliers.
        """
        if image_id1 == image_id2:
            raise ValueError("a pair needs two different images")
        matches = _as_matches(matches)
        self._check_indices(image_id1, image_id2, matches)
        if geometry is not None and geometry.inlier_matches is None and geometry.is_valid:
            geometry = PairGeometry(geometry.config, geometry.rotation, geometry.translation, matches)
        if self.db.exists_matches(image_id1, image_id2):
            self.db.delete_matches(image_id1, image_id2)
        self.db.write_matches(image_id1, image_id2, matches)
        if geometry is None:
            if self.db.exists_two_view_geometry(image_id1, image_id2):
                self.db.delete_two_view_geometry(image_id1, image_id2)
        else:
            self.write_two_view_geometry(image_id1, image_id2, geometry)

    def write_two_view_geometry(self, image_id1: int, image_id2: int, geometry: PairGeometry) -> None:
        """Write (or replace) only the two-view geometry of a pair, image 1 -> image 2."""
        tvg = geometry.to_pycolmap()
        self._check_indices(image_id1, image_id2, tvg.inlier_matches)
        if self.db.exists_two_view_geometry(image_id1, image_id2):
            self.db.update_two_view_geometry(image_id1, image_id2, tvg)
        else:
            self.db.write_two_view_geometry(image_id1, image_id2, tvg)

    def _check_indices(self, image_id1: int, image_id2: int, matches: np.ndarray) -> None:
        if not len(matches):
            return
        for col, image_id in ((0, image_id1), (1, image_id2)):
            count = self.db.num_keypoints_for_image(image_id) if self.db.exists_keypoints(image_id) else 0
            if int(matches[:, col].max()) >= count:
                raise ValueError(f"match index beyond the {count} keypoints of image {image_id}: write keypoints first")

    def read_matches(self, image_id1: int, image_id2: int) -> np.ndarray:
        """Matches uint32 (M, 2) in the order asked (column 0 in ``image_id1``); (0, 2) if none."""
        if not self.db.exists_matches(image_id1, image_id2):
            return np.zeros((0, 2), dtype=np.uint32)
        return np.asarray(self.db.read_matches(image_id1, image_id2), dtype=np.uint32).reshape(-1, 2)

    def read_two_view_geometry(self, image_id1: int, image_id2: int) -> PairGeometry | None:
        """The pair's geometry as ``image_id1 -> image_id2``; None if none is stored."""
        if not self.db.exists_two_view_geometry(image_id1, image_id2):
            return None
        return PairGeometry.from_pycolmap(self.db.read_two_view_geometry(image_id1, image_id2))
