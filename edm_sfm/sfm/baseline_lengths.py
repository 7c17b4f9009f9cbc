"""Baseline lengths from shared tracks, independent of any global model, and camera centres from them.

Two-view geometry gives each edge a direction but no length. Where two edges ``e`` and ``f`` meet at image ``a``
and see the same track, the track's distance from camera ``a`` is one number: ``L_e d_a^e = L_f d_a^f`` with
``d_a^e`` the depth along ``a``'s ray triangulated with a unit baseline on edge ``e``. So every such meeting
gives ``log L_e - log L_f`` (the median over the shared tracks), and a least-squares solve over all of them
gives every length up to one global scale. Then the centres follow linearly: ``c_i - c_j = L_ij R_j^T t_ij``.

Unlike translation averaging from directions alone, this is well posed along a walk, where consecutive
baselines are nearly collinear and directions cannot tell a short step from a long one; and unlike lengths read
off a global model, it does not inherit that model's errors.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from edm_sfm import sphere
from edm_sfm.geometry import triangulate_midpoint
from edm_sfm.sfm.tracks import Tracks, keypoint_tracks
from edm_sfm.sfm.view_graph import ViewGraph, largest_set, reachable

Edge = tuple[int, int]


def _least_squares(a: sparse.csr_matrix, b: np.ndarray) -> np.ndarray:
    """argmin |a x - b| by the normal equations (a has full column rank here: a connected graph with a gauge)."""
    return np.atleast_1d(spsolve((a.T @ a).tocsc(), a.T @ b))


def unit_depths(graph: ViewGraph, tracks: Tracks, min_angle_deg: float = 2.0) -> dict[int, dict[Edge, tuple]]:
    """Per image ``a``, per baseline edge at ``a``: (track ids, depths from ``a``) of the edge's inlier matches
    triangulated with a unit baseline; only points in front of both cameras, seen under ``min_angle_deg`` or more."""
    track_of = keypoint_tracks(tracks, graph.keypoints)
    out: dict[int, dict[Edge, tuple]] = defaultdict(dict)
    min_cos = np.cos(np.radians(min_angle_deg))
    for (i, j), edge in graph.edges.items():
        if not edge.has_baseline:
            continue
        kp_i, kp_j = edge.matches[:, 0].astype(np.int64), edge.matches[:, 1].astype(np.int64)
        b_i = sphere.pixel_to_bearing(graph.keypoints[i][kp_i], *graph.sizes[i])
        b_j = sphere.pixel_to_bearing(graph.keypoints[j][kp_j], *graph.sizes[j])
        _, depth_i, depth_j = triangulate_midpoint(b_i, b_j, edge.rotation, edge.translation)
        cos_angle = np.einsum("ij,ij->i", b_i, b_j @ edge.rotation)  # both rays in i's frame
        ok = (depth_i > 0) & (depth_j > 0) & (cos_angle < min_cos) & (track_of[i][kp_i] >= 0)
        out[i][(i, j)] = (track_of[i][kp_i[ok]], depth_i[ok])
        out[j][(i, j)] = (track_of[j][kp_j[ok]], depth_j[ok])
    return out


def length_ratios(graph: ViewGraph, tracks: Tracks, min_points: int = 10,
                  partners: int = 8) -> list[tuple[Edge, Edge, float, int]]:
    """``(e, f, log L_e - log L_f, shared tracks)`` for two baseline edges meeting at an image and sharing at
    least ``min_points`` tracks there. At each image the edges are sorted by support and each is paired with the
    ``partners`` next ones (so the count grows with the edges, not with their square)."""
    out = []
    for a, edges in unit_depths(graph, tracks).items():
        names = sorted(edges, key=lambda e: -len(edges[e][0]))
        for x, e in enumerate(names):
            tracks_e, depth_e = edges[e]
            for f in names[x + 1:x + 1 + partners]:
                tracks_f, depth_f = edges[f]
                common, ie, jf = np.intersect1d(tracks_e, tracks_f, return_indices=True)
                if len(common) < min_points:
                    continue
                out.append((e, f, float(np.median(np.log(depth_f[jf]) - np.log(depth_e[ie]))), len(common)))
    return out


def solve_lengths(ratios: list[tuple[Edge, Edge, float, int]], iterations: int = 5,
                  scale: float = 0.1) -> dict[Edge, float]:
    """Edge lengths (median 1) from the ratios: robust least squares in log length (IRLS with a Huber weight of
    ``scale``), on the largest connected set of edges; each ratio weighted by the square root of its support."""
    if not ratios:
        return {}
    adj: dict[Edge, set[Edge]] = defaultdict(set)
    for e, f, _, _ in ratios:
        adj[e].add(f)
        adj[f].add(e)
    edges = sorted(largest_set(adj))
    index = {e: k for k, e in enumerate(edges)}
    rows = [(index[e], index[f], r, np.sqrt(n)) for e, f, r, n in ratios if e in index and f in index]
    p, q = np.array([r[0] for r in rows] + [0]), np.array([r[1] for r in rows] + [0])
    b = np.array([r[2] for r in rows] + [0.0])
    k = np.arange(len(rows) + 1)
    plus, minus = np.ones(len(k)), -np.ones(len(k))
    minus[-1] = 0.0  # the last row is the gauge x_0 = 0 (re-normalised below)
    a = sparse.csr_matrix((np.r_[plus, minus], (np.r_[k, k], np.r_[p, q])), shape=(len(k), len(edges)))
    support = np.array([r[3] for r in rows] + [1.0])
    weights = support.copy()
    for _ in range(iterations):
        x = _least_squares(sparse.diags(weights) @ a, b * weights)
        residual = np.abs(a @ x - b)
        weights = support * np.minimum(1.0, scale / np.maximum(residual, 1e-12))
        weights[-1] = 1.0
    x -= np.median(x)
    return {e: float(np.exp(x[k])) for e, k in index.items()}


def centres_from_lengths(graph: ViewGraph, rotations: dict[int, np.ndarray], lengths: dict[Edge, float],
                         fixed: int) -> dict[int, np.ndarray]:
    """Camera centres by linear least squares on ``c_i - c_j = L_ij R_j^T t_ij`` over the edges with a length,
    ``fixed`` at the origin; only the nodes those edges connect to ``fixed``."""
    adj: dict[int, set[int]] = defaultdict(set)
    for i, j in lengths:
        if i in rotations and j in rotations:
            adj[i].add(j)
            adj[j].add(i)
    nodes = reachable(adj, fixed)
    order = sorted(nodes - {fixed})
    if not order:
        return {fixed: np.zeros(3)}
    index = {n: k for k, n in enumerate(order)}
    used = [(e, L) for e, L in lengths.items() if e[0] in nodes and e[1] in nodes]
    rows, cols, vals = [], [], []
    b = np.zeros(3 * len(used))
    for k, ((i, j), length) in enumerate(used):
        for node, sign in ((i, 1.0), (j, -1.0)):
            if node in index:
                rows += [3 * k, 3 * k + 1, 3 * k + 2]
                cols += [3 * index[node], 3 * index[node] + 1, 3 * index[node] + 2]
                vals += [sign] * 3
        b[3 * k:3 * k + 3] = length * rotations[j].T @ graph.edges[(i, j)].translation
    a = sparse.csr_matrix((vals, (rows, cols)), shape=(len(b), 3 * len(order)))
    x = _least_squares(a, b).reshape(-1, 3)
    return {fixed: np.zeros(3), **{n: x[index[n]] for n in order}}
