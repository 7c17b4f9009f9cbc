"""Posing the images that the global stages left out, against the model's 3D points (resection).

Cycle pruning can only confirm an edge that lies in a consistent triangle, so an image joined to the rest by a
single right pair (a doorway, the first view of a new room) is dropped with its wrong pairs. Such an image can
still be checked the way an incremental mapper checks every image: its verified pairs with posed images give
2D-3D correspondences (its keypoint matched to a keypoint of a posed image whose track has a 3D point); a pose
that puts many of them within a few pixels (LO-RANSAC absolute pose on the ERP camera, pycolmap) is a fact about
the 3D structure, which the matches of a wrong pair do not fit. Accepted images get back their pairs that agree
with the new pose, so they join the tracks and the bundle adjustment.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pycolmap

from edm_sfm.colmap.database import ErpDatabase
from edm_sfm.geometry import rotation_angle_deg
from edm_sfm.sfm.tracks import Poses, Tracks, keypoint_tracks
from edm_sfm.sfm.view_graph import ViewGraph


@dataclass
class ResectionOptions:
    max_error_px: float = 4.0  # RANSAC inlier threshold, pixels of the image
    min_inliers: int = 20  # 2D-3D inliers; with the ratio below (50 left most images unposed on the empty-home tours)
    min_inlier_ratio: float = 0.3
    max_edge_error_deg: float = 5.0  # a pair rejoins the graph when its relative pose agrees this well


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


def _agrees(edge, poses: Poses, max_error_deg: float) -> bool:
    """The edge's relative pose against the posed cameras: rotation, and the baseline direction if it has one."""
    (R_i, t_i), (R_j, t_j) = poses[edge.i], poses[edge.j]
    if rotation_angle_deg(edge.rotation, R_j @ R_i.T) > max_error_deg:
        return False
    if not edge.has_baseline:
        return True
    t = t_j - R_j @ R_i.T @ t_i  # cam_j_from_cam_i translation
    norm = np.linalg.norm(t)
    return bool(norm > 0 and np.degrees(np.arccos(np.clip(edge.translation @ t / norm, -1, 1))) <= max_error_deg)


def resect_missing(database_path: str | os.PathLike, full: ViewGraph, graph: ViewGraph, tracks: Tracks,
                   poses: Poses, options: ResectionOptions | None = None) -> dict:
    """Pose the images of ``full`` (every verified pair) that are not in ``poses`` against the model; accepted
    ones are added to ``poses`` and their agreeing pairs to ``graph`` (both in place). Returns counts."""
    options = options or ResectionOptions()
    tried, added = 0, []
    cameras = _cameras(database_path)
    track_of = keypoint_tracks(tracks, {i: full.keypoints[i] for i in poses})  # of the images posed before
    for image in sorted(set(full.names) - set(poses)):
        pixels, points = correspondences(full, tracks, track_of, image)
        if len(pixels) < options.min_inliers:
            continue
        tried += 1
        estimation = pycolmap.AbsolutePoseEstimationOptions()
        estimation.ransac.max_error = options.max_error_px
        result = pycolmap.estimate_and_refine_absolute_pose(pixels, points, cameras[image], estimation)
        if result is None or result["num_inliers"] < max(options.min_inliers, options.min_inlier_ratio * len(pixels)):
            continue
        pose = result["cam_from_world"]
        poses[image] = (np.asarray(pose.rotation.matrix()), np.asarray(pose.translation))
        added.append(image)
    for (i, j), edge in full.edges.items():
        if (i in added or j in added) and i in poses and j in poses and _agrees(edge, poses, options.max_edge_error_deg):
            graph.edges[(i, j)] = edge
    return {"tried": tried, "registered": len(added)}
