"""Resection of images the global stages left out (edm_sfm.sfm.resection) on a synthetic database."""

import math

import numpy as np

from edm_sfm.bench.sfm import SceneSpec, make_database
from edm_sfm.geometry.poses import camera_center
from edm_sfm.sfm.resection import centre_from_rays, resect_missing
from edm_sfm.sfm.tracks import build_tracks, filter_tracks, triangulate
from edm_sfm.sfm.view_graph import keep_nodes, load_view_graph
from edm_sfm.sphere import look_rotation


def _resect_first_image(tmp_path, shuffle: bool = False, keep: int | None = None, prior_error_deg: float | None = None):
    """The sample room's 10 panoramas modelled on their true poses without the first one, then resection of it:
    its pairs' matches shuffled first if ``shuffle`` (as a wrong pair's would be), cut to the first ``keep`` if
    given (a weakly matched doorway view), and given a rotation prior ``prior_error_deg`` off the truth if set."""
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
        if keep is not None and left_out in e:
            edge.matches = edge.matches[:keep]
    graph = load_view_graph(path)
    keep_nodes(graph, set(truth) - {left_out})
    poses = {i: p for i, p in truth.items() if i != left_out}
    tracks, _ = build_tracks(graph, set(poses))
    triangulate(tracks, poses)
    filter_tracks(tracks, poses, 1.0, 1.0)
    rotations = {}
    if prior_error_deg is not None:
        rotations[left_out] = look_rotation(math.radians(prior_error_deg)) @ truth[left_out][0]
    counts = resect_missing(path, full, graph, tracks, poses, rotations=rotations)
    return counts, left_out, poses, truth, graph, full


def test_an_image_left_out_is_posed_against_the_points_and_gets_its_pairs_back(tmp_path):
    """Its pose comes back within a few mm / hundredths of a degree and its verified pairs rejoin the graph."""
    counts, left_out, poses, truth, graph, full = _resect_first_image(tmp_path, shuffle=False)
    assert counts == {"tried": 1, "registered": 1, "from_crossing_baselines": 0, "from_camera_height": 0}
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


def test_an_averaged_rotation_lets_few_points_pose_an_image(tmp_path):
    """With 2 matches per pair (a handful of 2D-3D points in all) a free pose is refused (it needs 20 inliers);
    given rotation averaging's rotation 3° off, the pairs' rotations are tried and the centre alone is fitted:
    the image comes back within a few mm. A prior 170° off (a mirrored room) lets no candidate through."""
    results = {}
    for name, prior in (("free", None), ("prior", 3.0), ("mirrored", 170.0)):
        (tmp_path / name).mkdir()
        results[name] = _resect_first_image(tmp_path / name, keep=2, prior_error_deg=prior)
    assert results["free"][0]["tried"] == 1 and results["free"][0]["registered"] == 0
    assert results["mirrored"][0]["registered"] == 0
    counts, left_out, poses, truth, _, _ = results["prior"]
    assert counts["registered"] == 1
    assert np.linalg.norm(camera_center(*poses[left_out]) - camera_center(*truth[left_out])) < 0.005


def test_centre_from_rays_finds_the_centre_among_outliers():
    """A known rotation, 12 points the camera sees and 30 wrong ones: the centre to a micrometre, the mask exact."""
    rng = np.random.default_rng(3)
    R = look_rotation(0.7, 0.2, 0.1)
    centre = np.array([0.4, -0.2, 1.3])
    points = rng.uniform(-4, 4, (42, 3))
    rays = (points - centre) @ R.T
    rays[12:] = rng.normal(size=(30, 3))  # matches to the wrong points
    found, mask = centre_from_rays(rays / np.linalg.norm(rays, axis=1, keepdims=True), points, R, max_error_deg=0.5)
    assert np.linalg.norm(found - centre) < 1e-6
    assert mask[:12].all() and not mask[12:].any()


def test_an_image_without_tracks_is_placed_where_its_baselines_cross():
    """Three posed cameras and a fourth with no 2D-3D points: its verified pairs' baseline directions from the
    posed centres meet at its true centre; nearly parallel baselines or a pair that disagrees give no pose."""
    from edm_sfm.geometry.poses import pose_from_center, relative_motion
    from edm_sfm.sfm.resection import ResectionOptions, pose_from_directions
    from edm_sfm.sfm.view_graph import Edge, ViewGraph

    centres = {0: np.array([0.0, 0.0, 0.0]), 1: np.array([3.0, 0.1, 0.0]), 2: np.array([0.0, -0.1, 3.0]),
               3: np.array([1.8, 0.05, 2.2])}
    poses = {k: pose_from_center(look_rotation(0.7 * k, 0.02 * k, 0.0), c) for k, c in centres.items()}

    def graph(pairs):
        edges = {}
        for i, j in pairs:
            R, t = relative_motion(poses[i], poses[j])
            edges[(i, j)] = Edge(i, j, R, t / np.linalg.norm(t), np.zeros((0, 2), np.uint32))
        return ViewGraph({k: f"p{k}" for k in poses}, {k: (64, 32) for k in poses}, {}, edges)

    posed = {k: poses[k] for k in (0, 1, 2)}
    options = ResectionOptions()
    pose = pose_from_directions(3, graph([(0, 3), (1, 3), (2, 3)]), posed, poses[3][0], options)
    assert pose is not None and np.linalg.norm(camera_center(*pose) - centres[3]) < 1e-9
    # 0 and 2 see 3 from directions 56 degrees apart: enough; an angle under min_crossing_deg is not
    assert pose_from_directions(3, graph([(0, 3), (2, 3)]), posed, poses[3][0], options) is not None
    narrow = ResectionOptions(min_crossing_deg=80.0)
    assert pose_from_directions(3, graph([(0, 3), (2, 3)]), posed, poses[3][0], narrow) is None
    wrong = graph([(0, 3), (1, 3), (2, 3)])
    wrong.edges[(2, 3)].translation = -wrong.edges[(2, 3)].translation  # one pair says the opposite way
    assert pose_from_directions(3, wrong, posed, poses[3][0], options) is None
    assert pose_from_directions(3, graph([(0, 3), (1, 3)]), posed, None, options) is None  # no rotation
