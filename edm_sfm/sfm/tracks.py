"""Multi-view tracks from the view graph's inlier matches, triangulated on rays (never rejected for z <= 0).

A :class:`Tracks` is a flat table of observations (track id, image id, keypoint index, unit bearing in the camera
frame) and one 3-D point per track (NaN = not triangulated). Poses are ``cam_from_world`` ``(R, t)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from edm_sfm import sphere
from edm_sfm.geometry import triangulate_angular, triangulate_rays
from edm_sfm.sfm.view_graph import ViewGraph

Poses = dict[int, tuple[np.ndarray, np.ndarray]]


@dataclass
class Tracks:
    """Observations ``(track, image, keypoint, bearing)`` (K rows), ``active`` marks those in use; ``points`` (T, 3)."""

    track: np.ndarray  # (K,) int64
    image: np.ndarray  # (K,) int64
    keypoint: np.ndarray  # (K,) int64
    bearing: np.ndarray  # (K, 3) unit, camera frame
    active: np.ndarray  # (K,) bool
    points: np.ndarray  # (T, 3) float64, NaN where undetermined

    @property
    def num_tracks(self) -> int:
        return len(self.points)

    def valid_tracks(self) -> np.ndarray:
        """Tracks with a finite point and at least two active observations (bool, T)."""
        return np.isfinite(self.points).all(axis=1) & (self.lengths() >= 2)

    def lengths(self) -> np.ndarray:
        return np.bincount(self.track[self.active], minlength=self.num_tracks)

    def used(self) -> np.ndarray:
        """Active observations of valid tracks (bool, K)."""
        return self.active & self.valid_tracks()[self.track]


def build_tracks(graph: ViewGraph, images: set[int] | None = None) -> tuple[Tracks, dict]:
    """Union-find (connected components) over the inlier matches of the graph's edges.

    A component that holds two keypoints of one image (an outlier match chained two points together) is split
    again by :func:`_split_conflicts`, so its consistent parts survive. ``images`` restricts to a node set.
    Returns the tracks (points NaN) and counts.
    """
    images = set(graph.nodes()) if images is None else set(images)
    ids = sorted(images)
    offsets, start = {}, 0
    for i in ids:
        offsets[i] = start
        start += len(graph.keypoints[i])
    rows, cols, support = [], [], []
    for (i, j), edge in graph.edges.items():
        if i in images and j in images and len(edge.matches):
            rows.append(offsets[i] + edge.matches[:, 0].astype(np.int64))
            cols.append(offsets[j] + edge.matches[:, 1].astype(np.int64))
            support.append(np.full(len(edge.matches), len(edge.matches)))
    rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    support = np.concatenate(support) if support else np.zeros(0, np.int64)
    n = start
    adjacency = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, labels = connected_components(adjacency, directed=False)
    node_image = np.repeat(ids, [len(graph.keypoints[i]) for i in ids]).astype(np.int64)
    node_kp = (np.concatenate([np.arange(len(graph.keypoints[i])) for i in ids]).astype(np.int64) if ids
               else np.zeros(0, np.int64))
    matched = np.zeros(n, bool)
    matched[rows] = matched[cols] = True
    # components with a repeated image are split again, conflict-free
    stride = max(ids) + 1 if ids else 1
    unique_pairs, counts = np.unique(labels[matched] * stride + node_image[matched], return_counts=True)
    conflicted = np.zeros(labels.max() + 1 if n else 0, bool)
    conflicted[unique_pairs[counts > 1] // stride] = True
    if conflicted.any():
        labels = _split_conflicts(labels, conflicted, rows, cols, support, node_image)
    comp = labels[matched]
    img = node_image[matched]
    kp = node_kp[matched]
    size = np.bincount(comp)
    keep = size[comp] >= 2  # no singletons
    comp, img, kp = comp[keep], img[keep], kp[keep]
    _, track = np.unique(comp, return_inverse=True)
    bearings = np.zeros((len(track), 3))
    for i in ids:
        sel = img == i
        if sel.any():
            w, h = graph.sizes[i]
            bearings[sel] = sphere.pixel_to_bearing(graph.keypoints[i][kp[sel]], w, h)
    order = np.argsort(track, kind="stable")
    num = int(track.max()) + 1 if len(track) else 0
    tracks = Tracks(track[order], img[order], kp[order], bearings[order], np.ones(len(track), bool),
                    np.full((num, 3), np.nan))
    return tracks, {"tracks": num, "conflicting_components_split": int(conflicted.sum()),
                    "observations": int(len(track))}


def keypoint_tracks(tracks: Tracks, keypoints: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
    """Per image, keypoint index -> the track holding it (-1: none), for every image of ``keypoints``."""
    out = {i: np.full(len(kps), -1, np.int64) for i, kps in keypoints.items()}
    for i in np.unique(tracks.image):
        if int(i) in out:
            sel = tracks.image == i
            out[int(i)][tracks.keypoint[sel]] = tracks.track[sel]
    return out


def _split_conflicts(labels: np.ndarray, conflicted: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                     support: np.ndarray, node_image: np.ndarray) -> np.ndarray:
    """Relabel the nodes of ``conflicted`` components: a greedy union-find over their matches, the matches of
    well-supported pairs first, that refuses any union putting two keypoints of one image in a track."""
    inside = conflicted[labels[rows]]
    order = np.argsort(-support[inside], kind="stable")
    a, b = rows[inside][order], cols[inside][order]
    parent: dict[int, int] = {}
    seen: dict[int, set[int]] = {}

    def root(x: int) -> int:
        while parent.get(x, x) != x:
            parent[x] = parent.get(parent[x], parent[x])
            x = parent[x]
        return x

    for x, y in zip(a.tolist(), b.tolist()):
        rx, ry = root(x), root(y)
        if rx == ry:
            continue
        sx, sy = seen.get(rx, {int(node_image[rx])}), seen.get(ry, {int(node_image[ry])})
        if sx & sy:
            continue  # would repeat an image: this match is the weaker, conflicting one
        if len(sx) < len(sy):
            rx, ry, sx, sy = ry, rx, sy, sx
        parent[ry] = rx
        seen[rx] = sx | sy
        seen.pop(ry, None)
    out = labels.copy()
    nodes = np.flatnonzero(conflicted[labels])
    roots = np.array([root(int(x)) for x in nodes.tolist()], np.int64)
    _, fresh = np.unique(roots, return_inverse=True)
    out[nodes] = labels.max() + 1 + fresh
    return out


def _pose_arrays(poses: Poses, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per observation: R (K, 3, 3) and t (K, 3)."""
    ids = np.array(sorted(poses), np.int64)
    R = np.stack([poses[i][0] for i in ids.tolist()])
    t = np.stack([poses[i][1] for i in ids.tolist()])
    k = np.searchsorted(ids, image)
    return R[k], t[k]


def points_in_cameras(tracks: Tracks, poses: Poses, rows: np.ndarray | None = None) -> np.ndarray:
    """Each observation's point (K, 3) in its camera's frame (NaN if no point); ``rows`` selects observations."""
    rows = np.arange(len(tracks.track)) if rows is None else rows
    R, t = _pose_arrays(poses, tracks.image[rows])
    return np.einsum("kij,kj->ki", R, tracks.points[tracks.track[rows]]) + t


def observation_errors_deg(tracks: Tracks, poses: Poses) -> np.ndarray:
    """Angle (degrees) between each observation's bearing and the direction to its point (NaN if no point)."""
    return np.degrees(sphere.angle_between(points_in_cameras(tracks, poses), tracks.bearing))


def triangulate(tracks: Tracks, poses: Poses, refine: bool = True, selection: np.ndarray | None = None) -> None:
    """(Re-)triangulate tracks from their active observations (midpoint on rays, then angular LM); in place.

    ``selection`` (bool, T) limits which tracks; tracks with fewer than two active rays become NaN.
    """
    obs = np.flatnonzero(tracks.active)
    R, t = _pose_arrays(poses, tracks.image[obs])
    centres = -np.einsum("kji,kj->ki", R, t)  # -R^T t
    directions = np.einsum("kji,kj->ki", R, tracks.bearing[obs])  # R^T b
    tid = tracks.track[obs]
    length = np.bincount(tid, minlength=tracks.num_tracks)
    chosen = np.ones(tracks.num_tracks, bool) if selection is None else selection.copy()
    tracks.points[chosen & (length < 2)] = np.nan
    order = np.argsort(tid, kind="stable")
    tid, centres, directions = tid[order], centres[order], directions[order]
    first = np.searchsorted(tid, np.arange(tracks.num_tracks))
    for m in np.unique(length[chosen & (length >= 2)]):
        sel = np.flatnonzero(chosen & (length == m))
        idx = first[sel][:, None] + np.arange(m)
        c, d = centres[idx], directions[idx]
        points = triangulate_rays(c, d)
        if refine:
            points = triangulate_angular(c, d, init=points, iterations=10)
        tracks.points[sel] = points


def triangulation_angles(tracks: Tracks, poses: Poses) -> np.ndarray:
    """Per track, the largest angle (degrees) at its point between the ray to its first active camera and the
    rays to the others: a lower bound of the triangulation angle (within a factor 2), linear in the
    observations. 0 where undetermined."""
    obs = np.flatnonzero(tracks.active)
    out = np.zeros(tracks.num_tracks)
    if not len(obs):
        return out
    R, t = _pose_arrays(poses, tracks.image[obs])
    tid = tracks.track[obs]
    rays = tracks.points[tid] + np.einsum("kji,kj->ki", R, t)  # X - c with c = -R^T t
    first = np.searchsorted(tid, tid)  # observations are sorted by track
    angles = np.degrees(sphere.angle_between(rays, rays[first]))
    np.maximum.at(out, tid, np.nan_to_num(angles, nan=0.0))
    return out


def filter_tracks(tracks: Tracks, poses: Poses, max_error_deg: float, min_angle_deg: float,
                  complete: bool = True, retriangulate: bool | np.ndarray = False, refine: bool = False) -> dict:
    """Outlier removal: observations with an angular error above ``max_error_deg`` are deactivated (and,
    with ``complete``, inactive ones now below it are re-activated: track completion); tracks are then
    re-triangulated (those whose observations changed, undetermined ones, and ``retriangulate``: all
    (True) or a bool (T) mask; midpoint, plus the angular refinement with ``refine``), and points with a triangulation
    angle below ``min_angle_deg`` are dropped (NaN).
    Returns counts."""
    has_pose = np.isin(tracks.image, list(poses))
    errors = np.where(has_pose, 0.0, np.inf)
    errors[has_pose] = observation_errors_deg(_subset(tracks, has_pose), poses)
    finite = np.isfinite(errors)
    before = int(tracks.active.sum())
    previous = tracks.active.copy()
    good = finite & (errors <= max_error_deg)
    if complete:
        tracks.active = good | (tracks.active & ~finite & has_pose)
    else:
        tracks.active &= good | (~finite & has_pose)
    tracks.active &= has_pose
    changed = np.zeros(tracks.num_tracks, bool)
    changed[tracks.track[tracks.active != previous]] = True
    triangulate(tracks, poses, refine, changed | ~np.isfinite(tracks.points).all(axis=1) | retriangulate)
    angles = triangulation_angles(tracks, poses)
    weak = angles < min_angle_deg
    tracks.points[weak] = np.nan
    return {"observations_before": before, "observations": int(tracks.used().sum()),
            "points": int(tracks.valid_tracks().sum()), "low_angle_points": int((weak & np.isfinite(angles)).sum())}


def _subset(tracks: Tracks, mask: np.ndarray) -> Tracks:
    """A view of the observations in ``mask`` (points shared)."""
    return Tracks(tracks.track[mask], tracks.image[mask], tracks.keypoint[mask], tracks.bearing[mask],
                  tracks.active[mask], tracks.points)
