"""``edm-sfm localize``: the pose of new panoramas in an existing map, how sure it is, or why there is none.

A query is matched with the map's panoramas most like it (``candidates``, ranked by mutual nearest neighbours
of their strongest descriptors; all of them for a small map) by the map's own matcher and settings (from its
``report.json``; a COLMAP-made model: SIFT), each pair verified as in mapping (:mod:`edm_sfm.geometry.verify`),
so an unrelated query has no verified pair and gets no pose. The ``top_k`` best verified pairs give 2D-3D
correspondences: a query keypoint matched to a map keypoint within ``snap_px`` of one of the map image's
observations of a 3D point. The pose comes from the mapper's own resection (:func:`edm_sfm.sfm.resection.
pose_from_points`: a free LO-RANSAC pose and each verified pair's rotation with only the centre fitted) and must
agree with one of the verified pairs (rotation and baseline direction within 5°), as in mapping.

Uncertainty: the covariance of (rotation, centre) from the angular residuals of the inliers, cluster-robust
(the correspondences through one map panorama share its errors, so they count as one unit: the sandwich
estimator), widened for the few units it rests on (Student's t with one less degree of freedom than map
panoramas, so that two sigma stays a 95 % bound when the sigma itself is estimated from 3 or 10 of them), plus
what the query inherits from the map: the pose covariance of the map panoramas it went through
(:mod:`edm_sfm.sfm.map_uncertainty`; ``sigma_position_map`` alone), which the residuals cannot see, plus how
far the pose lies from what each verified pair says on its own (:func:`_consistency_covariance`;
``sigma_position_consistency``). That third part is measured, not modelled: on the empty-home test tours the
maps' panoramas sit 4-12 mm and 0.13-0.25 degrees (root-mean-square) from the truth where their bundle-adjustment
covariance says about 1 mm and 0.03 degrees, errors that independent pixel noise does not explain, and the
query's pairs disagreeing with its pose is where they show at query time (2-sigma coverage of the position error
on those tours' leave-one-out queries 67 % without it, 87 % with it; 2026-12-18).
``sigma_position`` (map units) and ``sigma_rotation_deg`` are root-mean-square radii, the square roots of the
traces: a 3-D error is then within two sigma with about 95 % probability or more whatever the covariance's
shape (the largest axis alone, used before, covers an isotropic 3-D error at two sigma only 74 % of the time).
"""

from __future__ import annotations

import json
import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np
import pycolmap
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from .. import sphere
from ..errors import InputError
from ..fileio import atomic_path, write_json
from ..geometry import rotation_from_axis_angle, skew
from ..geometry.poses import camera_center
from ..images import ImageInfo, nadir_mask, scan_paths
from ..matching import load_matcher
from ..matching.base import FeatureMatcher, Matches, verify_pair
from ..matching.retrieval import rank_descriptors, vote_ranking
from .pair_work import match_pair
from .pipeline import FeatureStore, ReconstructOptions, _ImageCache
from .map_uncertainty import pose_covariances
from .resection import ResectionOptions, agrees, pose_from_points
from .view_graph import Edge

RANK_FEATURES = 512  # descriptors per panorama for ranking the map's panoramas


@dataclass
class LocalizeOptions:
    top_k: int = 10  # verified map panoramas whose matches give 2D-3D correspondences
    candidates: int = 20  # map panoramas matched and verified (the most similar, see _Matching.candidates)
    snap_px: float = 1.0  # a match joins a 3D point when it lies this close to one of its observations (full res)
    min_inliers: int = 20  # 2D-3D inliers of the pose (as resection's, with its inlier ratio)
    # 2D-3D inlier threshold in pixels of the query at full size; None: the map's two-view threshold scaled to
    # full size (2 px at 1024 wide: on bench localize's leave-one-out 12 mm median error, 17 mm at mapping's 4 px)
    max_error_px: float | None = None
    max_agree_deg: float = 5.0  # the pose must agree this well with one verified pair
    workers: int = field(default_factory=lambda: min(os.cpu_count() or 1, 4))  # threads verifying candidates


@dataclass
class Map:
    """A model to localise against: the reconstruction, its images, how they were matched, per image the
    observations of 3D points (pixels and point ids, with a KD-tree) and the camera-fixed mask."""

    folder: Path
    model: pycolmap.Reconstruction
    infos: dict[str, ImageInfo]
    options: ReconstructOptions
    observations: dict[str, tuple[np.ndarray, np.ndarray, cKDTree]]
    camera_fixed: np.ndarray | None

    @classmethod
    def load(cls, folder: str | Path, images: str | Path | None = None) -> Map:
        folder = Path(folder)
        model_dir = folder / "sparse" / "0" if (folder / "sparse" / "0").is_dir() else folder
        if not any((model_dir / f"images.{ext}").is_file() for ext in ("bin", "txt")):
            raise InputError(f"{folder}: no COLMAP model (sparse/0 or images.bin here)")
        try:
            model = pycolmap.Reconstruction(str(model_dir))
        except Exception as error:  # pycolmap raises a bare RuntimeError on a corrupt model
            raise InputError(f"{model_dir}: the model cannot be read ({str(error).splitlines()[0]})") from None
        report = json.loads((folder / "report.json").read_text()) if (folder / "report.json").is_file() else {}
        images = Path(images) if images is not None else Path(report["images_dir"]) if "images_dir" in report else None
        if images is None:
            raise InputError(f"{folder}: no images folder recorded (a COLMAP-made model): pass --images DIR")
        options = _options(report.get("options", {"matcher": "sift", "max_size": None}))
        registered = [im for im in model.images.values() if im.has_pose]
        if not registered:
            raise InputError(f"{model_dir}: the model has no registered panorama")
        infos, observations = {}, {}
        for image in registered:
            path = images / image.name
            if not path.is_file():
                raise InputError(f"{images}: the map's panorama {image.name} is not there (pass --images DIR)")
            camera = model.cameras[image.camera_id]
            infos[image.name] = ImageInfo(image.name, path, int(camera.width), int(camera.height))
            seen = [(p.xy, p.point3D_id) for p in image.points2D if p.has_point3D()]
            pixels = np.array([xy for xy, _ in seen], np.float64).reshape(-1, 2)
            observations[image.name] = (pixels, np.array([i for _, i in seen], np.int64), cKDTree(pixels))
        mask_file = folder / "masks" / "camera_fixed.png"
        camera_fixed = cv2.imread(str(mask_file), cv2.IMREAD_GRAYSCALE) > 0 if mask_file.is_file() else None
        return cls(folder, model, infos, options, observations, camera_fixed)

    @cached_property
    def pose_covariances(self) -> dict[str, np.ndarray]:
        """Per map panorama, the 6x6 covariance of its (world rotation, centre) (:mod:`.map_uncertainty`)."""
        return pose_covariances(self.model)

    def mask(self, info: ImageInfo) -> np.ndarray | None:
        """The keep-mask of a panorama (map or query) at full size: the camera-fixed content and the nadir cap
        the map was matched with."""
        mask = None
        if self.camera_fixed is not None:
            mask = cv2.resize(self.camera_fixed.astype(np.uint8), (info.width, info.height),
                              interpolation=cv2.INTER_NEAREST) > 0
        if self.options.mask_nadir:
            nadir = nadir_mask(info.width, info.height, self.options.mask_nadir)
            mask = nadir if mask is None else mask & nadir
        return mask


def _options(recorded: dict) -> ReconstructOptions:
    """The map's matching settings from its report (those of ReconstructOptions that matching reads)."""
    keys = ("matcher", "max_size", "matcher_options", "max_error_px", "min_inliers", "mask_nadir")
    return ReconstructOptions(**{k: recorded[k] for k in keys if k in recorded})


class _Matching:
    """Matches of a query with map panoramas, by the map's matcher (features once per image where it can)."""

    def __init__(self, lmap: Map, matcher_name: str | None):
        options = lmap.options
        name = matcher_name or options.matcher
        self.matcher = load_matcher(name, **(options.matcher_options if name == options.matcher else {}))
        # queries apart from the map's panoramas: a query may have a map panorama's name
        self.map_cache, self.query_cache = _ImageCache(options.max_size), _ImageCache(options.max_size, capacity=2)
        self.masks: dict[str, np.ndarray] = {}
        self.map_store = self.query_store = None
        if isinstance(self.matcher, FeatureMatcher):
            self.map_store = FeatureStore(self.matcher, lmap.folder / "features", self.map_cache, self.masks)
            self.query_store = FeatureStore(self.matcher, lmap.folder / "localize" / "features", self.query_cache,
                                            self.masks)
        self.lmap, self.options = lmap, options
        self._ranked: list[np.ndarray] | None = None

    def candidates(self, query: ImageInfo, count: int) -> list[str]:
        """The ``count`` map panoramas most like the query: mutual nearest neighbours among the strongest
        ``RANK_FEATURES`` descriptors of each (all of them without per-image features, e.g. EDM)."""
        names = list(self.lmap.infos)
        if self.map_store is None or len(names) <= count:
            return names

        self._mask(query)
        mine = rank_descriptors(self.query_store.get(query), RANK_FEATURES)  # edm_sfm.matching.retrieval
        return [names[k] for k in vote_ranking(mine, self._map_ranking_descriptors(), count)]

    def _map_ranking_descriptors(self) -> list[np.ndarray]:
        """Every map panorama's ranking descriptors, taken from its features once per call of ``localize``
        (not again for each query)."""
        if self._ranked is None:
            self._ranked = []
            for info in self.lmap.infos.values():
                self._mask(info)
                self._ranked.append(rank_descriptors(self.map_store.get(info), RANK_FEATURES))
        return self._ranked

    def _mask(self, info: ImageInfo) -> None:
        if info.name not in self.masks and (mask := self.lmap.mask(info)) is not None:
            self.masks[info.name] = mask

    def gravity(self, query: ImageInfo, other: ImageInfo) -> tuple | None:
        """Both panoramas' gravity from their features (as the map's pairs were verified), or None (no features)."""
        if self.map_store is None:
            return None
        return self.query_store.get(query).gravity, self.map_store.get(other).gravity

    def match(self, query: ImageInfo, other: ImageInfo) -> tuple[Matches, int]:
        """(matches query -> map panorama in full-resolution pixels, the matching width)."""
        self._mask(query)
        self._mask(other)
        if self.map_store is not None:
            fq, fm = self.query_store.get(query), self.map_store.get(other)
            matches = self.matcher.match_features(fq, fm).rescaled(query.width / fq.size[0], other.width / fm.size[0])
            return matches, fq.size[0]
        rgb_q, rgb_m = self.query_cache.get(query), self.map_cache.get(other)
        return match_pair(self.matcher, rgb_q, rgb_m, query, other, self.masks), rgb_q.shape[1]


def _covariance(pose: tuple[np.ndarray, np.ndarray], rays: np.ndarray, points: np.ndarray,
                clusters: np.ndarray) -> np.ndarray:
    """6x6 covariance of (rotation vector, centre) from the angular residuals of the inliers: Gauss-Newton with
    a numeric Jacobian, cluster-robust (the sandwich estimator with the residuals of each map panorama's
    correspondences as one unit, since they share that panorama's errors: its pose and its points), widened by
    :func:`small_sample_factor`, plus the ordinary least-squares covariance (independent residuals): the
    sandwich of G units spans at most G - 1 of the 6 directions (the scores sum to about zero at the fit), so
    with few map panoramas the ordinary one is what the other directions have (with many it adds about 1 %)."""
    R0, t0 = pose
    c0 = camera_center(R0, t0)

    def residuals(x: np.ndarray) -> np.ndarray:
        R = rotation_from_axis_angle(x[:3]) @ R0
        d = sphere.unit((points - (c0 + x[3:])) @ R.T)
        return np.cross(d, rays)  # (N, 3): the sine of the angle about each axis

    h = 1e-6
    J = np.stack([(residuals(h * e) - residuals(-h * e)).ravel() / (2 * h) for e in np.eye(6)], axis=1)
    r = residuals(np.zeros(6)).ravel()
    bread = np.linalg.pinv(J.T @ J)
    meat = np.zeros((6, 6))
    rows = np.repeat(np.asarray(clusters), 3)
    for cluster in np.unique(clusters):
        score = J[rows == cluster].T @ r[rows == cluster]
        meat += np.outer(score, score)
    groups = len(np.unique(clusters))
    ordinary = bread * float(r @ r) / max(2 * len(points) - 6, 1)  # two degrees of freedom a ray
    return bread @ meat @ bread * (groups / max(groups - 1, 1)) * small_sample_factor(groups) + ordinary


def small_sample_factor(units: int, level: float = 0.9545) -> float:
    """Variance factor ``(t / z)^2`` that makes a two-sigma interval from ``units`` independent units keep its
    ``level`` (the normal two-sigma level): Student's t quantile with ``units - 1`` degrees of freedom over the
    normal one (about 1 for many units; 1.35 for 10, 5.1 for 3, 49 for 2)."""
    from scipy.stats import norm, t

    q = 0.5 + level / 2
    return float((t.ppf(q, max(units - 1, 1)) / norm.ppf(q)) ** 2)


def rms_radius(covariance: np.ndarray) -> float:
    """The root-mean-square length of an error with this covariance: the square root of its trace."""
    return float(np.sqrt(max(float(np.trace(covariance)), 0.0)))


def _map_covariance(lmap: Map, names: list[str], weights: np.ndarray, pose: tuple[np.ndarray, np.ndarray]
                    ) -> np.ndarray:
    """6x6 covariance of (rotation vector, centre) of the query, as :func:`_covariance`'s, that it inherits from
    the map: the pose errors of the map panoramas it was localised through (their share of the inliers as
    weights), each carried to the query as a rigid error of the map around that panorama (its turn ``rho``
    turns the query by ``-R rho`` and moves its centre by ``rho x (c - c_map)``)."""
    R, t = pose
    centre = camera_center(R, t)
    total = np.zeros((6, 6))
    for name, weight in zip(names, weights):
        covariance = lmap.pose_covariances.get(name)
        if covariance is None or weight <= 0:
            continue
        image = lmap.model.find_image_with_name(name)
        lever = centre - np.asarray(image.projection_center())
        J = np.zeros((6, 6))
        J[:3, :3] = -R
        J[3:, :3] = -skew(lever)
        J[3:, 3:] = np.eye(3)
        total += weight * J @ covariance @ J.T
    return total


def _consistency_covariance(found: tuple[np.ndarray, np.ndarray], pairs: list[tuple[np.ndarray, np.ndarray,
                            np.ndarray, np.ndarray]], weights: np.ndarray) -> np.ndarray:
    """6x6 covariance of (rotation vector, centre), as :func:`_covariance`'s, from how far the 2D-3D pose lies
    from what each verified pair says on its own: the pair's rotation carried through its map panorama's pose,
    and the line from that panorama's centre along the pair's baseline direction (the query's centre must lie
    on it; the distance to it is the residual, the along-line part is unknown to a pair). The weighted second
    moment of these residuals (``weights``: the pairs' shares of the inliers), not divided by their number: what
    they disagree by is the map's own error near the query (its poses, and its points there, off together) and
    the pairs' noise, which the inliers' residuals and the map's bundle-adjustment covariance do not see.
    ``pairs``: per verified pair (map R, map t, pair rotation, pair translation), the pair as map_from_query."""
    R, t = found
    centre = camera_center(R, t)
    total = np.zeros((6, 6))
    for (R_map, t_map, R_pair, t_pair), weight in zip(pairs, weights):
        predicted = R_pair.T @ R_map  # the query's rotation by this pair
        turn = Rotation.from_matrix(predicted @ R.T).as_rotvec()
        offset = centre - camera_center(R_map, t_map)
        off_line = np.zeros(3)  # a pure rotation says nothing of the centre
        if np.linalg.norm(t_pair) > 1e-12:
            direction = sphere.unit(R_map.T @ np.asarray(t_pair, np.float64))  # map centre to query centre
            off_line = offset - (offset @ direction) * direction
        residual = np.r_[turn, off_line]
        total += weight * np.outer(residual, residual)
    return total


def _failed(name: str, reason: str, **extra) -> dict:
    return {"name": name, "ok": False, "reason": reason, "cam_from_world": None, "centre": None,
            "sigma_position": None, "sigma_rotation_deg": None, **extra}


def verified_pairs(matching: _Matching, query: ImageInfo, options: LocalizeOptions
                   ) -> tuple[list[tuple[int, str, object, Matches]], int, int]:
    """The query's verified pairs with its candidate map panoramas ``(inliers, name, pose, inlier matches)``,
    the number of candidates tried and the matching width. Matching runs here, one candidate after another; the
    verifications (most of the time: their RANSACs, which release the GIL) run on ``workers`` threads beside it.
    A verdict depends only on its pair, so the result does not depend on the number of threads. (Stopping at the
    first ``top_k`` verified candidates instead was measured on the 30-panorama tour: 4.9 mm median error and 4
    of 5 errors within two sigma, against 3.4 mm and 5 of 5 with all 20.)"""
    names = matching.candidates(query, options.candidates)
    mapping = matching.options  # the map's own matching and verification settings
    jobs, width = [], query.width
    with ThreadPoolExecutor(max(options.workers, 1)) as pool:
        for name in names:
            matches, width = matching.match(query, matching.lmap.infos[name])  # the query's width, each time
            jobs.append((name, matches, pool.submit(verify_pair, matching.matcher, matches,
                                                     mapping.max_error_px * 360.0 / width, mapping.min_inliers,
                                                     gravity=matching.gravity(query, matching.lmap.infos[name]))))
        verified = []
        for name, matches, job in jobs:
            pose, verdict = job.result()
            if verdict.accepted:
                verified.append((pose.num_inliers, name, pose, matches.select(pose.inliers)))
    return verified, len(names), width


def localize_one(lmap: Map, matching: _Matching, query: ImageInfo, options: LocalizeOptions) -> dict:
    """One query's record (see :func:`localize`)."""
    start = time.perf_counter()
    poses = {name: (image.cam_from_world().rotation.matrix(), np.asarray(image.cam_from_world().translation))
             for name, image in ((im.name, im) for im in lmap.model.images.values() if im.has_pose)}
    verified, tried, matching_width = verified_pairs(matching, query, options)
    seconds_matching = time.perf_counter() - start
    extra = {"matched_with": [], "correspondences": 0, "inliers": 0, "candidates_tried": tried}
    if not verified:
        return _failed(query.name, f"no map panorama verified a pair with it (of {tried} tried)", **extra,
                       seconds=round(time.perf_counter() - start, 3))
    verified.sort(key=lambda v: -v[0])
    verified = verified[: options.top_k]
    extra["matched_with"] = [name for _, name, _, _ in verified]
    pixels, point_ids, sources, unexplained = [], [], [], []
    for k, (_, name, _, inliers) in enumerate(verified):
        _, ids, tree = lmap.observations[name]
        near = np.zeros(len(inliers.points_b), bool)
        if len(ids):
            distance, nearest = tree.query(inliers.points_b, distance_upper_bound=options.snap_px)
            near = np.isfinite(distance)
        unexplained.append((name, inliers.points_a[~near], inliers.points_b[~near]))  # new points for --add
        if not near.any():
            continue
        pixels.append(inliers.points_a[near])
        point_ids.append(ids[nearest[near]])
        sources.append(np.full(int(near.sum()), k))
    pixels = np.concatenate(pixels) if pixels else np.zeros((0, 2))
    point_ids = np.concatenate(point_ids) if point_ids else np.zeros(0, np.int64)
    sources = np.concatenate(sources) if sources else np.zeros(0, np.int64)
    # one correspondence per (query pixel, 3D point)
    _, unique = np.unique(np.c_[np.round(pixels, 1), point_ids], axis=0, return_index=True)
    keep = np.sort(unique)
    pixels, point_ids, sources = pixels[keep], point_ids[keep], sources[keep]
    extra["correspondences"] = len(pixels)
    if len(pixels) < 8:
        return _failed(query.name, f"{len(pixels)} 2D-3D correspondences through {len(verified)} verified pairs",
                       **extra, seconds=round(time.perf_counter() - start, 3))
    points = np.array([lmap.model.points3D[int(i)].xyz for i in point_ids])
    camera = pycolmap.Camera.create_from_model_id(0, pycolmap.CameraModelId.EQUIRECTANGULAR, 0, query.width,
                                                  query.height)
    # each pair's pose is map_from_query: the query's rotation is its transpose times the map image's
    rotations = [pose.rotation.T @ poses[name][0] for _, name, pose, _ in verified]
    threshold_px = options.max_error_px or lmap.options.max_error_px * query.width / matching_width
    resection = ResectionOptions(min_inliers=options.min_inliers, max_error_px=threshold_px)
    found = pose_from_points(0, pixels, points, camera, rotations, None, resection)
    if found is None:
        return _failed(query.name, f"no pose fits {options.min_inliers} of the {len(pixels)} 2D-3D correspondences",
                       **extra, seconds=round(time.perf_counter() - start, 3))
    edges = [Edge(0, 1, pose.rotation, pose.translation, np.zeros((0, 2), np.uint32)) for _, _, pose, _ in verified]
    if not any(agrees(edge, {0: found, 1: poses[name]}, options.max_agree_deg)
               for edge, (_, name, _, _) in zip(edges, verified)):
        return _failed(query.name, "the 2D-3D pose contradicts every verified pair (an ambiguous place)", **extra,
                       seconds=round(time.perf_counter() - start, 3))
    seconds_pose = time.perf_counter() - start - seconds_matching
    rays = sphere.pixel_to_bearing(pixels, query.width, query.height)
    max_error_deg = resection.max_error_px * 360.0 / query.width
    inliers = np.degrees(sphere.angle_between(points @ found[0].T + found[1], rays)) < max_error_deg
    measured = _covariance(found, rays[inliers], points[inliers], sources[inliers])
    shares = np.bincount(sources[inliers], minlength=len(verified)) / max(int(inliers.sum()), 1)
    inherited = _map_covariance(lmap, [name for _, name, _, _ in verified], shares, found)
    consistency = _consistency_covariance(found, [(*poses[name], pose.rotation, pose.translation)
                                                  for _, name, pose, _ in verified], shares)
    covariance = measured + inherited + consistency
    R, t = found
    quaternion = pycolmap.Rotation3d(R).quat  # x, y, z, w
    _, first = np.unique(point_ids[inliers], return_index=True)  # one observation per 3D point
    registration = {"name": query.name, "path": query.path, "size": (query.width, query.height), "pose": found,
                    "pixels": pixels[inliers][first], "point_ids": point_ids[inliers][first],
                    "new_matches": unexplained, "max_error_deg": max_error_deg}
    return {"name": query.name, "ok": True, "reason": "ok",
            "cam_from_world": {"quaternion_wxyz": [float(quaternion[3]), *map(float, quaternion[:3])],
                               "translation": [float(v) for v in t]},
            "centre": [float(v) for v in camera_center(R, t)],
            **extra, "inliers": int(inliers.sum()),
            "covariance_rotvec_centre": np.round(covariance, 12).tolist(),
            "sigma_position": rms_radius(covariance[3:, 3:]),
            "sigma_rotation_deg": float(np.degrees(rms_radius(covariance[:3, :3]))),
            "sigma_position_map": rms_radius(inherited[3:, 3:]),
            "sigma_position_consistency": rms_radius(consistency[3:, 3:]),
            "seconds": round(time.perf_counter() - start, 3), "seconds_matching": round(seconds_matching, 3),
            "seconds_stages": {"matching": round(seconds_matching, 3), "pose": round(seconds_pose, 3),
                               "uncertainty": round(time.perf_counter() - start - seconds_matching - seconds_pose, 3)},
            "_registration": registration}


def localize(map_dir: str | Path, queries: list[str | Path], images: str | Path | None = None,
             matcher: str | None = None, options: LocalizeOptions | None = None, progress: bool = True,
             add: bool = False) -> list[dict]:
    """Localise query panoramas (files and / or folders) against the model in ``map_dir`` (a ``reconstruct``
    output, or a COLMAP model folder with ``images``); one record per query (``ok``, ``reason``,
    ``cam_from_world`` in the map's frame, ``centre``, ``inliers``, ``matched_with``, ``sigma_position``,
    ``sigma_rotation_deg``, ``seconds``), also written to ``MAP/localize/{poses.txt,results.json}``. ``add``:
    also register the localised ones into a copy of the map, ``MAP/localize/sparse/0``
    (:mod:`edm_sfm.sfm.map_update`)."""
    options = options or LocalizeOptions()
    for flag, value in (("--top-k", options.top_k), ("--candidates", options.candidates)):
        if value < 1:
            raise InputError(f"{flag} {value}: must be at least 1")
    lmap = Map.load(map_dir, images)
    infos = scan_paths(queries)
    matching = _Matching(lmap, matcher)
    results = [localize_one(lmap, matching, info, options)
               for info in tqdm(infos, desc="localize", unit="query", disable=not progress)]
    out = lmap.folder / "localize"
    registrations = [r.pop("_registration") for r in results if "_registration" in r]
    if add:
        from .map_update import UpdateOptions, add_queries

        out.mkdir(parents=True, exist_ok=True)
        model_dir = lmap.folder / "sparse" / "0" if (lmap.folder / "sparse" / "0").is_dir() else lmap.folder
        added = add_queries(model_dir, registrations, out, UpdateOptions(snap_px=options.snap_px))
        logging.getLogger(__name__).info("added %d queries (%d observations of map points, %d new points) -> %s",
                                         added["added"], added["observations"], added["new_points"], added["model"])
    write_json(out / "results.json", results)
    with atomic_path(out / "poses.txt") as tmp:
        lines = [" ".join([r["name"], *(f"{v:.9g}" for v in r["cam_from_world"]["quaternion_wxyz"]),
                           *(f"{v:.9g}" for v in r["cam_from_world"]["translation"])]) for r in results if r["ok"]]
        tmp.write_text("".join(line + "\n" for line in lines))
    logging.getLogger(__name__).info("localised %d of %d queries -> %s", sum(r["ok"] for r in results), len(results),
                                     out)
    return results


__all__ = ["LocalizeOptions", "Map", "localize"]
