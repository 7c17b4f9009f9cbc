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
from collections.abc import Iterator
from contextlib import AbstractContextManager, nullcontext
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
from ..matching.base import FeatureMatcher, Features, Matcher, Matches
from . import weak_pairs
from .left_out import left_out
from .metric_scale import parse_scale_from
from .pair_work import PairResult, extract_features, gravity_vector, match_features, match_pair, verify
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
    # matching on a Dask cluster (edm_sfm.sfm.distributed): a scheduler's address, or a local one of this many
    # single-threaded worker processes; neither: in this process
    dask: str | None = None
    workers: int | None = None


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
    def source(info: ImageInfo) -> str:
        """The image file's size and modification time: what its cached features must have been made from."""
        stat = info.path.stat()
        return f"{stat.st_size}:{stat.st_mtime_ns}"

    def _cached(self, info: ImageInfo) -> Features | None:
        """The unmasked features on disk, if they are of the image file as it is now."""
        path = self.folder / f"{info.name}.npz"
        if path.is_file():
            features = Features.load(path)
            if features.source == self.source(info):
                return features
        return None

    def _masked(self, info: ImageInfo, features: Features) -> Features:
        if info.name not in self.masks:
            return features
        scale = info.width / features.size[0]
        return features.select(mask_lookup(self.masks[info.name], features.points * scale))

    def add(self, info: ImageInfo, features: Features, source: str | None = None) -> None:
        """Take the freshly extracted unmasked features of a panorama (here, or on a cluster's worker): written to
        disk, tagged with ``source`` (default: the image file's size and time now), and masked for use."""
        features.source = self.source(info) if source is None else source
        features.save(self.folder / f"{info.name}.npz")
        self.extracted += 1
        self._items[info.name] = self._masked(info, features)

    def pending(self, infos: list[ImageInfo]) -> list[ImageInfo]:
        """Of ``infos``, those whose features are neither in memory nor on disk (those on disk are read in; a
        cache written before features carried the panorama's gravity gets it added)."""
        todo = []
        for info in infos:
            if info.name not in self._items:
                features = self._cached(info)
                if features is None:
                    todo.append(info)
                    continue
                if features.gravity is None:
                    features.gravity = gravity_vector(self.cache.get(info))
                    features.save(self.folder / f"{info.name}.npz")
                self._items[info.name] = self._masked(info, features)
        return todo

    def get(self, info: ImageInfo) -> Features:
        """The features of one panorama without those on masked pixels."""
        if self.pending([info]):
            source = self.source(info)
            self.add(info, extract_features(self.matcher, self.cache.get(info)), source)
        return self._items[info.name]

    def match(self, info_a: ImageInfo, info_b: ImageInfo) -> Matches:
        """Matches of a pair in full-resolution pixels (masked features in, so masked matches are none)."""
        return match_features(self.matcher, self.get(info_a), self.get(info_b), info_a.width, info_b.width)


def _store(db: ErpDatabase, quantizer: KeypointQuantizer, ids: tuple[int, int], names: tuple[str, str],
           result: PairResult) -> str:
    """The database write of one verified pair (:func:`~edm_sfm.sfm.pair_work.verify`): its inliers quantised
    into keypoints (tracks across pairs: the order of the writes decides the keypoint indices), its matches and
    two-view geometry; a failed pair's matches beside the database. Returns the verdict's one-line reason (e.g.
    "failed: inliers cover ...")."""
    id_a, id_b = ids
    index_matches = np.zeros((0, 2), np.uint32)
    if result.matches is not None:  # a failed pair's matches, before its record (see edm_sfm.sfm.weak_pairs)
        matches, gravity = result.matches, result.gravity or (None, None)
        weak_pairs.save(weak_pairs.folder_of(db.path), weak_pairs.WeakPair(
            id_a, id_b, *names, matches.points_a, matches.points_b, matches.scores, *gravity, result.max_error_deg))
    if result.inliers is not None:
        inliers = result.inliers
        index_matches = quantizer.add_pair(id_a, id_b, inliers.points_a, inliers.points_b, inliers.scores)
        db.set_keypoints(id_a, quantizer.keypoints(id_a))
        db.set_keypoints(id_b, quantizer.keypoints(id_b))
    geometry = PairGeometry.from_pose(result.status, result.rotation, result.translation, index_matches)
    db.write_pair(id_a, id_b, index_matches, geometry)
    return result.reason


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


def _serial_results(todo: list[tuple[int, int]], infos: list[ImageInfo], matcher: Matcher,
                    store: FeatureStore | None, cache: _ImageCache, masks: dict[str, np.ndarray],
                    options: ReconstructOptions) -> Iterator[tuple[tuple[int, int], PairResult]]:
    """Each pair of ``todo`` matched and verified in this process, in order."""
    for i, j in todo:
        gravity = None
        if store is not None:
            matches = store.match(infos[i], infos[j])
            width = store.get(infos[i]).size[0]
            gravity = (store.get(infos[i]).gravity, store.get(infos[j]).gravity)
        else:
            rgb_a, rgb_b = cache.get(infos[i]), cache.get(infos[j])
            matches = match_pair(matcher, rgb_a, rgb_b, infos[i], infos[j], masks)
            width = rgb_a.shape[1]
        yield (i, j), verify(matcher, matches, width, options.max_error_px, options.min_inliers, gravity)


def _cluster(options: ReconstructOptions) -> AbstractContextManager:
    """``with _cluster(options) as client:`` a Dask client of ``options.dask`` or ``options.workers``
    (:func:`edm_sfm.sfm.distributed.connect`), or None for matching in this process."""
    if options.dask is None and options.workers is None:
        return nullcontext(None)
    from .distributed import connect

    return connect(options.dask, options.workers)


def match_into_database(
    infos: list[ImageInfo], database_path: Path, options: ReconstructOptions, progress: bool = True,
    client: object | None = None,
) -> dict:
    """Fill the database with verified matches for the selected pairs; returns pair counts for the report:
    ``selected``, ``matched`` (this run; the rest were already in the database), over the whole
    database, ``ok``, ``pure_rotation``, ``failed`` and ``median_inliers``, ``failure_reasons``: this run's
    rejected pairs by reason (e.g. ``{"N inliers not above chance": 3}``), and ``joined``: the failed pairs that
    joined groups of panoramas no verified pair connected (:func:`~edm_sfm.sfm.group_join.join_groups`; they
    count as ``ok`` from then on).

    With ``options.dask`` or ``options.workers`` (or a Dask ``client``) the features and pairs are computed on a
    Dask cluster (:mod:`edm_sfm.sfm.distributed`); this process alone writes the database, in the same order as a
    serial run, so that the database is the same."""
    if client is None and (options.dask is not None or options.workers is not None):
        with _cluster(options) as client:
            return match_into_database(infos, database_path, options, progress, client)
    matcher = load_matcher(options.matcher, **options.matcher_options)
    masks = _masks(infos, options)
    cache = _ImageCache(options.max_size)
    folder = Path(database_path).parent / "features"
    store = FeatureStore(matcher, folder, cache, masks) if isinstance(matcher, FeatureMatcher) else None
    cluster = None
    if client is not None:
        from .distributed import ClusterMatching, MatcherSpec

        spec = MatcherSpec.of(options.matcher, options.matcher_options, options.max_error_px, options.min_inliers)
        cluster = ClusterMatching(client, spec, options.max_size, progress)
    scores, started = None, time.perf_counter()
    if needs_scores(options.pairs, options.loops):
        score_store = store or FeatureStore(load_matcher("sift"), folder, cache, masks)
        if cluster is not None:
            cluster.extract(score_store, infos, None if store is not None else MatcherSpec.of("sift", {}))
        scores = pair_scores(infos, score_store, folder, cache, masks, progress)
    retrieval_s = time.perf_counter() - started
    pairs = select_pairs(len(infos), options.pairs, options.window, options.top_k, options.loops, scores)
    with ErpDatabase(database_path) as db:
        ids = [db.add_image(info.name, info.width, info.height) for info in infos]
        quantizer = KeypointQuantizer.from_database(db, options.cell_size)
        done = set(db.pairs())
        todo = [(i, j) for i, j in pairs if tuple(sorted((ids[i], ids[j]))) not in done]
        if store is not None:
            needed = [infos[k] for k in sorted({k for pair in todo for k in pair})]
            if cluster is not None:
                cluster.extract(store, needed)
            for info in tqdm(needed, desc=f"features ({options.matcher})", unit="image",
                             disable=not progress or cluster is not None):
                store.get(info)
        if cluster is not None:
            results = cluster.pairs(todo, infos, store, masks)
        else:
            results = _serial_results(todo, infos, matcher, store, cache, masks, options)
        reasons: Counter = Counter()
        desc = f"matching ({options.matcher}{', dask' if cluster is not None else ''})"
        for (i, j), result in tqdm(results, desc=desc, unit="pair", total=len(todo), disable=not progress):
            reason = _store(db, quantizer, (ids[i], ids[j]), (infos[i].name, infos[j].name), result)
            if reason.startswith("failed"):
                reasons[failure_kind(reason)] += 1
        counts = {"selected": len(pairs), "matched": len(todo), **_database_pair_statistics(db),
                  "failure_reasons": dict(reasons.most_common())}
        if scores is not None:
            counts["retrieval_seconds"] = round(retrieval_s, 3)  # features of every panorama and the ranking
        if store is not None:
            counts["features_extracted"] = store.extracted
    from .group_join import JoinOptions, join_groups  # gtsam (its group frames) loads only when it is used

    counts["joined"] = join_groups(database_path, options.cell_size, JoinOptions(min_inliers=options.min_inliers),
                                   progress)
    if counts["joined"]["pairs_joined"]:
        log.info("%d failed pairs that agree joined %d groups of panoramas into %d", counts["joined"]["pairs_joined"],
                 counts["joined"]["groups_before"], counts["joined"]["groups_after"])
        with ErpDatabase(database_path) as db:
            counts.update(_database_pair_statistics(db))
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
    if options.dask is not None and options.workers is not None:
        raise InputError("--dask and --workers: give one (a running cluster's scheduler, or a local cluster's size)")
    if options.workers is not None and options.workers < 1:
        raise InputError(f"--workers {options.workers}: must be at least 1")
    if options.dask is not None or options.workers is not None:
        from .distributed import require_dask

        require_dask()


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

    with _cluster(options) as client:  # connected (or started) first: an unreachable scheduler fails at once
        start = time.perf_counter()
        mask_report = _write_camera_fixed(out, infos, camera_fixed(infos, options))
        timings["mask_detection"] = time.perf_counter() - start

        start = time.perf_counter()
        pair_counts = match_into_database(infos, out / "database.db", options, progress, client)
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
        "left_out": left_out(out / "database.db", registered) if len(registered) < len(infos) else {},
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

