"""``edm-sfm reconstruct``: a folder of panoramas -> COLMAP database -> mapper -> model, PLY and report.

Stages: validate images; match the selected pairs (skipping pairs already in the database, so a
re-run resumes); verify each pair with the spherical two-view solver; quantise the inlier matches
into per-image keypoints (tracks across pairs); run a mapper; write the model, a coloured PLY and
``report.json``.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import time
from collections import Counter, OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..colmap import Config, ErpDatabase, KeypointQuantizer, PairGeometry, run_mapper, write_model, write_points_ply
from ..colmap.database import keep_only
from ..errors import InputError
from ..fileio import safe_name, write_json
from ..geometry.verify import failure_kind
from ..images import ImageInfo, load_mask, mask_lookup, nadir_mask, read_rgb, scan_folder
from ..masking import CameraFixedMask, detect_camera_fixed
from ..matching import load_matcher, retrieval, select_pairs
from ..matching.pairs import needs_scores
from ..matching.base import FeatureMatcher, Features, Matcher, Matches, verify_pair
from .metric_scale import parse_scale_from
from .resume import OutLock, check_out_dir, matching_settings, reconcile

log = logging.getLogger(__name__)

MAPPERS = ("gtsam", "colmap-incremental", "colmap-global")
DEFAULT_MAX_SIZE = 2048
POSE_GRAPH_LOSSES = ("huber", "gnc")  # of the gtsam mapper (edm_sfm.sfm.translations.pose_graph)


@dataclass
class ReconstructOptions:
    """Everything ``reconstruct`` can be told; the CLI flags map one to one."""

    # ALIKED + LightGlue and SIFT pooled (matching/union.py): the most panoramas placed right on the empty-home
    # tours, none wrong; ALIKED alone was the best on the held-out real tour's two-view figures (README)
    matcher: str = "aliked+sift"
    mapper: str = "gtsam"
    # matching width in pixels (None: full resolution). 2048, a Ricoh Theta tour's width, was the most accurate
    # measured; larger panoramas are matched at it so that memory stays bounded (three 8192x4096 panoramas:
    # SIFT 8.4 GB at full resolution, 0.7 GB at 2048; ALIKED at 2048 4.1 GB)
    max_size: int | None = DEFAULT_MAX_SIZE
    mask_dir: Path | None = None
    mask_nadir: float | None = None  # degrees of the bottom cap to ignore
    auto_mask: bool = True  # detect camera-fixed content (tripod, hand, logo) and ignore it (edm_sfm.masking)
    pairs: str = "exhaustive"
    window: int = 5
    top_k: int = 10  # --pairs retrieval: each panorama's most similar ones (edm_sfm.matching.retrieval)
    loops: int = 0  # --pairs sequential: each frame's most similar ones outside the window (loop closures)
    cell_size: float = 1.0  # keypoint quantisation cell, pixels of the original image
    max_error_px: float = 2.0  # two-view inlier threshold, pixels at the matching resolution
    min_inliers: int = 15
    scale_from: str | None = None  # gtsam mapper: "camera-height=1.6" or "distance=A,B,METRES"
    pose_graph_loss: str = "huber"  # gtsam mapper: "huber" or "gnc"
    matcher_options: dict = field(default_factory=dict)


class _ImageCache:
    """Recently used panoramas at matching resolution (pairs revisit the same images), at most ``capacity``
    of them and ``max_bytes`` in all (the last one read is always kept)."""

    def __init__(self, max_width: int | None, capacity: int = 32, max_bytes: int = 1 << 30):
        self.max_width, self.capacity, self.max_bytes = max_width, capacity, max_bytes
        self._items: OrderedDict[str, np.ndarray] = OrderedDict()

    def get(self, info: ImageInfo) -> np.ndarray:
        if info.name not in self._items:
            self._items[info.name] = read_rgb(info.path, self.max_width)
            while len(self._items) > 1 and (len(self._items) > self.capacity or
                                            sum(a.nbytes for a in self._items.values()) > self.max_bytes):
                self._items.popitem(last=False)
        self._items.move_to_end(info.name)
        return self._items[info.name]


_DETECTED: dict[tuple, CameraFixedMask] = {}  # the last image set's detection, shared by _masks and the report


def camera_fixed(infos: list[ImageInfo], options: ReconstructOptions) -> CameraFixedMask | None:
    """The capture's camera-fixed content (:func:`edm_sfm.masking.detect_camera_fixed`), or None with
    ``auto_mask`` off; detected once per set of image files."""
    if not options.auto_mask:
        return None
    key = tuple((str(info.path), info.path.stat().st_mtime_ns, info.path.stat().st_size) for info in infos)
    if key not in _DETECTED:
        _DETECTED.clear()
        _DETECTED[key] = detect_camera_fixed(infos)
    return _DETECTED[key]


def _masks(infos: list[ImageInfo], options: ReconstructOptions) -> dict[str, np.ndarray]:
    """Per-image bool masks (True = use) at full resolution: a mask folder, the nadir cap and the detected
    camera-fixed content, combined."""
    detected = camera_fixed(infos, options)
    masks = {}
    for info in infos:
        mask = load_mask(options.mask_dir, info) if options.mask_dir else None
        if options.mask_nadir:
            nadir = nadir_mask(info.width, info.height, options.mask_nadir)
            mask = nadir if mask is None else mask & nadir
        fixed = detected.keep(info.width, info.height) if detected is not None else None
        if fixed is not None:
            mask = fixed if mask is None else mask & fixed
        if mask is not None:
            masks[info.name] = mask
    return masks


def _write_camera_fixed(out: Path, infos: list[ImageInfo], detected: CameraFixedMask | None) -> dict:
    """``OUT/masks/camera_fixed.png`` (COLMAP style at the first image's size: 255 = use, 0 = camera-fixed),
    removed when nothing is masked; returns the report's ``mask`` entry."""
    path = out / "masks" / "camera_fixed.png"
    keep = detected.keep(infos[0].width, infos[0].height) if detected is not None else None
    if keep is None:
        path.unlink(missing_ok=True)
    else:
        path.parent.mkdir(exist_ok=True)
        if not cv2.imwrite(str(path), keep.astype(np.uint8) * 255):
            raise InputError(f"{path}: cannot write the camera-fixed mask")
    entry = detected.report() if detected is not None else {"camera_fixed": False, "reason": "off (--no-auto-mask)"}
    log.info("camera-fixed content: %s (%.2f %% of the sphere)", entry["reason"],
             100 * entry.get("sphere_fraction", 0.0))
    return {**entry, "file": str(path.relative_to(out)) if keep is not None else None}


def _mask_matches(matches: Matches, info_a: ImageInfo, info_b: ImageInfo, masks: dict[str, np.ndarray]) -> Matches:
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
    return _mask_matches(matches, info_a, info_b, masks)


class FeatureStore:
    """Features of each panorama computed once, kept on disk beside the database, and masked when used.

    ``OUT/features/<feature_key>-w<matching width>/<image>.npz`` holds the unmasked features and the image file's
    size and modification time: a re-run (or a run with other pairs) reads them back instead of extracting again,
    unless the image changed; a changed mask or matching width never reuses stale work. Masked keypoints are
    dropped before matching, so they take no match.
    """

    def __init__(self, matcher: FeatureMatcher, folder: Path, cache: _ImageCache, masks: dict[str, np.ndarray]):
        self.matcher, self.cache, self.masks = matcher, cache, masks
        key = f"{matcher.feature_key}-w{cache.max_width or 'full'}"
        self.folder = folder / safe_name(key)
        self._items: dict[str, Features] = {}
        self.extracted = 0  # this run's extractions (the rest came from disk)

    @staticmethod
    def _source(info: ImageInfo) -> str:
        stat = info.path.stat()
        return f"{stat.st_size}:{stat.st_mtime_ns}"

    def _unmasked(self, info: ImageInfo) -> Features:
        path, source = self.folder / f"{info.name}.npz", self._source(info)
        if path.is_file():
            features = Features.load(path)
            if features.source == source:
                return features
        features = self.matcher.features(self.cache.get(info))
        features.source = source
        features.save(path)
        self.extracted += 1
        return features

    def get(self, info: ImageInfo) -> Features:
        """The features of one panorama without those on masked pixels."""
        if info.name not in self._items:
            features = self._unmasked(info)
            if info.name in self.masks:
                scale = info.width / features.size[0]
                features = features.select(mask_lookup(self.masks[info.name], features.points * scale))
            self._items[info.name] = features
        return self._items[info.name]

    def match(self, info_a: ImageInfo, info_b: ImageInfo) -> Matches:
        """Matches of a pair in full-resolution pixels (masked features in, so masked matches are none)."""
        features_a, features_b = self.get(info_a), self.get(info_b)
        matches = self.matcher.match_features(features_a, features_b)
        return matches.rescaled(info_a.width / features_a.size[0], info_b.width / features_b.size[0])


def _verify_and_store(
    db: ErpDatabase, quantizer: KeypointQuantizer, ids: tuple[int, int], matches: Matches,
    options: ReconstructOptions, matching_width: int, matcher: object,
) -> str:
    """Two-view verification (:func:`~edm_sfm.matching.base.verify_pair`), quantisation of the inliers,
    and the database write of one pair. Returns the verdict's one-line reason (e.g. "failed: inliers cover ...")."""
    id_a, id_b = ids
    if len(matches) < options.min_inliers:  # cannot reach min_inliers: the same failure, without a RANSAC
        db.write_pair(id_a, id_b, np.zeros((0, 2), np.uint32), PairGeometry.from_pose("failed", None, None))
        return f"failed: {len(matches)} matches, fewer than {options.min_inliers}"
    max_error_deg = options.max_error_px * 360.0 / matching_width
    pose, verdict = verify_pair(matcher, matches, max_error_deg, options.min_inliers)
    status = verdict.status
    if status == "failed":
        index_matches = np.zeros((0, 2), np.uint32)
    else:
        inliers = matches.select(pose.inliers)
        index_matches = quantizer.add_pair(id_a, id_b, inliers.points_a, inliers.points_b, inliers.scores)
        db.set_keypoints(id_a, quantizer.keypoints(id_a))
        db.set_keypoints(id_b, quantizer.keypoints(id_b))
    geometry = PairGeometry.from_pose(status, pose.rotation, pose.translation, index_matches)
    db.write_pair(id_a, id_b, index_matches, geometry)
    return verdict.reason


def _database_pair_statistics(db: ErpDatabase) -> dict:
    """Pairs in the database by outcome, and the median inlier count of the verified ones."""
    outcome = {int(Config.CALIBRATED): "ok", int(Config.PANORAMIC): "pure_rotation"}
    counts = {"ok": 0, "pure_rotation": 0, "failed": 0}
    inliers = []
    for id1, id2 in db.pairs():
        geometry = db.read_two_view_geometry(id1, id2)
        status = outcome.get(int(geometry.config), "failed") if geometry is not None else "failed"
        counts[status] += 1
        if status != "failed":
            inliers.append(len(geometry.inlier_matches))
    return {**counts, "median_inliers": float(np.median(inliers)) if inliers else 0.0}


def pair_scores(infos: list[ImageInfo], store: FeatureStore | None, folder: Path, cache: _ImageCache,
                masks: dict[str, np.ndarray], progress: bool = True) -> np.ndarray:
    """(N, N) similarities of the panoramas (:func:`edm_sfm.matching.retrieval.similarity`) from the matcher's
    per-image features, or SIFT's for a matcher without them (EDM)."""
    if store is None:
        store = FeatureStore(load_matcher("sift"), folder, cache, masks)
    features = [store.get(info) for info in tqdm(infos, desc="features (retrieval)", unit="image",
                                                 disable=not progress)]
    return retrieval.similarity([retrieval.rank_descriptors(f) for f in features],
                                [retrieval.rank_descriptors(f, retrieval.VLAD_FEATURES) for f in features])


def match_into_database(
    infos: list[ImageInfo], database_path: Path, options: ReconstructOptions, progress: bool = True
) -> dict:
    """Fill the database with verified matches for the selected pairs; returns pair counts for the report:
    ``selected``, ``matched`` (this run; the rest were already in the database), over the whole
    database, ``ok``, ``pure_rotation``, ``failed`` and ``median_inliers``, and ``failure_reasons``: this run's
    rejected pairs by reason (e.g. ``{"N inliers not above chance": 3}``)."""
    matcher = load_matcher(options.matcher, **options.matcher_options)
    masks = _masks(infos, options)
    cache = _ImageCache(options.max_size)
    folder = Path(database_path).parent / "features"
    store = FeatureStore(matcher, folder, cache, masks) if isinstance(matcher, FeatureMatcher) else None
    scores, started = None, time.perf_counter()
    if needs_scores(options.pairs, options.loops):
        scores = pair_scores(infos, store, folder, cache, masks, progress)
    retrieval_s = time.perf_counter() - started
    pairs = select_pairs(len(infos), options.pairs, options.window, options.top_k, options.loops, scores)
    with ErpDatabase(database_path) as db:
        ids = [db.add_image(info.name, info.width, info.height) for info in infos]
        quantizer = KeypointQuantizer.from_database(db, options.cell_size)
        done = set(db.pairs())
        todo = [(i, j) for i, j in pairs if tuple(sorted((ids[i], ids[j]))) not in done]
        if store is not None:
            needed = sorted({k for pair in todo for k in pair})
            for k in tqdm(needed, desc=f"features ({options.matcher})", unit="image", disable=not progress):
                store.get(infos[k])
        reasons: Counter = Counter()
        for i, j in tqdm(todo, desc=f"matching ({options.matcher})", unit="pair", disable=not progress):
            if store is not None:
                matches = store.match(infos[i], infos[j])
                width = store.get(infos[i]).size[0]
            else:
                rgb_a, rgb_b = cache.get(infos[i]), cache.get(infos[j])
                matches = match_pair(matcher, rgb_a, rgb_b, infos[i], infos[j], masks)
                width = rgb_a.shape[1]
            reason = _verify_and_store(db, quantizer, (ids[i], ids[j]), matches, options, width, matcher)
            if reason.startswith("failed"):
                reasons[failure_kind(reason)] += 1
        counts = {"selected": len(pairs), "matched": len(todo), **_database_pair_statistics(db),
                  "failure_reasons": dict(reasons.most_common())}
        if scores is not None:
            counts["retrieval_seconds"] = round(retrieval_s, 3)  # features of every panorama and the ranking
        if store is not None:
            counts["features_extracted"] = store.extracted
        return counts


def _run_mapper(out: Path, images: Path, options: ReconstructOptions, progress: bool):
    """The chosen mapper on ``out/database.db``: (reconstruction or None, the mapper's own statistics)."""
    if options.mapper == "gtsam":
        from .gtsam_mapper import GtsamMapperOptions, run_gtsam_mapper  # gtsam loads only when it is used

        gtsam_options = GtsamMapperOptions(scale_from=options.scale_from, pose_graph_loss=options.pose_graph_loss)
        return run_gtsam_mapper(out / "database.db", images, gtsam_options, progress)
    with tempfile.TemporaryDirectory(prefix=".mapper-", dir=out) as scratch:  # COLMAP's numbered models
        return run_mapper(out / "database.db", images, scratch, mapper=options.mapper.removeprefix("colmap-")), {}


def _remove_model(out: Path) -> None:
    """Delete the model files ``reconstruct`` writes (``sparse/``, ``points.ply``)."""
    if (out / "sparse").is_dir():
        shutil.rmtree(out / "sparse")
    (out / "points.ply").unlink(missing_ok=True)


def check_options(options: ReconstructOptions) -> None:
    """InputError for an option that cannot work, before any work starts."""
    if options.mapper not in MAPPERS:
        raise InputError(f"unknown mapper {options.mapper!r} (choose from: {', '.join(MAPPERS)})")
    if options.max_size is not None and options.max_size < 64:
        raise InputError(f"--max-size {options.max_size}: must be at least 64 pixels")
    if options.pose_graph_loss not in POSE_GRAPH_LOSSES:
        raise InputError(f"pose graph loss {options.pose_graph_loss!r}: choose from {', '.join(POSE_GRAPH_LOSSES)}")
    for flag, value in (("--cell-size", options.cell_size), ("--max-error", options.max_error_px)):
        if not value > 0:
            raise InputError(f"{flag} {value}: must be above 0 pixels")
    if options.window < 1:
        raise InputError(f"--window {options.window}: must be at least 1")
    if options.top_k < 1:
        raise InputError(f"--top-k {options.top_k}: must be at least 1")
    if options.loops < 0:
        raise InputError(f"--loops {options.loops}: must be at least 0")
    if options.mask_dir is not None:
        mask_dir = Path(options.mask_dir)
        if not mask_dir.is_dir():
            raise InputError(f"--masks {mask_dir}: no such folder")
        if not any(mask_dir.glob("*.png")):
            raise InputError(f"--masks {mask_dir}: holds no <image name>.png mask")
    weights = options.matcher_options.get("weights")
    if weights is not None and not Path(weights).is_file():
        raise InputError(f"--weights {weights}: no such file")
    if options.scale_from is not None:
        parse_scale_from(options.scale_from)  # bad text fails before any matching


def reconstruct(images: str | Path, out: str | Path, options: ReconstructOptions | None = None, progress: bool = True,
                overwrite: bool = False) -> dict:
    """Reconstruct a folder of ERP panoramas into ``out``; returns (and writes) the report. A re-run resumes
    (:mod:`edm_sfm.sfm.resume`); ``overwrite``: match again where ``out`` was matched with other settings."""
    options = options or ReconstructOptions()
    check_options(options)
    images, out = Path(images), Path(out)
    check_out_dir(out)
    timings: dict[str, float] = {}

    start = time.perf_counter()
    infos = scan_folder(images)
    if len(infos) < 2:
        raise InputError(f"{images}: one panorama ({infos[0].name}); a reconstruction needs at least two")
    if options.scale_from is not None:
        missing = [n for n in parse_scale_from(options.scale_from).names or () if n not in {i.name for i in infos}]
        if missing:
            raise InputError(f"--scale-from {options.scale_from}: no panorama {missing[0]} in {images}")
    timings["load_images"] = time.perf_counter() - start
    out.mkdir(parents=True, exist_ok=True)
    with OutLock(out):
        return _reconstruct(infos, images, out, options, progress, overwrite, timings)


def _reconstruct(infos: list[ImageInfo], images: Path, out: Path, options: ReconstructOptions, progress: bool,
                 overwrite: bool, timings: dict[str, float]) -> dict:
    if reconcile(out, matching_settings(options), overwrite):
        log.info("--overwrite: removed the earlier matches and dense outputs of %s", out)
    if (out / "database.db").is_file():
        dropped = keep_only(out / "database.db", {info.name for info in infos})
        if dropped:
            log.info("removed %d panoramas no longer in %s from the database: %s", len(dropped), images,
                     ", ".join(dropped))

    start = time.perf_counter()
    mask_report = _write_camera_fixed(out, infos, camera_fixed(infos, options))
    timings["mask_detection"] = time.perf_counter() - start

    start = time.perf_counter()
    pair_counts = match_into_database(infos, out / "database.db", options, progress)
    timings["matching"] = time.perf_counter() - start

    start = time.perf_counter()
    reconstruction, mapper_stats = _run_mapper(out, images, options, progress)
    timings["mapping"] = time.perf_counter() - start

    start = time.perf_counter()
    registered: list[str] = []
    points = 0
    if reconstruction is not None:
        write_model(reconstruction, out)
        write_points_ply(reconstruction, out / "points.ply")
        registered = sorted(image.name for image in reconstruction.images.values() if image.has_pose)
        points = reconstruction.num_points3D()
    timings["writing"] = time.perf_counter() - start

    report = {
        "images": len(infos),
        "images_dir": str(images.resolve()),
        "registered": len(registered),
        "registered_images": registered,
        "points3D": points,
        "pairs": pair_counts,
        "mask": mask_report,
        "timings_s": {k: round(v, 3) for k, v in timings.items()},
        "mapper": mapper_stats,
        "options": asdict(options),
    }
    if reconstruction is None:
        report["no_model_reason"] = mapper_stats.get("reason") or f"{options.mapper} built no model"
        _remove_model(out)  # an earlier run's model must not look like this run's
    write_json(out / "report.json", report)
    _write_html_report(out)
    if reconstruction is None:
        log.warning("no model (%s): see %s for the verified pairs", report["no_model_reason"], out / "database.db")
    return report


def _write_html_report(out: Path) -> None:
    """``OUT/report.html`` (:mod:`edm_sfm.viewer.report`); a failure only warns, the reconstruction stands."""
    try:
        from ..viewer.report import write_report

        write_report(out)
    except Exception as error:  # the report is a convenience, never a reason to fail the run
        log.warning("could not write %s: %s", out / "report.html", error)

