"""View graph pruning, rotation averaging, translation recovery and tracks of the gtsam mapper (no database)."""

import numpy as np
import pytest

from edm_sfm.errors import InputError
from edm_sfm.geometry import rotation_angle_deg, rotation_from_axis_angle
from edm_sfm.sfm.metric_scale import parse_scale_from
from edm_sfm.sfm.rotations import average_rotations, chordal_rotations
from edm_sfm.sfm.tracks import build_tracks
from edm_sfm.sfm.translations import mfas_outliers, recover_positions, world_directions
from edm_sfm.sfm.view_graph import (Edge, ViewGraph, connected_sets, largest_component, largest_set, prune_by_cycles,
                                    reachable, solvable_component, triangles)


def _random_poses(n, rng):
    rotations = rotation_from_axis_angle(rng.normal(0, 1.0, (n, 3)))
    centres = rng.uniform(-3, 3, (n, 3))
    return list(rotations), list(centres)


def _graph(rotations, centres, pairs, rng, noise_deg=0.2):
    graph = ViewGraph(names={i: f"im{i}" for i in range(len(rotations))},
                      sizes={i: (200, 100) for i in range(len(rotations))},
                      keypoints={i: np.zeros((0, 2)) for i in range(len(rotations))})
    for i, j in pairs:
        R = rotations[j] @ rotations[i].T
        R = rotation_from_axis_angle(rng.normal(0, np.radians(noise_deg), 3)) @ R
        t = rotations[j] @ (centres[i] - centres[j])
        graph.edges[(i, j)] = Edge(i, j, R, t / np.linalg.norm(t), np.zeros((50, 2), np.uint32))
    return graph


def _aligned_rotation_errors(estimated, truth):
    """Errors after removing the global gauge (estimated_i = truth_i @ G)."""
    ids = sorted(estimated)
    gauge = truth[ids[0]].T @ estimated[ids[0]]
    return [rotation_angle_deg(estimated[i], truth[i] @ gauge) for i in ids]


@pytest.fixture
def ring():
    rng = np.random.default_rng(3)
    rotations, centres = _random_poses(12, rng)
    pairs = [(i, j) for i in range(12) for j in range(i + 1, 12) if j - i <= 3]
    return rotations, centres, pairs, rng


def test_cycle_pruning_removes_the_corrupted_edges(ring):
    rotations, centres, pairs, rng = ring
    graph = _graph(rotations, centres, pairs, rng)
    bad = [(2, 4), (7, 9)]
    for e in bad:
        graph.edges[e].rotation = rotation_from_axis_angle(np.array([0.0, 1.2, 0.3])) @ graph.edges[e].rotation
    removed = prune_by_cycles(graph, max_error_deg=3.0)
    assert sorted(removed) == bad
    assert len(graph.edges) == len(pairs) - 2


def test_triangles_of_a_dense_graph_are_capped_linearly_and_still_find_the_outliers():
    """Every pair of 40 images (780 edges, 9880 triangles): with each image's 5 strongest neighbours as third
    images an edge keeps at most 10 triangles, yet every corrupted edge is still found and no good one dropped;
    with no cap (or a cap above the degree) they are all the triangles."""
    rng = np.random.default_rng(7)
    rotations, centres = _random_poses(40, rng)
    pairs = [(i, j) for i in range(40) for j in range(i + 1, 40)]
    graph = _graph(rotations, centres, pairs, rng)
    for (i, j), edge in graph.edges.items():
        edge.matches = np.zeros((20 + (i * 7 + j * 3) % 50, 2), np.uint32)  # unequal strengths
    assert len(triangles(graph, None)) == len(triangles(graph, 39)) == 40 * 39 * 38 // 6
    capped = triangles(graph, 5)
    assert len(capped) <= 2 * 5 * len(pairs) and (capped[:, 0] < capped[:, 1]).all()
    assert (capped[:, 1] < capped[:, 2]).all() and len(np.unique(capped, axis=0)) == len(capped)
    bad = pairs[::37]
    for e in bad:
        graph.edges[e].rotation = rotation_from_axis_angle(np.array([0.4, -0.9, 0.2])) @ graph.edges[e].rotation
    removed = prune_by_cycles(graph, max_error_deg=3.0, max_neighbours=5)
    assert sorted(removed) == sorted(bad) and len(graph.edges) == len(pairs) - len(bad)


def test_rotation_averaging_matches_truth_and_drops_outliers(ring):
    rotations, centres, pairs, rng = ring
    graph = _graph(rotations, centres, pairs, rng, noise_deg=0.3)
    graph.edges[(3, 5)].rotation = rotation_from_axis_angle(np.array([0.5, 0.0, 0.0])) @ graph.edges[(3, 5)].rotation
    estimated, stats = average_rotations(graph, max_residual_deg=5.0)
    assert len(estimated) == 12
    assert max(_aligned_rotation_errors(estimated, rotations)) < 1.0
    assert stats["removed_rotation_outliers"] >= 1 and (3, 5) not in graph.edges


def test_chordal_initialisation_is_exact_without_noise_and_robust_after_refinement(ring, monkeypatch):
    rotations, centres, pairs, rng = ring
    exact = chordal_rotations(_graph(rotations, centres, pairs, rng, noise_deg=0.0))
    assert max(_aligned_rotation_errors(exact, rotations)) < 1e-6
    assert all(abs(np.linalg.det(r) - 1) < 1e-9 for r in exact.values())
    # when Shonan cannot certify (outliers), the chordal start + robust refinement still finds the truth
    import edm_sfm.sfm.rotations as rot

    def no_shonan(graph):
        raise RuntimeError("Shonan::run did not converge for given max_p")

    monkeypatch.setattr(rot, "shonan_rotations", no_shonan)
    graph = _graph(rotations, centres, pairs, rng, noise_deg=0.3)
    graph.edges[(3, 5)].rotation = rotation_from_axis_angle(np.array([0.0, np.pi, 0.0])) @ graph.edges[(3, 5)].rotation
    estimated, stats = average_rotations(graph, max_residual_deg=5.0)
    assert stats["initialisation"] == "chordal" and (3, 5) not in graph.edges
    assert max(_aligned_rotation_errors(estimated, rotations)) < 1.0


def test_translation_recovery_and_mfas(ring):
    rotations, centres, _, rng = ring
    pairs = [(i, j) for i in range(12) for j in range(i + 1, 12)]  # dense: a flipped direction is detectable
    graph = _graph(rotations, centres, pairs, rng, noise_deg=0.0)
    # flip the longest baseline: MFAS sees it in every ordering (a short one can hide between neighbours)
    flipped = max(pairs, key=lambda e: np.linalg.norm(centres[e[0]] - centres[e[1]]))
    graph.edges[flipped].translation = -graph.edges[flipped].translation
    truth = {i: rotations[i] for i in range(12)}
    index = {i: i for i in range(12)}
    assert flipped in mfas_outliers(world_directions(graph, truth), index)
    positions, stats = recover_positions(graph, truth)
    assert stats["mfas_outliers"] >= 1 and flipped not in graph.edges
    est = np.array([positions[i] for i in range(12)])
    ref = np.array(centres)
    from edm_sfm.evaluation import position_errors

    assert np.median(position_errors(est, ref)) < 0.05


def test_largest_component():
    graph = ViewGraph({}, {}, {})
    for e in [(0, 1), (1, 2), (5, 6)]:
        graph.edges[e] = Edge(*e, np.eye(3), np.array([1.0, 0, 0]), np.zeros((0, 2), np.uint32))
    assert largest_component(graph) == {0, 1, 2}


def test_connected_sets_largest_first_then_by_smallest_node():
    adj = {(9, 9): {(7, 7)}, (7, 7): {(9, 9)}, (1, 2): {(3, 4)}, (3, 4): {(1, 2)}, (0, 5): set(),
           (2, 8): {(4, 4), (6, 6)}, (4, 4): {(2, 8)}, (6, 6): {(2, 8)}}
    assert connected_sets(adj) == [{(2, 8), (4, 4), (6, 6)}, {(1, 2), (3, 4)}, {(7, 7), (9, 9)}, {(0, 5)}]
    assert largest_set(adj) == {(2, 8), (4, 4), (6, 6)} and reachable(adj, (9, 9)) == {(7, 7), (9, 9)}
    assert connected_sets({}) == [] and largest_set({}) == set() and reachable({}, 3) == {3}


def test_tracks_union_find_splits_conflicts():
    kps = {i: np.array([[10.0, 10.0], [50.0, 50.0], [90.0, 40.0]]) for i in range(3)}
    graph = ViewGraph({i: str(i) for i in range(3)}, {i: (200, 100) for i in range(3)}, kps)
    graph.edges[(0, 1)] = Edge(0, 1, np.eye(3), np.zeros(3), np.array([[0, 0], [1, 1]], np.uint32))
    graph.edges[(1, 2)] = Edge(1, 2, np.eye(3), np.zeros(3), np.array([[0, 0], [1, 2]], np.uint32))
    # keypoints 0 of every image form a track; 1@0-1@1-2@2 is a track; add 2@2 - 0@0? no: make a conflict
    graph.edges[(0, 2)] = Edge(0, 2, np.eye(3), np.zeros(3), np.array([[2, 2]], np.uint32))
    tracks, stats = build_tracks(graph)
    # {0@0, 0@1, 0@2} is consistent; {1@0, 1@1, 2@2, 2@0} holds two keypoints of image 0: it is split, the
    # match of the weakest pair (0, 2) giving way -> {1@0, 1@1, 2@2}, and 2@0 alone (no track)
    assert tracks.num_tracks == 2 and stats["conflicting_components_split"] == 1
    found = {tuple(sorted(zip(tracks.image[tracks.track == k].tolist(), tracks.keypoint[tracks.track == k].tolist())))
             for k in range(2)}
    assert found == {((0, 0), (1, 0), (2, 0)), ((0, 1), (1, 1), (2, 2))}
    assert np.allclose(np.linalg.norm(tracks.bearing, axis=1), 1.0)


@pytest.mark.parametrize("text", ["camera-height", "height=1.6", "camera-height=-1", "camera-height=abc",
                                  "distance=a.jpg,2.0", "distance=a.jpg,b.jpg,0"])
def test_parse_scale_from_rejects_bad_text(text):
    with pytest.raises(InputError):
        parse_scale_from(text)


def test_parse_scale_from():
    assert parse_scale_from(None).kind == "baseline"
    s = parse_scale_from("camera-height=1.6")
    assert (s.kind, s.value) == ("camera-height", 1.6)
    s = parse_scale_from("distance=a,b.jpg,b.jpg,2.5")
    assert (s.kind, s.names, s.value) == ("distance", ("a,b.jpg", "b.jpg"), 2.5)


def test_gnc_pose_graph_ignores_wrong_edges_that_pull_huber_off(ring):
    """Ring graph with true edge lengths, noisy starting centres and three edges whose relative pose is wrong
    (turned 40°, direction flipped): GNC (truncated least squares) puts every centre back within 6 cm (the ring
    spans 6 m); Huber still gives the wrong edges some weight and is pulled further off."""
    from edm_sfm.sfm.translations import pose_graph

    rotations, centres, pairs, rng = ring
    graph = _graph(rotations, centres, pairs, rng, noise_deg=0.1)
    for e in [(1, 3), (5, 6), (8, 11)]:
        graph.edges[e].rotation = rotation_from_axis_angle(np.array([0.0, 0.7, 0.0])) @ graph.edges[e].rotation
        graph.edges[e].translation = -graph.edges[e].translation
    lengths = {e: float(np.linalg.norm(centres[e[0]] - centres[e[1]])) for e in pairs}
    start = {i: c + (rng.normal(0, 0.3, 3) if i else 0.0) for i, c in enumerate(centres)}
    worst = {}
    for loss in ("huber", "gnc"):
        _, c = pose_graph(graph, dict(enumerate(rotations)), start, lengths, robust=loss)
        worst[loss] = max(np.linalg.norm(c[i] - centres[i]) for i in range(12))
    assert worst["gnc"] < 0.06 and worst["huber"] > 2 * worst["gnc"], worst
    with pytest.raises(ValueError, match="huber or gnc"):
        pose_graph(graph, dict(enumerate(rotations)), start, lengths, robust="tls")


def test_the_mapped_group_is_the_largest_that_can_be_positioned():
    """Two unconnected groups: four panoramas joined only by pure rotations, three with baselines. The three are
    mapped (the four give no positions); without baselines anywhere the largest group is kept."""
    def edge(i, j, t):
        return Edge(i, j, np.eye(3), np.asarray(t, float), np.zeros((0, 2), np.uint32))

    graph = ViewGraph({i: str(i) for i in range(7)}, {i: (200, 100) for i in range(7)}, {})
    for i, j in ((0, 1), (1, 2), (2, 3)):
        graph.edges[(i, j)] = edge(i, j, [0, 0, 0])
    for i, j in ((4, 5), (5, 6)):
        graph.edges[(i, j)] = edge(i, j, [1, 0, 0])
    assert solvable_component(graph) == ({4, 5, 6}, 2)
    for key in [(4, 5), (5, 6)]:
        graph.edges[key] = edge(*key, [0, 0, 0])
    assert solvable_component(graph) == ({0, 1, 2, 3}, 2)
