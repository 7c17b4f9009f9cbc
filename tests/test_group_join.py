"""Joining groups of panoramas through failed pairs that agree (edm_sfm.sfm.group_join) on real databases, the
failed pairs' matches kept for it (edm_sfm.sfm.weak_pairs), and the verifier's weak verdict
(edm_sfm.geometry.verify)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edm_sfm import sphere
from edm_sfm.colmap import KeypointQuantizer
from edm_sfm.colmap.database import ErpDatabase, PairGeometry
from edm_sfm.geometry import rotation_angle_deg, rotation_from_axis_angle
from edm_sfm.geometry.verify import VerifyOptions, verify_matches
from edm_sfm.matching import load_matcher
from edm_sfm.matching.base import Matches
from edm_sfm.sfm import weak_pairs
from edm_sfm.sfm.group_join import JoinOptions, join_groups, solve_candidate
from edm_sfm.sfm.pair_work import verify
from edm_sfm.sfm.pipeline import _store
from edm_sfm.sfm.view_graph import components, load_view_graph

# two rooms (A: 0-3, B: 4-6) and a panorama (7) in a third, camera-from-world rotations mostly yaw
CENTRES = np.array([[0.0, 0, 0], [2.0, 0, 0.5], [1.0, 0.1, 2.0], [2.5, 0, 2.5],
                    [5.0, 0, 0.5], [7.0, 0.1, 1.0], [6.0, 0, 3.0], [3.0, 0, -4.0]])
YAWS = [0, 30, -20, 90, 45, 160, -100, 10]
ROTATIONS = [rotation_from_axis_angle([0.01 * k, math.radians(y), -0.005 * k]) for k, y in enumerate(YAWS)]
GROUPS = [[0, 1, 2, 3], [4, 5, 6]]
_MATCHES = np.stack([np.arange(40), np.arange(40)], axis=1).astype(np.uint32)


def _gravity(k: int) -> np.ndarray:
    """Camera k's gravity in its own frame (the world's down is +y)."""
    return ROTATIONS[k] @ np.array([0.0, 1.0, 0.0])


def _relative(i: int, j: int, turn_deg: float = 0.0, direction_error_deg: float = 0.0, seed: int = 0,
              lift_deg: float = 0.0):
    """``cam_j_from_cam_i`` of the true poses, its rotation turned by ``turn_deg`` about a random axis and its
    baseline turned by ``direction_error_deg`` about the vertical (it stays level) and by ``lift_deg`` up."""
    rng = np.random.default_rng(seed)
    R = ROTATIONS[j] @ ROTATIONS[i].T
    t = ROTATIONS[j] @ (CENTRES[i] - CENTRES[j])
    t /= np.linalg.norm(t)
    if turn_deg:
        axis = rng.normal(size=3)
        R = rotation_from_axis_angle(axis / np.linalg.norm(axis) * math.radians(turn_deg)) @ R
    if direction_error_deg:
        t = rotation_from_axis_angle(_gravity(j) * math.radians(direction_error_deg)) @ t
    if lift_deg:
        axis = np.cross(t, _gravity(j))
        t = rotation_from_axis_angle(axis / np.linalg.norm(axis) * math.radians(lift_deg)) @ t
    return R, t


def _matches(R: np.ndarray, t: np.ndarray, rng, n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Pixel matches (400x200) of ``n`` points seen by two cameras with ``x_b = R x_a + t``: exact for that motion,
    whatever the truth (a wrong motion gives a pair whose matches fit a wrong pose)."""
    directions = rng.normal(size=(n, 3))
    directions[:, 1] *= 0.3  # away from the poles
    points_a = directions / np.linalg.norm(directions, axis=1, keepdims=True) * rng.uniform(2.0, 4.0, (n, 1))
    points_b = points_a @ R.T + 1.5 * t
    return (sphere.bearing_to_pixel(points_a / np.linalg.norm(points_a, axis=1, keepdims=True), 400, 200),
            sphere.bearing_to_pixel(points_b / np.linalg.norm(points_b, axis=1, keepdims=True), 400, 200))


def _database(path, weak: list[tuple]) -> str:
    """Verified pairs within each room (the true poses), and failed pairs (i, j, rotation error, direction
    error[, lift]) whose matches fit that wrong motion, kept as weak-pair files with the true gravity."""
    rng = np.random.default_rng(1)
    with ErpDatabase(path) as db:
        ids = [db.add_image(f"{k}.jpg", 400, 200) for k in range(len(CENTRES))]
        for i in ids:
            db.set_keypoints(i, rng.uniform([0, 0], [400, 200], (100, 2)).astype(np.float32))
        for group in GROUPS:
            for a in group:
                for b in group:
                    if a < b:
                        R, t = _relative(a, b)
                        db.write_pair(ids[a], ids[b], _MATCHES, PairGeometry.from_pose("ok", R, t, _MATCHES))
        for a, b in ((a, b) for a in range(8) for b in range(a + 1, 8)):
            if not db.has_pair(ids[a], ids[b]):
                db.write_pair(ids[a], ids[b], np.zeros((0, 2), np.uint32))
    folder = weak_pairs.folder_of(path)
    for k, (a, b, turn, off, *lift) in enumerate(weak):
        points_a, points_b = _matches(*_relative(a, b, turn, off, k, *lift), rng)
        weak_pairs.save(folder, weak_pairs.WeakPair(ids[a], ids[b], f"{a}.jpg", f"{b}.jpg", points_a, points_b,
                                                    np.ones(len(points_a)), _gravity(a), _gravity(b), 1.8))
    return str(path)


def _groups(path) -> list[list[str]]:
    graph = load_view_graph(path)
    return sorted(sorted(graph.names[n] for n in c) for c in components(graph))


def test_agreeing_weak_pairs_join_the_groups_and_wrong_ones_stay_out(tmp_path):
    right = [(0, 4, 0.5, 1.0), (2, 6, 0.8, 1.5), (3, 5, 0.3, 0.5), (1, 5, 0.4, 1.0), (3, 6, 0.5, 1.0)]
    wrong = [(1, 4, 0.5, 60.0), (1, 6, 1.0, 100.0), (2, 4, 40.0, 0.0)]  # baselines off, one rotation off
    path = _database(tmp_path / "database.db", right + wrong)
    stats = join_groups(path)
    assert stats["pairs_joined"] == 5 and stats["groups_before"] == 3 and stats["groups_after"] == 2
    assert _groups(path) == [[f"{k}.jpg" for k in range(7)]]  # 7 has no weak pair: alone
    with ErpDatabase(path) as db:
        for k, (a, b, *_) in enumerate(right):  # verified now, with the motion their matches fit
            geometry = db.read_two_view_geometry(a + 1, b + 1)
            assert geometry.has_pose and len(geometry.inlier_matches) >= 50
            assert rotation_angle_deg(geometry.rotation, _relative(a, b, right[k][2], seed=k)[0]) < 0.5
        for a, b, *_ in wrong:
            assert db.read_two_view_geometry(a + 1, b + 1) is None
    assert join_groups(path)["pairs_joined"] == 0  # run again: nothing more to join


def test_two_placements_as_well_supported_do_not_join(tmp_path):
    # the four right pairs and three of them with a wrong one (1-4, 60° off) fit two placements equally well
    path = _database(tmp_path / "database.db", [(0, 4, 0.5, 1.0), (2, 6, 0.8, 1.5), (3, 5, 0.3, 0.5),
                                                (1, 5, 0.4, 1.0), (1, 4, 0.5, 60.0)])
    stats = join_groups(path)
    assert stats["pairs_joined"] == 0 and "ambiguous" in stats["attempts"][0]


def test_three_agreeing_pairs_are_not_enough_for_a_group(tmp_path):
    # three level baselines fit some placement of a group whatever they are: no evidence
    # (a fourth failed pair, its baseline 25° off level, is no candidate)
    path = _database(tmp_path / "database.db", [(0, 4, 0.5, 1.0), (2, 6, 0.8, 1.5), (1, 4, 0.5, 60.0),
                                                (3, 5, 0.0, 0.0, 25.0)])
    stats = join_groups(path)
    assert stats["pairs_joined"] == 0 and "3 of 3 candidates agree (need 4)" in stats["attempts"][0]
    assert len(_groups(path)) == 2


def test_weak_pairs_of_look_alike_rooms_do_not_join(tmp_path):
    # the rotation right (rooms aligned like the house), every baseline direction wrong
    wrong = [(0, 4, 0.5, 50.0), (1, 5, 0.5, 80.0), (2, 6, 0.5, 120.0), (3, 4, 0.5, 35.0), (1, 6, 0.5, 70.0)]
    path = _database(tmp_path / "database.db", wrong)
    stats = join_groups(path)
    assert stats["pairs_joined"] == 0 and len(_groups(path)) == 2
    assert "of 5 candidates agree (need 4)" in stats["attempts"][0]


def test_a_panorama_without_verified_pairs_joins_through_three(tmp_path):
    path = _database(tmp_path / "database.db", [(0, 7, 0.5, 1.0), (1, 7, 0.5, 1.0), (3, 7, 0.7, 2.0),
                                                (2, 7, 20.0, 0.0)])
    stats = join_groups(path)
    assert stats["pairs_joined"] == 3
    assert [f"{k}.jpg" for k in (0, 1, 2, 3, 7)] in _groups(path)


def test_candidates_that_agree_on_lifting_one_room_do_not_join(tmp_path):
    # the four agree on a placement (B up a storey and larger), but a tripod stays level
    path = _database(tmp_path / "database.db", [(0, 4, 0.0, 0.0, 25.0), (2, 6, 0.0, 0.0, 25.0),
                                                (3, 5, 0.0, 0.0, 25.0), (1, 5, 0.0, 0.0, 25.0)])
    stats = join_groups(path)
    assert stats["pairs_joined"] == 0 and "0 with a pose" in stats["attempts"][0]
    level = join_groups(path, options=JoinOptions(max_elevation_deg=90.0))
    assert level["pairs_joined"] == 4  # without the level rule they would join


def test_no_weak_pairs_no_work(tmp_path):
    path = _database(tmp_path / "database.db", [])
    assert join_groups(path) == {"pairs_joined": 0, "attempts": []}


def _patch_pair(true_pose: bool, seed: int = 0):
    """Matches on a patch of the sphere (a doorway): points 2-4 m away about one direction (6 % of the sphere), seen
    from two cameras 1 m apart; with ``true_pose`` False B's ends are another patch's (a wrong pair)."""
    rng = np.random.default_rng(seed)
    n = 60
    axis = np.array([1.0, 0.0, 0.2]) / np.linalg.norm([1.0, 0.0, 0.2])
    directions = axis + 0.15 * rng.normal(size=(n, 3))
    points = directions / np.linalg.norm(directions, axis=1, keepdims=True) * rng.uniform(2, 4, (n, 1))
    R = rotation_from_axis_angle([0.0, 0.4, 0.0])
    centre_b = np.array([0.0, 0.0, 1.0])
    bearings_a = points / np.linalg.norm(points, axis=1, keepdims=True)
    in_b = (points - centre_b) @ R.T
    bearings_b = in_b / np.linalg.norm(in_b, axis=1, keepdims=True)
    if not true_pose:
        bearings_b = bearings_b[rng.permutation(n)]
    return bearings_a, bearings_b


@pytest.mark.parametrize("true_pose", [True, False])
def test_a_doorway_pair_is_weak_and_shuffled_matches_are_not(true_pose):
    a, b = _patch_pair(true_pose)
    options = VerifyOptions(upright=False, weak_coverage=0.04)
    pose, verdict = verify_matches(a, b, None, 0.5, options=options)
    assert not verdict.accepted
    assert not verify_matches(a, b, None, 0.5, options=VerifyOptions(upright=False))[1].weak  # off by default
    coverage = verdict.stats.get("coverage", 0.0)
    if true_pose:
        assert options.weak_coverage <= coverage < options.min_coverage
        assert verdict.weak and verdict.stats["lift"] >= options.sparse_lift
    else:
        assert not verdict.weak


def test_a_candidate_pose_leaves_the_floor_round_the_tripod_out():
    """A doorway pair whose many matches near the nadir (a repeated floor texture) fit a wrong motion: the
    candidate's pose comes from the matches above them, and is right."""
    rng = np.random.default_rng(3)
    R, t = _relative(0, 4)
    right_a, right_b = _matches(R, t, rng, 40)
    floor_a = np.column_stack([rng.uniform(0, 400, 120), rng.uniform(175, 199, 120)])  # near both nadirs
    floor_b = np.column_stack([(floor_a[:, 0] + 37.0) % 400, floor_a[:, 1]])  # fit a 33° turn: 3x the true matches
    pair = weak_pairs.WeakPair(1, 5, "0.jpg", "4.jpg", np.vstack([right_a, floor_a]), np.vstack([right_b, floor_b]),
                               np.ones(160), _gravity(0), _gravity(4), 1.8)
    candidate = solve_candidate(pair, (400, 200), (400, 200), JoinOptions())
    assert candidate is not None and rotation_angle_deg(candidate.rotation, R) < 0.5
    assert candidate.inliers.max() < 40  # only the matches above the floor
    with_floor = solve_candidate(pair, (400, 200), (400, 200), JoinOptions(nadir_deg=0.0))
    assert with_floor is None or rotation_angle_deg(with_floor.rotation, R) > 10.0


class _Dense:
    """What the pipeline asks of a dense matcher (EDM): its ``dense_matches`` trait."""

    dense_matches = True


@pytest.mark.parametrize("dense", [False, True])
def test_a_failed_pair_keeps_its_matches_beside_the_database_unless_dense(tmp_path, dense):
    rng = np.random.default_rng(0)
    points_a, points_b = rng.uniform([0, 0], [400, 200], (2, 80, 2))  # unrelated: fails verification
    matches = Matches.from_points(points_a, points_b, (400, 200), (400, 200))
    gravity = (np.array([0.0, 1.0, 0.0]), np.array([0.02, 1.0, 0.0]))
    result = verify(_Dense() if dense else load_matcher("sift"), matches, 400, 2.0, 15, gravity)
    assert result.status == "failed" and result.inliers is None
    with ErpDatabase(tmp_path / "database.db") as db:
        ids = (db.add_image("a.jpg", 400, 200), db.add_image("b.jpg", 400, 200))
        _store(db, KeypointQuantizer.from_database(db), ids, ("a.jpg", "b.jpg"), result)
        assert db.has_pair(*ids) and not len(db.read_matches(*ids))  # tried, failed, nothing in the database
        names = {v: k for k, v in db.image_ids().items()}
    kept = weak_pairs.load(weak_pairs.folder_of(tmp_path / "database.db"), names)
    if dense:
        assert result.matches is None and kept == []
    else:
        (pair,) = kept
        assert np.allclose(pair.points_a, points_a, atol=1e-3) and np.allclose(pair.gravity_b, gravity[1])
        assert pair.max_error_deg == pytest.approx(1.8)


def test_a_stopped_write_left_in_the_folder_breaks_nothing(tmp_path):
    right = [(0, 4, 0.5, 1.0), (2, 6, 0.8, 1.5), (3, 5, 0.3, 0.5), (1, 5, 0.4, 1.0)]
    path = _database(tmp_path / "database.db", right)
    folder = weak_pairs.folder_of(path)
    (folder / ".1-5.npz.k3j2.npz").write_bytes(b"PK\x03\x04")  # atomic_path's temporary file, half written
    (folder / "9-10.npz").write_bytes(b"not a pair")  # damaged: skipped with a warning
    assert join_groups(path)["pairs_joined"] == 4
