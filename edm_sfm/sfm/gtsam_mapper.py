"""``--mapper gtsam``: a global mapper on bearings for 360° panoramas, from a COLMAP database.

Stages (timed in the returned stats): view graph (min support, rotation-cycle pruning, largest component) ->
rotation averaging (Shonan + robust refinement) -> translation directions (MFAS, TranslationRecovery) -> tracks
(union-find) -> baseline lengths from the tracks and a robust Pose3 pose graph on them (images the lengths do
not reach wait for resection; with no lengths at all, the best pair alone seeds the model) -> ray triangulation ->
bundle adjustment on bearings alternating with re-triangulation, track completion and outlier removal ->
resection of the images left out (against the 3D points, or where their pairs' baselines cross when they share
no tracks; then the tracks and bundle adjustment again) -> gauge and metric scale ->
a ``pycolmap.Reconstruction`` (EQUIRECTANGULAR cameras, trivial rigs and frames, points with tracks and colours).

Gauge and metric scale: :mod:`edm_sfm.sfm.metric_scale`; the model: :mod:`edm_sfm.sfm.model_output`.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pycolmap

from edm_sfm.colmap.database import ErpDatabase
from edm_sfm.errors import InputError
from edm_sfm.geometry.poses import pose_from_center
from edm_sfm.geometry.similarity import world_rotation_offset
from edm_sfm.sfm import baseline_lengths
from edm_sfm.sfm import rotations as rot
from edm_sfm.sfm import translations as trans
from edm_sfm.sfm.bundle import (HEAVY_TAIL_FRACTION, BundleOptions, bundle_adjust, heavy_tail_fraction,
                                residual_sigmas, select_tracks)
from edm_sfm.sfm.metric_scale import apply_gauge, parse_scale_from, scale_factor
from edm_sfm.sfm.model_output import build_reconstruction, mean_angular_error_deg
from edm_sfm.sfm.resection import ResectionOptions, resect_missing
from edm_sfm.sfm.tracks import Poses, Tracks, build_tracks, filter_tracks, triangulate
from edm_sfm.sfm.view_graph import (ViewGraph, keep_nodes, largest_component, load_view_graph, prune_by_cycles,
                                    solvable_component)

log = logging.getLogger(__name__)


@dataclass
class GtsamMapperOptions:
    min_inliers: int = 15  # minimum support of a pair
    cycle_max_error_deg: float = 3.0  # loop-rotation tolerance of a triangle
    rotation_max_residual_deg: float = 5.0  # edges further from the averaged rotations are dropped
    mfas: bool = True
    pose_graph: bool = True  # robust Pose3 pose graph with track-derived edge lengths ...
    pose_graph_loss: str = "huber"  # ... with a Huber loss, or "gnc" (truncated least squares, GncLMOptimizer)
    init_max_error_deg: float = 3.0  # observation gate before the first bundle adjustment
    max_error_px: float = 4.0  # final observation gate, ERP pixels at the equator
    min_tri_angle_deg: float = 1.0
    ba_rounds: int = 2  # rounds of BA + re-triangulation / filtering, then a final BA
    ba_tracks_per_image: int = 300  # tracks per image in the BA rounds (the longest); the rest are re-triangulated
    ba_final_tracks_per_image: int = 5000  # ... and at least this many in the final BA ...
    ba_final_track_budget: int = 0  # ... or more, while all images together stay within this many (0: off)
    # the first BA round, and the others where its residuals are heavy-tailed (bundle.heavy_tail_fraction), as with
    # SIFT's and EDM's matches on rendered tours: Cauchy at 1 px (sigma nan = one ERP pixel at the equator), chosen
    # on validation tours; where they look like Gaussian noise (bench sfm's keypoints) the later rounds and the
    # final BA use ``gaussian_bundle``, Huber at 2 px (see the notes of issue 5); None: always ``bundle``
    bundle: BundleOptions = field(default_factory=lambda: BundleOptions(sigma_deg=float("nan"), loss="cauchy",
                                                                        loss_scale=1.0))
    gaussian_bundle: BundleOptions | None = field(default_factory=lambda: BundleOptions(
        sigma_deg=float("nan"), loss="huber", loss_scale=2.0))
    min_observations: int = 15  # images with fewer used observations are not registered
    # images left out, posed against the model's points (0: off), each round re-refined; the rounds stop when one
    # adds no image (images posed in one round give the next its 3D points, e.g. a room behind a doorway)
    resection_rounds: int = 10
    resection: ResectionOptions = field(default_factory=ResectionOptions)
    scale_from: str | None = None


class _Stages:
    """Timings and counts per stage, with optional progress lines on stderr."""

    def __init__(self, progress: bool):
        self.progress, self.timings, self.counts = progress, {}, {}
        self.rounds: list[dict] = []  # bundle-adjustment statistics
        self.reason = ""  # why no model was built (one line), when none is
        self.loss: dict = {}  # the later BAs' loss and the residual tail that chose it
        self._start = time.perf_counter()

    def done(self, name: str, **counts) -> None:
        now = time.perf_counter()
        self.timings[name] = round(self.timings.get(name, 0.0) + now - self._start, 4)  # a repeated stage adds up
        self._start = now
        if counts:
            self.counts[name] = counts
        text = ", ".join(f"{k}={v}" for k, v in counts.items())
        if self.progress:  # one line per stage: printed as progress, or else logged
            print(f"gtsam mapper: {name} ({self.timings[name]:.2f} s) {text}", file=sys.stderr)
        else:
            log.info("gtsam mapper: %s %.2fs %s", name, self.timings[name], text)

    def stats(self) -> dict:
        return {"timings_s": self.timings, "counts": self.counts}

    def stop(self, reason: str) -> None:
        """Record why the mapper stops without a model (the first reason wins)."""
        if not self.reason:
            self.reason = reason
            log.warning("gtsam mapper: no model: %s", reason)


def _poses(rotations: dict[int, np.ndarray], centres: dict[int, np.ndarray]) -> Poses:
    return {i: pose_from_center(rotations[i], centres[i]) for i in centres}


def _register_pure_rotations(graph: ViewGraph, centres: dict[int, np.ndarray],
                             rotations: dict[int, np.ndarray]) -> None:
    """Nodes joined to the model only by pure-rotation edges share their neighbour's centre."""
    changed = True
    while changed:
        changed = False
        for (i, j), edge in graph.edges.items():
            if edge.has_baseline:
                continue
            for a, b in ((i, j), (j, i)):
                if a in centres and b not in centres and b in rotations:
                    centres[b] = centres[a].copy()
                    changed = True


def _drop_weak_images(tracks: Tracks, poses: Poses, minimum: int) -> Poses:
    counts = np.bincount(tracks.image[tracks.used()], minlength=max(poses) + 1 if poses else 1)
    keep = {i: p for i, p in poses.items() if counts[i] >= minimum}
    tracks.active &= np.isin(tracks.image, list(keep))
    return keep


def _global_poses(database_path: Path, options: GtsamMapperOptions,
                  stages: _Stages) -> tuple[ViewGraph, Poses, dict[int, np.ndarray]]:
    """View graph, rotation averaging and translation recovery: initial poses of the largest consistent component,
    and the averaged rotations (also of the images translation recovery then left out)."""
    graph = load_view_graph(database_path, options.min_inliers)
    loaded = len(graph.edges)
    removed = prune_by_cycles(graph, options.cycle_max_error_deg)
    if removed:
        log.debug("gtsam mapper: the rotation-cycle check removed %d pairs: %s", len(removed),
                  ", ".join(f"{graph.names[i]}-{graph.names[j]}" for i, j in removed))
    kept, groups = solvable_component(graph)
    keep_nodes(graph, kept)
    stages.done("view_graph", images=len(graph.names), pairs=loaded, cycle_outliers=len(removed),
                edges=len(graph.edges), component=len(graph.nodes()), groups=groups)
    if groups > 1:
        log.warning("gtsam mapper: the verified pairs join the panoramas in %d unconnected groups; mapping the "
                    "largest that has a baseline (%d panoramas)", groups, len(kept))
    if len(graph.nodes()) < 2:
        stages.stop(f"no verified pair with at least {options.min_inliers} inliers" if not loaded else
                    "no verified pair is left after the rotation-cycle check")
        return graph, {}, {}

    rotations, rot_stats = rot.average_rotations(graph, options.rotation_max_residual_deg)
    stages.done("rotations", **rot_stats)
    if len(rotations) < 2:
        stages.stop("rotation averaging left no consistent pair (every pair disagrees with the others' rotations)")
        return graph, {}, {}

    centres, tr_stats = trans.recover_positions(graph, rotations, mfas=options.mfas)
    _register_pure_rotations(graph, centres, rotations)
    keep_nodes(graph, set(centres))
    keep_nodes(graph, largest_component(graph))
    poses = _poses(rotations, {i: c for i, c in centres.items() if i in graph.nodes()})
    stages.done("translations", **tr_stats, positioned=len(poses))
    if len(poses) < 2:
        stages.stop("no pair with a baseline (only pure rotations): camera positions cannot be recovered"
                    if not tr_stats["direction_edges"] else "translation averaging positioned fewer than 2 images")
    return graph, poses, rotations


def _scaled_pose_graph(graph: ViewGraph, tracks: Tracks, poses: Poses, loss: str) -> tuple[Poses, dict]:
    """Baseline lengths from the tracks (:mod:`edm_sfm.sfm.baseline_lengths`), centres solved from them, then the robust
    pose graph on those lengths. Images the lengths do not reach are left out (their tracks deactivated) for
    resection to pose against the 3D points: their translation-averaging centres rest on directions alone, and
    on the empty-home tours those were the ones placed metres off. Where the lengths reach fewer than 3 images,
    the best-supported pair alone starts the model (:func:`_seed_pair`) and resection grows it."""
    lengths = baseline_lengths.solve_lengths(baseline_lengths.length_ratios(graph, tracks))
    stats = {"edges_with_length": len(lengths)}
    rotations = {i: p[0] for i, p in poses.items()}
    centres = {}
    if lengths:
        degree = Counter(n for e in lengths for n in e)  # the centres are solved from the best-connected image
        centres = baseline_lengths.centres_from_lengths(graph, rotations, lengths, degree.most_common(1)[0][0])
        centres = {n: c for n, c in centres.items() if n in poses}
    if len(centres) >= 3:
        rotations, centres = trans.pose_graph(graph, {n: rotations[n] for n in centres}, centres, lengths,
                                              robust=loss)
    else:  # no lengths to scale a third image: the best-supported pair alone, the rest by resection
        centres = _seed_pair(graph, poses)
        if not centres:  # no pair with a baseline (pure rotations only): nothing to scale
            return poses, stats
        stats["seed_pair"] = sorted(centres)
    tracks.active &= np.isin(tracks.image, list(centres))
    stats["positioned_from_lengths"] = len(centres)
    stats["left_to_resection"] = len(poses) - len(centres)
    return _poses(rotations, centres), stats


def _seed_pair(graph: ViewGraph, poses: Poses) -> dict[int, np.ndarray]:
    """The centres of the two images of the baseline edge with the most inliers, a unit length apart (a pair
    has no scale to get wrong), as an incremental mapper starts; empty without such an edge."""
    edges = [(edge.num_inliers, e) for e, edge in graph.edges.items()
             if edge.has_baseline and e[0] in poses and e[1] in poses]
    if not edges:
        return {}
    i, j = max(edges)[1]
    direction = -poses[j][0].T @ graph.edges[(i, j)].translation  # world direction from centre i to centre j
    return {i: np.zeros(3), j: direction / np.linalg.norm(direction)}


def _with_sigma(bundle: BundleOptions, pixel_deg: float) -> BundleOptions:
    """``bundle`` with an unset (NaN) sigma replaced by one ERP pixel at the equator."""
    return bundle if math.isfinite(bundle.sigma_deg) else replace(bundle, sigma_deg=pixel_deg)


def _choose_bundle(tracks: Tracks, poses: Poses, selection: np.ndarray, first: BundleOptions,
                   gaussian: BundleOptions | None, pixel_deg: float) -> tuple[BundleOptions, dict]:
    """The later BAs' options: ``gaussian`` unless the residuals of the first round's tracks (after its gate) are
    heavy-tailed (:func:`heavy_tail_fraction`), then ``first``."""
    tail = heavy_tail_fraction(residual_sigmas(tracks, poses, first, selection))
    chosen = first if gaussian is None or tail > HEAVY_TAIL_FRACTION else _with_sigma(gaussian, pixel_deg)
    return chosen, {"final": chosen.loss, "loss_scale": chosen.loss_scale, "heavy_tail_fraction": round(tail, 5)}


def _refine(graph: ViewGraph, poses: Poses, options: GtsamMapperOptions, stages: _Stages) -> tuple[Tracks, Poses]:
    """Tracks, the track-scaled pose graph, and bundle adjustment rounds with re-triangulation, completion and
    outlier gates shrinking from ``init_max_error_deg`` to ``max_error_px``."""
    tracks, track_stats = build_tracks(graph, set(poses))
    stages.done("tracks", **track_stats)

    if options.pose_graph:
        poses, pg_stats = _scaled_pose_graph(graph, tracks, poses, options.pose_graph_loss)
        stages.done("pose_graph", **pg_stats)
    if not tracks.num_tracks or not tracks.active.any():
        stages.stop("the verified pairs share no tracks")
        return tracks, {}
    triangulate(tracks, poses, refine=False)
    loose = options.init_max_error_deg * 3
    filter_stats = filter_tracks(tracks, poses, loose, options.min_tri_angle_deg, complete=False)
    stages.done("triangulation", points=filter_stats["points"])

    pixel_deg = 360.0 / max(w for w, _ in graph.sizes.values())
    bundle = _with_sigma(options.bundle, pixel_deg)
    gates = np.geomspace(options.init_max_error_deg, options.max_error_px * pixel_deg, max(options.ba_rounds, 1))
    filter_tracks(tracks, poses, gates[0], options.min_tri_angle_deg)
    rounds = []
    final_per_image = max(options.ba_final_tracks_per_image, options.ba_final_track_budget // max(len(poses), 1))
    for k, gate in enumerate([*gates, None]):  # the last round only adjusts, on more tracks
        per_image = options.ba_tracks_per_image if gate is not None else final_per_image
        selection = select_tracks(tracks, per_image)
        if not (tracks.used() & selection[tracks.track]).any():
            stages.stop("no 3D point triangulates within the error gates (too little parallax or wrong pairs)")
            return tracks, {}
        poses, stats = bundle_adjust(tracks, poses, min(poses), bundle, selection)
        if gate is not None:
            stats["after_filter"] = filter_tracks(tracks, poses, float(gate), options.min_tri_angle_deg,
                                                  retriangulate=~selection)
            poses = _drop_weak_images(tracks, poses, options.min_observations)
            if len(poses) < 2:
                stages.stop(f"fewer than 2 images keep {options.min_observations} observations after bundle adjustment")
                return tracks, {}
        if k == 0:  # the first round's residuals choose the loss of the others
            bundle, stages.loss = _choose_bundle(tracks, poses, selection, bundle, options.gaussian_bundle, pixel_deg)
        rounds.append(stats)
    filter_tracks(tracks, poses, float(gates[-1]), options.min_tri_angle_deg, complete=False,
                  retriangulate=~selection, refine=True)
    stages.done("bundle_adjustment", rounds=len(rounds), points=int(tracks.valid_tracks().sum()),
                observations=int(tracks.used().sum()), registered=len(poses), final_loss=stages.loss["final"],
                heavy_tail_fraction=stages.loss["heavy_tail_fraction"])
    stages.rounds = rounds
    return tracks, poses


def _map(database_path: Path, options: GtsamMapperOptions, stages: _Stages) -> tuple[ViewGraph, Poses, Tracks | None]:
    """Global poses, bundle adjustment and resection rounds; fewer than 2 poses when no model can be built."""
    graph, poses, averaged = _global_poses(database_path, options, stages)
    tracks = None
    if len(poses) >= 2:
        tracks, poses = _refine(graph, poses, options, stages)
    full = load_view_graph(database_path, options.min_inliers) if options.resection_rounds else None
    failed: set[int] = set()  # posed by resection, then dropped by the bundle adjustment: not tried again
    for _ in range(options.resection_rounds if len(poses) >= 2 else 0):
        before = set(poses)
        counts = resect_missing(database_path, full, graph, tracks, poses, options.resection,
                                _rotations_in_model_frame(averaged, poses), skip=failed)
        stages.done("resection", **counts)
        if not counts["registered"]:
            break
        added = set(poses) - before
        tracks, poses = _refine(graph, poses, replace(options, pose_graph=False), stages)
        failed |= added - set(poses)
    return graph, poses, tracks


def _rotations_in_model_frame(averaged: dict[int, np.ndarray], poses: Poses) -> dict[int, np.ndarray]:
    """Averaged rotations of the images not in ``poses``, turned into the frame of ``poses`` (the bundle
    adjustment and pose graph may turn the world slightly), by the chordal mean offset over the posed images."""
    common = [i for i in poses if i in averaged]
    if not common:
        return {}
    offset = world_rotation_offset([poses[i][0] for i in common], [averaged[i] for i in common])
    return {i: R @ offset for i, R in averaged.items() if i not in poses}


def run_gtsam_mapper(database_path: str | os.PathLike, image_dir: str | os.PathLike | None,
                     options: GtsamMapperOptions | None = None,
                     progress: bool = True) -> tuple[pycolmap.Reconstruction | None, dict]:
    """Map a verified ERP database; returns (model or None, stats).

    ``stats``: ``timings_s`` (seconds per stage: view_graph, rotations, translations, tracks, pose_graph, triangulation,
    bundle_adjustment, output), ``counts`` (per stage), ``registered``, ``images``, ``points3D``, ``scale``,
    ``bundle_rounds`` (LM statistics), ``bundle_loss`` (the later BAs' loss and the residual tail that chose it)
    and ``mean_angular_error_deg``; without a model, ``reason`` (one line: why). ``image_dir`` (optional) colours
    the points. Whatever the database holds (no pairs, pure rotations only, pairs that disagree), it returns.
    """
    options = options or GtsamMapperOptions()
    scale = parse_scale_from(options.scale_from)
    database_path = Path(database_path)
    if database_path.is_dir():
        database_path = database_path / "database.db"
    if not database_path.is_file():
        raise InputError(f"no database at {database_path}")
    stages = _Stages(progress)
    try:
        graph, poses, tracks = _map(database_path, options, stages)
    except (RuntimeError, np.linalg.LinAlgError) as error:  # GTSAM's solver failures arrive as RuntimeError
        log.warning("gtsam mapper failed", exc_info=True)
        stages.stop(f"the mapper failed ({type(error).__name__}: {error})")
        graph, poses, tracks = None, {}, None
    if len(poses) < 2:
        stages.stop("fewer than 2 images registered")
        if graph is None:
            with ErpDatabase(database_path) as db:
                images = len(db.image_ids())
        else:
            images = len(graph.names)
        return None, {**stages.stats(), "registered": 0, "images": images, "reason": stages.reason}

    scale_stats: dict = {"kind": scale.kind, "value": scale.value}
    factor = scale_factor(scale, graph, poses, tracks.points, scale_stats)
    poses, tracks.points = apply_gauge(poses, tracks.points, min(poses), factor)
    scale_stats["factor"] = factor
    reconstruction = build_reconstruction(database_path, poses, tracks, image_dir)
    stages.done("output", points3D=reconstruction.num_points3D(),
                mean_reprojection_error_px=round(reconstruction.compute_mean_reprojection_error(), 4))
    return reconstruction, {**stages.stats(), "registered": reconstruction.num_reg_images(), "images": len(graph.names),
                            "points3D": reconstruction.num_points3D(), "scale": scale_stats,
                            "bundle_rounds": stages.rounds, "bundle_loss": stages.loss,
                            "mean_angular_error_deg": mean_angular_error_deg(reconstruction)}
