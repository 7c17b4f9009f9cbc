"""Resection of images the global stages left out (edm_sfm.sfm.resection) on a synthetic database."""

import numpy as np

from edm_sfm.bench.sfm import SceneSpec, make_database
from edm_sfm.evaluation import camera_center
from edm_sfm.sfm.resection import resect_missing
from edm_sfm.sfm.tracks import build_tracks, filter_tracks, triangulate
from edm_sfm.sfm.view_graph import keep_nodes, load_view_graph


def _resect_first_image(tmp_path, shuffle: bool):
    """The sample room's 10 panoramas modelled on their true poses without the first one, then resection of it
    (its pairs' matches shuffled first if ``shuffle``, as a wrong pair's would be)."""
    path = tmp_path / "database.db"
    data = make_database(path, SceneSpec(layout="sample", num_views=10, wrong_pairs=0, seed=2))
    full = load_view_graph(path)
    truth = {i: data["poses"][name] for i, name in full.names.items()}
    left_out = min(truth)
    rng = np.random.default_rng(0)
    for e, edge in full.edges.items():
        if shuffle and left_out in e:
            column = 0 if e[0] == left_out else 1
            edge.matches[:, column] = rng.permutation(edge.matches[:, column])
    graph = load_view_graph(path)
    keep_nodes(graph, set(truth) - {left_out})
    poses = {i: p for i, p in truth.items() if i != left_out}
    tracks, _ = build_tracks(graph, set(poses))
    triangulate(tracks, poses)
    filter_tracks(tracks, poses, 1.0, 1.0)
    counts = resect_missing(path, full, graph, tracks, poses)
    return counts, left_out, poses, truth, graph, full


def test_an_image_left_out_is_posed_against_the_points_and_gets_its_pairs_back(tmp_path):
    """Its pose comes back within a few mm / hundredths of a degree and its verified pairs rejoin the graph."""
    counts, left_out, poses, truth, graph, full = _resect_first_image(tmp_path, shuffle=False)
    assert counts == {"tried": 1, "registered": 1}
    R, t = poses[left_out]
    R_true, t_true = truth[left_out]
    assert np.linalg.norm(camera_center(R, t) - camera_center(R_true, t_true)) < 0.005
    assert np.degrees(np.arccos(np.clip((np.trace(R @ R_true.T) - 1) / 2, -1, 1))) < 0.05
    assert sum(left_out in e for e in graph.edges) == sum(left_out in e for e in full.edges)


def test_wrong_matches_do_not_pose_an_image(tmp_path):
    """With shuffled matches no pose fits the points: the image stays out, and so do its pairs."""
    counts, left_out, poses, _, graph, _ = _resect_first_image(tmp_path, shuffle=True)
    assert counts["registered"] == 0
    assert left_out not in poses and not any(left_out in e for e in graph.edges)
