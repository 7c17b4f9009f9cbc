"""The view graph of a COLMAP database: verified pairs with our solver's relative poses, pruned.

An edge ``(i, j)`` (image ids, i < j as the database stores them) carries ``cam_j_from_cam_i`` (``x_j = R x_i + t``,
|t| = 1 or t = 0 for a pure rotation) and its inlier matches (keypoint indices, column 0 in image i).
Pruning: minimum support (inlier count), rotation-cycle consistency over triangles, then the largest connected
component.
"""

from __future__ import annotations

import itertools
import os
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from edm_sfm.colmap.database import Config, ErpDatabase
from edm_sfm.geometry import rotation_angle_deg


@dataclass
class Edge:
    """A verified pair ``i -> j``: ``x_j = rotation @ x_i + translation``."""

    i: int
    j: int
    rotation: np.ndarray
    translation: np.ndarray  # unit, or zeros for a pure rotation (PANORAMIC)
    matches: np.ndarray  # uint32 (M, 2) inlier keypoint indices

    @property
    def has_baseline(self) -> bool:
        return bool(np.linalg.norm(self.translation) > 0.5)

    @property
    def num_inliers(self) -> int:
        return len(self.matches)


@dataclass
class ViewGraph:
    """Images (id -> name, size, keypoints) and verified edges keyed by ``(i, j)`` with i < j."""

    names: dict[int, str]
    sizes: dict[int, tuple[int, int]]
    keypoints: dict[int, np.ndarray]
    edges: dict[tuple[int, int], Edge] = field(default_factory=dict)

    def nodes(self) -> set[int]:
        return {k for e in self.edges for k in e}

    def neighbours(self) -> dict[int, set[int]]:
        adj: dict[int, set[int]] = defaultdict(set)
        for i, j in self.edges:
            adj[i].add(j)
            adj[j].add(i)
        return adj

    def relative_rotation(self, i: int, j: int) -> np.ndarray:
        """``R_j R_i^T`` from the edge in either order."""
        if (i, j) in self.edges:
            return self.edges[(i, j)].rotation
        return self.edges[(j, i)].rotation.T

    def remove(self, pairs) -> None:
        for pair in pairs:
            self.edges.pop(tuple(pair), None)


def load_view_graph(database_path: str | os.PathLike, min_inliers: int = 15) -> ViewGraph:
    """All pairs with a pose (CALIBRATED or PANORAMIC) and at least ``min_inliers`` inlier matches."""
    with ErpDatabase(database_path) as db:
        ids = db.image_ids()
        sizes = db.image_sizes()
        graph = ViewGraph(names={v: k for k, v in ids.items()}, sizes=sizes,
                          keypoints={i: db.keypoints(i).astype(np.float64) for i in ids.values()})
        for i, j in db.pairs(include_empty=False):
            geometry = db.read_two_view_geometry(i, j)
            if geometry is None or not geometry.has_pose:
                continue
            if int(geometry.config) not in (int(Config.CALIBRATED), int(Config.PANORAMIC)):
                continue
            matches = geometry.inlier_matches
            if matches is None or len(matches) < min_inliers:
                continue
            t = np.zeros(3) if int(geometry.config) == int(Config.PANORAMIC) else np.asarray(geometry.translation)
            norm = np.linalg.norm(t)
            graph.edges[(i, j)] = Edge(i, j, np.asarray(geometry.rotation), t / norm if norm > 0 else t, matches)
    return graph


def triangles(graph: ViewGraph) -> list[tuple[int, int, int]]:
    """All triangles ``i < j < k`` of the graph."""
    adj = graph.neighbours()
    out = []
    for i, j in graph.edges:
        for k in adj[i] & adj[j]:
            if k > j:
                out.append((i, j, k))
    return out


def cycle_error_deg(graph: ViewGraph, tri: tuple[int, int, int]) -> float:
    """Angle of the loop rotation ``R_ki R_jk R_ij`` (0 when the three relative rotations agree)."""
    i, j, k = tri
    loop = graph.relative_rotation(k, i) @ graph.relative_rotation(j, k) @ graph.relative_rotation(i, j)
    return rotation_angle_deg(np.eye(3), loop)


def prune_by_cycles(graph: ViewGraph, max_error_deg: float = 3.0) -> list[tuple[int, int]]:
    """Remove edges for which most of their triangles are inconsistent (loop angle > ``max_error_deg``)
    and none is consistent, repeating while edges go. Edges in no triangle are kept. Returns removed edges."""
    removed: list[tuple[int, int]] = []
    while True:
        good: dict[tuple[int, int], int] = defaultdict(int)
        bad: dict[tuple[int, int], int] = defaultdict(int)
        for tri in triangles(graph):
            target = good if cycle_error_deg(graph, tri) <= max_error_deg else bad
            for a, b in itertools.combinations(tri, 2):
                target[(a, b)] += 1
        drop = [e for e in graph.edges if bad[e] > 0 and good[e] == 0]
        if not drop:
            # second pass: edges that fail in clearly more triangles than they pass
            drop = [e for e in graph.edges if bad[e] > 2 * good[e] and bad[e] >= 2]
        if not drop:
            return removed
        # drop the worst offenders first: they spoil the triangles of their good neighbours
        worst = max(bad[e] - good[e] for e in drop)
        drop = [e for e in drop if bad[e] - good[e] == worst]
        graph.remove(drop)
        removed += drop


def connected_sets(adj: Mapping) -> list[set]:
    """The connected sets of nodes of a symmetric adjacency map (node -> neighbours; any sortable nodes), largest
    first (ties: the one holding the smallest node first)."""
    nodes = sorted(set(adj).union(*adj.values()))
    if not nodes:
        return []
    index = {n: k for k, n in enumerate(nodes)}
    ends = np.array([(index[a], index[b]) for a, near in adj.items() for b in near], np.int64).reshape(-1, 2)
    matrix = sparse.coo_matrix((np.ones(len(ends)), (ends[:, 0], ends[:, 1])), shape=(len(nodes), len(nodes)))
    _, labels = connected_components(matrix, directed=False)
    found: dict[int, set] = defaultdict(set)
    for node, label in zip(nodes, labels):
        found[int(label)].add(node)
    return sorted(found.values(), key=lambda c: (-len(c), min(c)))


def reachable(adj: Mapping, start) -> set:
    """The nodes connected to ``start`` in a symmetric adjacency map (``start`` included)."""
    return next((c for c in connected_sets(adj) if start in c), {start})


def largest_component(graph: ViewGraph) -> set[int]:
    """Image ids of the largest connected component (ties: the one with the smallest id)."""
    return largest_set(graph.neighbours())


def components(graph: ViewGraph) -> list[set[int]]:
    """The connected components, largest first (ties: the one holding the smallest id first)."""
    return connected_sets(graph.neighbours())


def solvable_component(graph: ViewGraph) -> tuple[set[int], int]:
    """(the largest component with a pair that has a baseline, or else the largest; how many components there
    are): a larger group of pure rotations can give no positions, a smaller group with baselines can."""
    found = components(graph)
    with_baseline = [c for c in found if any(e.has_baseline for (i, j), e in graph.edges.items() if i in c)]
    return ((with_baseline or found or [set()])[0], len(found))


def largest_set(adj: Mapping) -> set:
    """The largest connected set of nodes of a symmetric adjacency map (ties: the one holding the smallest node)."""
    return next(iter(connected_sets(adj)), set())


def keep_nodes(graph: ViewGraph, nodes: set[int]) -> None:
    """Drop every edge with an end outside ``nodes``."""
    graph.remove([e for e in graph.edges if e[0] not in nodes or e[1] not in nodes])
