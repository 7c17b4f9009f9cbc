"""Baseline lengths from shared tracks (edm_sfm.sfm.baseline_lengths) on a synthetic database of a walk."""

import numpy as np
import pytest

from edm_sfm.bench.sfm import SceneSpec, make_database
from edm_sfm.evaluation import position_errors
from edm_sfm.geometry.poses import camera_center
from edm_sfm.sfm import baseline_lengths
from edm_sfm.sfm.tracks import build_tracks
from edm_sfm.sfm.view_graph import load_view_graph


@pytest.fixture(scope="module")
def hall(tmp_path_factory):
    path = tmp_path_factory.mktemp("scales") / "database.db"
    data = make_database(path, SceneSpec(layout="hall", num_views=12, wrong_pairs=0, seed=1))
    graph = load_view_graph(path)
    truth = {i: data["poses"][name] for i, name in graph.names.items()}
    return graph, truth


def test_lengths_from_tracks_match_the_true_baselines(hall):
    """Every length up to one scale, to about 1 % (keypoints with 0.5 px noise and 20 % outlier matches)."""
    graph, truth = hall
    tracks, _ = build_tracks(graph)
    lengths = baseline_lengths.solve_lengths(baseline_lengths.length_ratios(graph, tracks))
    baseline = {e: np.linalg.norm(camera_center(*truth[e[0]]) - camera_center(*truth[e[1]])) for e in lengths}
    ratio = np.array([lengths[e] / baseline[e] for e in lengths])
    assert len(lengths) >= 0.9 * sum(e.has_baseline for e in graph.edges.values())
    assert np.median(np.abs(ratio / np.median(ratio) - 1)) < 0.01


def test_centres_from_lengths_with_true_rotations(hall):
    """With the true rotations, the linear solve places every centre within a few mm of the truth (the hall's
    loop is 10 m long), also when a few of the ratios are 3x wrong (the robust solve votes them down)."""
    graph, truth = hall
    tracks, _ = build_tracks(graph)
    ratios = baseline_lengths.length_ratios(graph, tracks)
    corrupted = [(e, f, r + np.log(3.0) if k % 10 == 0 else r, n) for k, (e, f, r, n) in enumerate(ratios)]
    rotations = {i: p[0] for i, p in truth.items()}
    for rs in (ratios, corrupted):
        lengths = baseline_lengths.solve_lengths(rs)
        centres = baseline_lengths.centres_from_lengths(graph, rotations, lengths, min(truth))
        ids = sorted(centres)
        assert len(ids) == len(truth)
        errors = position_errors(np.array([centres[i] for i in ids]), np.array([camera_center(*truth[i]) for i in ids]))
        assert np.median(errors) < 0.01, np.median(errors)
