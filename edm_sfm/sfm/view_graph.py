"""The view graph of a COLMAP database: verified pairs with our solver's relative poses, pruned.

An edge ``(i, j)`` (image ids, i < j as the database stores them) carries ``cam_j_from_cam_i`` (``x_j = R x_i + t``,
|t| = 1 or t = 0 for a pure rotation) and its inlier matches (keypoint indices, column 0 in image i).
Pruning: minimum support (inlier count), rotation-cycle consistency over triangles, then the largest connected
component.
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from edm_sfm.colmap.database import Config, ErpDatabase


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


TRIANGLE_NEIGHBOURS = 30  # third images of an edge's triangles: among each end's this many strongest neighbours


def _edge_codes(edges: list[tuple[int, int]], width: int) -> np.ndarray:
    return np.array([i * width + j for i, j in edges], np.int64).reshape(-1)


def triangles(graph: ViewGraph, max_neighbours: int | None = TRIANGLE_NEIGHBOURS) -> np.ndarray:
    """Triangles ``i < j < k`` (int64, (T, 3), sorted) of the graph: for each edge ``(i, j)``, every ``k`` joined
    to both that is among the ``max_neighbours`` strongest neighbours (most inliers) of ``i`` or of ``j``.

    Where no image has more neighbours than that (retrieval or sequential pairs, tours of up to 31 panoramas) these
    are all the triangles; on a denser graph (every pair of a large capture) each edge keeps at most
    ``2 * max_neighbours`` of them, so their number grows linearly with the edges instead of as edges^1.5.
    None: all triangles."""
    edges = sorted(graph.edges)
    if not edges:
        return np.zeros((0, 3), np.int64)
    width = max(max(e) for e in edges) + 1
    codes = _edge_codes(edges, width)
    adj = graph.neighbours()
    depth = max(len(v) for v in adj.values()) if max_neighbours is None else max_neighbours
    strongest = np.full((width, depth), -1, np.int64)  # each image's strongest neighbours, -1 padded
    for node, others in adj.items():
        ranked = sorted(others, key=lambda k: (-graph.edges[(min(node, k), max(node, k))].num_inliers, k))[:depth]
        strongest[node, :len(ranked)] = ranked
    ends = np.array(edges, np.int64)
    third = np.concatenate([strongest[ends[:, 0]], strongest[ends[:, 1]]], axis=1)  # (E, 2 depth) candidates
    tri = np.stack([np.repeat(ends[:, 0], third.shape[1]), np.repeat(ends[:, 1], third.shape[1]), third.ravel()], 1)
    tri = np.sort(tri[(tri[:, 2] >= 0) & (tri[:, 2] != tri[:, 0]) & (tri[:, 2] != tri[:, 1])], axis=1)
    unique = np.unique((tri[:, 0] * width + tri[:, 1]) * width + tri[:, 2])  # image ids < 2 million: no overflow
    tri = np.stack([unique // (width * width), unique // width % width, unique % width], axis=1)
    joined = np.ones(len(tri), bool)
    for a, b in ((0, 1), (1, 2), (0, 2)):  # the edge (i, j) is there; one of the others came from a neighbour list
        side = tri[:, a] * width + tri[:, b]
        at = np.minimum(np.searchsorted(codes, side), len(codes) - 1)
        joined &= codes[at] == side
    return tri[joined]


def loop_angles_deg(rotations: np.ndarray) -> np.ndarray:
    """Angles of loop rotations ``R_ik^T R_jk R_ij`` from ``rotations`` (T, 3, 3, 3): each triangle's ``R_ij``,
    ``R_jk``, ``R_ik`` (0 when the three relative rotations agree)."""
    loop = np.swapaxes(rotations[:, 2], 1, 2) @ rotations[:, 1] @ rotations[:, 0]
    sin = 0.5 * np.stack([loop[:, 2, 1] - loop[:, 1, 2], loop[:, 0, 2] - loop[:, 2, 0],
                          loop[:, 1, 0] - loop[:, 0, 1]], axis=1)
    return np.degrees(np.arctan2(np.linalg.norm(sin, axis=1), 0.5 * (np.trace(loop, axis1=1, axis2=2) - 1.0)))


def prune_by_cycles(graph: ViewGraph, max_error_deg: float = 3.0,
                    max_neighbours: int | None = TRIANGLE_NEIGHBOURS) -> list[tuple[int, int]]:
    """Remove edges for which most of their triangles are inconsistent (loop angle > ``max_error_deg``)
    and none is consistent, repeating while edges go. Edges in no triangle are kept. Returns removed edges.

    The triangles (:func:`triangles`) and their loop angles are computed once; removing an edge removes its
    triangles' votes from their other two edges."""
    tris = triangles(graph, max_neighbours)
    if not len(tris):
        return []
    edges = sorted(graph.edges)
    width = max(max(e) for e in edges) + 1
    codes = _edge_codes(edges, width)
    sides = np.stack([np.searchsorted(codes, tris[:, a] * width + tris[:, b]) for a, b in ((0, 1), (1, 2), (0, 2))],
                     axis=1)  # (T, 3) indices into edges: ij, jk, ik
    rotations = np.array([graph.edges[e].rotation for e in edges])
    consistent = loop_angles_deg(rotations[sides]) <= max_error_deg
    good = np.bincount(sides[consistent].ravel(), minlength=len(edges))
    bad = np.bincount(sides[~consistent].ravel(), minlength=len(edges))
    order = np.argsort(sides.ravel(), kind="stable")  # positions in sides.ravel(), grouped by edge
    starts = np.searchsorted(sides.ravel()[order], np.arange(len(edges) + 1))
    alive_edge, alive_tri = np.ones(len(edges), bool), np.ones(len(tris), bool)
    removed: list[tuple[int, int]] = []
    while True:
        drop = alive_edge & (bad > 0) & (good == 0)
        if not drop.any():  # second pass: edges that fail in clearly more triangles than they pass
            drop = alive_edge & (bad > 2 * good) & (bad >= 2)
        if not drop.any():
            graph.remove(removed)
            return removed
        # drop the worst offenders first: they spoil the triangles of their good neighbours
        margin = np.where(drop, bad - good, np.iinfo(np.int64).min)
        drop = np.flatnonzero(margin == margin.max())
        alive_edge[drop] = False
        removed += [edges[e] for e in drop]
        gone = np.unique(np.concatenate([order[starts[e]:starts[e + 1]] for e in drop]) // 3)
        gone = gone[alive_tri[gone]]
        alive_tri[gone] = False
        np.subtract.at(good, sides[gone[consistent[gone]]].ravel(), 1)
        np.subtract.at(bad, sides[gone[~consistent[gone]]].ravel(), 1)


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
