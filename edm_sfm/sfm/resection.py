"""Posing the images that the global stages left out, against the model's 3D points (resection).

Cycle pruning can only confirm an edge that lies in a consistent triangle, so an image joined to the rest by a
single right pair (a doorway, the first view of a new room) is dropped with its wrong pairs. Such an image can
still be checked the way an incremental mapper checks every image: its verified pairs with posed images give
2D-3D correspondences (its keypoint matched to a keypoint of a posed image whose track has a 3D point); a pose
that puts many of them within a few pixels (LO-RANSAC absolute pose on the ERP camera, pycolmap) is a fact about
the 3D structure, which the matches of a wrong pair do not fit. Accepted images get back their pairs that agree
with the new pose, so they join the tracks and the bundle adjustment.

Every image is tried with several candidate poses, and the one that fits most 2D-3D points wins: a free 6-DoF
pose, and the rotation each of its verified pairs gives it with only the centre fitted (a 2-point RANSAC on the
rays from the 3D points, :func:`centre_from_rays`). Where rotation averaging already gave the image a rotation
(it was left out only because no baseline length reached it, e.g. a room joined by one doorway pair whose
matches share few tracks), only candidates near that rotation count, and a handful of points suffices, as three
unknowns are fitted; a symmetric room's mirrored pose, which a wrong pair's matches can support, is then out of
reach. Without one, every candidate needs the free pose's support. Either way a new pose must agree with at
least one of the image's verified pairs (rotation and baseline direction), an independent check on the fit.

An image with too few 2D-3D points is placed where the baselines of its pairs with posed images cross
(:func:`pose_from_directions`), or, with one such pair only (the end of a chain of panoramas), along that pair's
baseline at the length the camera's height above the floor gives (:func:`pose_from_floor`,
:mod:`edm_sfm.sfm.floor_scale`).
"""

from __future__ import annotations

import functools
import logging
import os
from dataclasses import dataclass, field

import numpy as np
import pycolmap

from edm_sfm import sphere
from edm_sfm.colmap.database import ErpDatabase
from edm_sfm.geometry import rotation_angle_deg, triangulate_rays
from edm_sfm.geometry.poses import camera_center, motions_agree, pose_from_center, relative_motion
from edm_sfm.geometry.triangulation import triangulate_midpoint
from edm_sfm.sfm.floor_scale import FloorOptions, floor_height, model_camera_height
from edm_sfm.sfm.tracks import Poses, Tracks, keypoint_tracks
from edm_sfm.sfm.view_graph import ViewGraph

log = logging.getLogger(__name__)


@dataclass
class ResectionOptions:
    max_error_px: float = 4.0  # RANSAC inlier threshold, pixels of the image
    min_inliers: int = 20  # 2D-3D inliers; with the ratio below (50 left most images unposed on the empty-home tours)
    min_inlier_ratio: float = 0.3
    max_edge_error_deg: float = 5.0  # a pair rejoins the graph when its relative pose agrees this well
    # with a rotation from rotation averaging only the centre is fitted (3 unknowns): this many inliers, at least
    min_centre_inliers: int = 8
    max_prior_deg: float = 15.0  # a pose further than this from the image's averaged rotation is not taken
    centre_iterations: int = 200  # RANSAC samples (pairs of rays) for the centre
    # an image with too few 2D-3D points is placed where the baselines of its verified pairs with posed images
    # cross (rotation averaging's rotation), when at least two of them meet at this angle and all agree
    min_crossing_deg: float = 20.0
    # an image with one such pair only (the end of a chain of panoramas): the baseline's length from the camera's
    # height above the floor (:mod:`edm_sfm.sfm.floor_scale`); None switches it off
    floor: FloorOptions | None = field(default_factory=FloorOptions)


def _cameras(database_path: str | os.PathLike) -> dict[int, pycolmap.Camera]:
    """Image id -> its camera (EQUIRECTANGULAR), from the database."""
    with ErpDatabase(database_path) as db:
        cameras = {int(c.camera_id): c for c in db.db.read_all_cameras()}
        return {int(im.image_id): cameras[int(im.camera_id)] for im in db.db.read_all_images()}


def correspondences(full: ViewGraph, tracks: Tracks, track_of: dict[int, np.ndarray],
                    image: int) -> tuple[np.ndarray, np.ndarray]:
    """(pixels (M, 2) of ``image``, world points (M, 3)) through its verified pairs with the images of
    ``track_of`` (:func:`keypoint_tracks` of the posed images)."""
    valid = tracks.valid_tracks()
    pixels, points = [], []
    for (i, j), edge in full.edges.items():
        if image not in (i, j):
            continue
        other, mine, theirs = (j, 0, 1) if i == image else (i, 1, 0)
        if other not in track_of:  # not posed, or posed in this round (no tracks yet)
            continue
        t = track_of[other][edge.matches[:, theirs].astype(np.int64)]
        ok = t >= 0
        ok[ok] &= valid[t[ok]]
        pixels.append(full.keypoints[image][edge.matches[ok, mine].astype(np.int64)])
        points.append(tracks.points[t[ok]])
    if not pixels:
        return np.zeros((0, 2)), np.zeros((0, 3))
    return np.concatenate(pixels), np.concatenate(points)


def agrees(edge, poses: Poses, max_error_deg: float) -> bool:
    """The edge's relative pose against the posed cameras: rotation, and the baseline direction if it has one."""
    R, t = relative_motion(poses[edge.i], poses[edge.j])  # cam_j_from_cam_i
    return motions_agree(edge.rotation, R, edge.translation if edge.has_baseline else None, t, max_error_deg)


def _pairs_agreeing(image: int, pose: tuple[np.ndarray, np.ndarray], full: ViewGraph, poses: Poses,
                    max_error_deg: float) -> list[bool]:
    """For each verified pair of ``image`` with a posed image: does it agree with ``pose`` for ``image``?"""
    trial = {**poses, image: pose}
    return [agrees(edge, trial, max_error_deg) for (i, j), edge in full.edges.items()
            if image in (i, j) and i in trial and j in trial]


def centre_from_rays(bearings: np.ndarray, points: np.ndarray, rotation: np.ndarray, max_error_deg: float,
                     iterations: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The camera centre of an image whose rotation (cam_from_world) is known, from 2D-3D correspondences
    (camera-frame bearings (N, 3), world points (N, 3)): each ray, turned into the world, must pass through its
    point, so the centre is the point nearest to the rays drawn back from the points (:func:`triangulate_rays`).
    2-point RANSAC on the angular error, then a refit on the inliers weighted by 1 / distance^2 (so the residual
    is an angle). Returns (centre (3,), inlier mask); the mask is all False when no sample gives a centre."""
    rays = bearings @ rotation  # R^T b: the rays in the world frame
    rng = np.random.default_rng(seed)
    n = len(points)
    best_centre, best = np.full(3, np.nan), np.zeros(n, bool)
    if n < 2:
        return best_centre, best
    samples = np.array([rng.choice(n, 2, replace=False) for _ in range(iterations)])
    centres = triangulate_rays(points[samples], rays[samples])  # (iterations, 3)

    def inliers(centre: np.ndarray) -> np.ndarray:
        return np.degrees(sphere.angle_between(points - centre, rays)) < max_error_deg

    centres = centres[np.isfinite(centres).all(axis=1)]
    if len(centres):  # hypotheses scored in blocks of 32 (bounded memory); the first with the most inliers wins
        counts = np.concatenate([
            (np.degrees(sphere.angle_between(points[None] - block[:, None], rays[None])) < max_error_deg).sum(1)
            for block in np.array_split(centres, -(-len(centres) // 32))])
        k = int(np.argmax(counts))
        if counts[k] > 0:
            best_centre, best = centres[k], inliers(centres[k])
    for _ in range(3):
        if best.sum() < 2:
            break
        weights = 1.0 / np.maximum(np.sum((points[best] - best_centre) ** 2, axis=1), 1e-12)
        centre = triangulate_rays(points[best], rays[best], weights)
        if not np.isfinite(centre).all() or inliers(centre).sum() < best.sum():
            break
        best_centre, best = centre, inliers(centre)
    return best_centre, best


def _angular_inliers(pose: tuple[np.ndarray, np.ndarray], rays: np.ndarray, points: np.ndarray,
                     max_error_deg: float) -> np.ndarray:
    """Which correspondences (camera-frame rays, world points) ``pose`` (R, t) fits within ``max_error_deg``."""
    R, t = pose
    return np.degrees(sphere.angle_between(points @ R.T + t, rays)) < max_error_deg


def pose_from_directions(image: int, full: ViewGraph, poses: Poses, rotation: np.ndarray | None,
                         options: ResectionOptions) -> tuple[np.ndarray, np.ndarray] | None:
    """A pose for an image that shares too few tracks for :func:`pose_from_points`: ``rotation`` (rotation
    averaging's) and the centre where the baselines of its verified pairs with posed images cross (least squares
    over the lines from each posed centre along the pair's direction, which the posed centres put at the model's
    scale). None unless two of the lines meet at ``min_crossing_deg`` or more, the centre lies ahead on every
    line and every such pair agrees with the pose within ``max_edge_error_deg``."""
    if rotation is None:
        return None
    origins, directions = [], []
    for (i, j), edge in full.edges.items():
        if image not in (i, j) or not edge.has_baseline:
            continue
        other = j if i == image else i
        if other not in poses:
            continue
        R_other = poses[other][0]
        # x_j = R x_i + t: centre of j seen from i is -R^T t, centre of i seen from j is t
        seen = -edge.rotation.T @ edge.translation if other == i else edge.translation
        origins.append(camera_center(*poses[other]))
        directions.append(sphere.unit(R_other.T @ seen))
    if len(directions) < 2:
        return None
    directions = np.array(directions)
    cosines = np.clip(directions @ directions.T, -1.0, 1.0)
    if np.degrees(np.arccos(cosines.min())) < options.min_crossing_deg:
        return None
    projectors = np.eye(3)[None] - directions[:, :, None] * directions[:, None, :]
    centre = np.linalg.solve(projectors.sum(axis=0), np.einsum("kab,kb->a", projectors, np.array(origins)))
    if np.any(np.einsum("ka,ka->k", centre - np.array(origins), directions) <= 0):
        return None
    pose = pose_from_center(rotation, centre)
    if not all(_pairs_agreeing(image, pose, full, poses, options.max_edge_error_deg)):
        return None
    return pose


def pose_from_floor(image: int, full: ViewGraph, poses: Poses, rotation: np.ndarray | None, height: float | None,
                    options: ResectionOptions) -> tuple[np.ndarray, np.ndarray] | None:
    """A pose for an image that neither its 2D-3D points nor crossing baselines place: rotation averaging's
    ``rotation`` and the centre along a verified pair's baseline from a posed image, its length the model's camera
    ``height`` over the camera's height in the pair's own triangulation at unit baseline
    (:func:`~edm_sfm.sfm.floor_scale.floor_height` of the pair's matches, in the posed camera's frame). The pair
    with most matches that gives a height wins; None without a rotation, a height or a pair that agrees."""
    if rotation is None or not height or options.floor is None:
        return None
    for (i, j), edge in sorted(full.edges.items(), key=lambda item: -item[1].num_inliers):
        if image not in (i, j) or not edge.has_baseline:
            continue
        other = j if i == image else i
        if other not in poses:
            continue
        mine, theirs = (0, 1) if i == image else (1, 0)
        rays_other = sphere.pixel_to_bearing(full.keypoints[other][edge.matches[:, theirs].astype(np.int64)],
                                             *full.sizes[other])
        rays_mine = sphere.pixel_to_bearing(full.keypoints[image][edge.matches[:, mine].astype(np.int64)],
                                            *full.sizes[image])
        R, t = edge.rotation, edge.translation  # x_j = R x_i + t: made cam_image_from_cam_other
        if other == j:
            R, t = R.T, -R.T @ t
        points, depth_other, depth_mine = triangulate_midpoint(rays_other, rays_mine, R, t)
        unit_height = floor_height(points[(depth_other > 0) & (depth_mine > 0)], options.floor)
        if not unit_height:
            continue
        centre = camera_center(*poses[other]) + (height / unit_height) * (poses[other][0].T @ camera_center(R, t))
        pose = pose_from_center(rotation, centre)
        if all(_pairs_agreeing(image, pose, full, poses, options.max_edge_error_deg)):
            return pose
    return None


def _candidate_rotations(image: int, full: ViewGraph, poses: Poses) -> list[np.ndarray]:
    """``image``'s rotation as each of its verified pairs with a posed image gives it."""
    others = [j if i == image else i for i, j in full.edges if image in (i, j)]
    return [full.relative_rotation(other, image) @ poses[other][0] for other in others if other in poses]


def pose_from_points(image: int, pixels: np.ndarray, points: np.ndarray, camera: pycolmap.Camera,
          rotations: list[np.ndarray], prior: np.ndarray | None,
          options: ResectionOptions) -> tuple[np.ndarray, np.ndarray] | None:
    """The best-supported pose (R, t) of ``image`` (an id: it seeds the RANSACs), or None. Candidates: the centre fitted
    (:func:`centre_from_rays`) under each rotation of ``rotations`` (and ``prior``), and a free LO-RANSAC absolute
    pose; with a ``prior`` (rotation averaging's) only those within ``max_prior_deg`` of it. The winner is
    refined in all six degrees of freedom on its inliers."""
    pixel_deg = 360.0 / camera.width
    max_error_deg = options.max_error_px * pixel_deg
    rays = sphere.pixel_to_bearing(pixels, camera.width, camera.height)
    candidates = []

    def near_prior(R: np.ndarray) -> bool:
        return prior is None or rotation_angle_deg(R, prior) <= options.max_prior_deg

    for R in [R for R in rotations + ([prior] if prior is not None else []) if near_prior(R)]:
        centre, mask = centre_from_rays(rays, points, R, max_error_deg, options.centre_iterations, seed=image)
        if mask.sum() >= options.min_centre_inliers:
            candidates.append(pose_from_center(R, centre))
    if len(pixels) >= options.min_inliers:
        estimation = pycolmap.AbsolutePoseEstimationOptions()
        estimation.ransac.max_error = options.max_error_px
        estimation.ransac.random_seed = image  # deterministic, like the centre RANSAC
        result = pycolmap.estimate_and_refine_absolute_pose(pixels, points, camera, estimation)
        if result is not None:
            pose = result["cam_from_world"]
            free = (np.asarray(pose.rotation.matrix()), np.asarray(pose.translation))
            if near_prior(free[0]):
                candidates.append(free)
    masks = [_angular_inliers(c, rays, points, max_error_deg) for c in candidates]
    counts = [int(m.sum()) for m in masks]
    # without a prior, the rotation is one more thing to fit, and a wrong pair's matches can support a wrong one:
    # every candidate must then pass the free pose's bar
    needed = options.min_centre_inliers if prior is not None else max(options.min_inliers,
                                                                       options.min_inlier_ratio * len(pixels))
    if not counts or max(counts) < needed:
        return None
    best, mask = candidates[int(np.argmax(counts))], masks[int(np.argmax(counts))]
    refined = pycolmap.refine_absolute_pose(pycolmap.Rigid3d(pycolmap.Rotation3d(best[0]), best[1]), pixels, points,
                                            mask, camera)
    if refined is not None:
        pose = refined["cam_from_world"]
        candidate = (np.asarray(pose.rotation.matrix()), np.asarray(pose.translation))
        if _angular_inliers(candidate, rays, points, max_error_deg).sum() >= mask.sum():
            best = candidate
    return best


def resect_missing(database_path: str | os.PathLike, full: ViewGraph, graph: ViewGraph, tracks: Tracks,
                   poses: Poses, options: ResectionOptions | None = None,
                   rotations: dict[int, np.ndarray] | None = None, skip: set[int] = frozenset()) -> dict:
    """Pose the images of ``full`` (every verified pair) that are not in ``poses`` (nor in ``skip``) against the
    model; accepted ones are added to ``poses`` and their agreeing pairs to ``graph`` (both in place).
    ``rotations``: known rotations (in the model's frame) of some of them. Returns counts."""
    options = options or ResectionOptions()
    rotations = rotations or {}
    tried, crossed, floored, added = 0, 0, 0, []
    # the model's camera height, from the images posed before this round, only if some image needs it
    model_height = functools.cache(lambda: model_camera_height(tracks, poses, options.floor) if options.floor else None)
    cameras = _cameras(database_path)
    track_of = keypoint_tracks(tracks, {i: full.keypoints[i] for i in poses})  # of the images posed before
    for image in sorted(set(full.names) - set(poses) - set(skip)):
        pixels, points = correspondences(full, tracks, track_of, image)
        if len(pixels) < options.min_centre_inliers:
            pose = pose_from_directions(image, full, poses, rotations.get(image), options)
            if pose is not None:
                log.debug("resection: %s placed where its pairs' baselines cross (%d 2D-3D points)",
                          full.names[image], len(pixels))
                crossed += 1
            else:
                pose = pose_from_floor(image, full, poses, rotations.get(image), model_height(), options)
                if pose is not None:
                    log.debug("resection: %s placed along a pair's baseline scaled by the camera's height",
                              full.names[image])
                    floored += 1
            if pose is not None:
                poses[image] = pose
                added.append(image)
            continue
        tried += 1
        pose = pose_from_points(image, pixels, points, cameras[image], _candidate_rotations(image, full, poses),
                     rotations.get(image), options)
        if pose is None:
            log.debug("resection: %s not posed: no candidate fits its %d 2D-3D points", full.names[image], len(pixels))
            continue
        if not any(_pairs_agreeing(image, pose, full, poses, options.max_edge_error_deg)):
            log.debug("resection: %s not posed: its pose contradicts all its verified pairs", full.names[image])
            continue  # the 2D-3D fit contradicts every verified pair it came from: a wrong pose
        log.debug("resection: %s posed from %d 2D-3D points", full.names[image], len(pixels))
        poses[image] = pose
        added.append(image)
    for (i, j), edge in full.edges.items():
        if (i in added or j in added) and i in poses and j in poses and agrees(edge, poses, options.max_edge_error_deg):
            graph.edges[(i, j)] = edge
    return {"tried": tried, "registered": len(added), "from_crossing_baselines": crossed,
            "from_camera_height": floored}
