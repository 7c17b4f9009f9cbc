"""Two-view benchmark: AUC on known errors, the pose error, a run on the bundled sample, the command."""

import json
import math

import numpy as np
import pytest

from edm_sfm.bench.two_view import format_table, pose_auc, pose_error_deg, relative_gt, run_two_view
from edm_sfm.cli import build_parser
from edm_sfm.geometry import rotation_from_axis_angle
from edm_sfm.matching import load_matcher


def test_pose_auc_on_known_errors():
    assert pose_auc([0.0, 10.0]) == pytest.approx([50.0, 50.0, 87.5])
    assert pose_auc([0.0] * 3) == pytest.approx([100.0] * 3)
    assert pose_auc([90.0, float("nan")]) == pytest.approx([0.0] * 3)  # failures count 90°
    assert pose_auc([2.5]) == pytest.approx([75.0, 87.5, 93.75])  # trapezoid from (0, 0), as SuperGlue
    assert pose_auc([]) == [0.0, 0.0, 0.0]


def test_pose_error_is_the_max_of_rotation_and_folded_direction():
    R = rotation_from_axis_angle(np.array([0.0, math.radians(10.0), 0.0]))
    t = np.array([1.0, 0.0, 0.0])
    assert pose_error_deg(R, t, R, t) == pytest.approx(0.0, abs=1e-6)
    assert pose_error_deg(R, -t, R, t) == pytest.approx(0.0, abs=1e-6)  # the direction's sign is not observable
    assert pose_error_deg(np.eye(3), t, R, t) == pytest.approx(10.0)
    assert pose_error_deg(R, np.array([0.0, 0.0, 1.0]), R, t) == pytest.approx(90.0)
    assert pose_error_deg(R, np.zeros(3), R, t) == 90.0


def test_relative_gt():
    ra = rotation_from_axis_angle(np.array([0.1, 0.2, 0.3]))
    rb = rotation_from_axis_angle(np.array([-0.2, 0.1, 0.0]))
    ta, tb = np.array([0.5, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    R, t = relative_gt((ra, ta), (rb, tb))
    x = np.array([1.0, 2.0, 3.0])
    assert np.allclose(R @ (ra @ x + ta) + t, rb @ x + tb)


def test_run_two_view_on_the_sample_and_the_command(sample, capsys):
    results = run_two_view(sample["out_dir"], {"sift": load_matcher("sift")}, max_pairs=2)
    r = results["matchers"]["sift"]
    assert results["pairs"] == 2 and len(r["errors_deg"]) == 2 and 0 <= r["auc@5"] <= r["auc@20"] <= 100
    assert r["seconds_per_pair"] > 0 and "sift" in format_table(results)
    args = build_parser().parse_args(["bench", "two-view", str(sample["out_dir"]), "--max-pairs", "1", "--json"])
    assert args.func(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["pairs"] == 1 and "auc@10" in printed["matchers"]["sift"]


def test_the_upright_solver_beside_the_five_point_one_on_the_same_matches(sample, capsys):
    """``--solver five-point upright``: each pair matched once, one row per solver; the sample's panoramas have
    vertical edges (walls, frames, furniture), so each gets a gravity and the upright solver poses them."""
    args = build_parser().parse_args(["bench", "two-view", str(sample["out_dir"]), "--max-pairs", "3", "--json",
                                      "--solver", "five-point", "upright"])
    assert args.func(args) == 0
    printed = json.loads(capsys.readouterr().out)["matchers"]
    assert set(printed) == {"sift/five-point", "sift/upright"}
    upright = printed["sift/upright"]
    assert upright["five_point_fallbacks"] == 0
    assert upright["mean_matches"] == printed["sift/five-point"]["mean_matches"]
    assert upright["median_error_deg"] < 2.0
