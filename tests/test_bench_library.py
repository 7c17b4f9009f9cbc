"""``bench library``: both two-view solvers on clean synthetic pairs, the quick run's rows, the command."""

import json
import math

import numpy as np
import pytest

from edm_sfm.bench.library import (format_tables, ours_two_view, pycolmap_two_view, run, synthetic_pair,
                                   two_view_synthetic_rows)
from edm_sfm.bench.library_parts import chordal_lstsq, rodrigues_numpy, synthetic_view_graph
from edm_sfm.cli import build_parser
from edm_sfm.geometry import direction_angle_deg, rotation_angle_deg, rotation_from_axis_angle
from edm_sfm.sfm.rotations import chordal_rotations
from edm_sfm.sphere import bearing_to_pixel


@pytest.mark.parametrize("baseline", [1.0, 0.0])
def test_both_solvers_recover_a_clean_synthetic_pose(baseline):
    ba, bb, rotation, translation, truth = synthetic_pair(400, 0.2, 0.05, baseline, seed=3)
    size = (2048, 1024)
    estimates = {"ours": ours_two_view(ba, bb, 0.5),
                 "pycolmap": pycolmap_two_view(bearing_to_pixel(ba, *size), bearing_to_pixel(bb, *size), size, size,
                                               0.5)}
    for name, est in estimates.items():
        assert est["status"] == ("ok" if baseline else "pure_rotation"), name
        assert rotation_angle_deg(est["rotation"], rotation) < 0.5, name
        if baseline:
            assert direction_angle_deg(est["translation"], translation) < 0.5, name
        assert np.count_nonzero(est["inliers"] & truth) > 0.95 * truth.sum(), name


def test_quick_rows_have_their_fields():
    doc = run(["two-view", "ply", "so3", "chordal"], quick=True)
    assert set(doc) == {"two-view", "ply", "so3", "chordal"}
    two_view = doc["two-view"]
    assert {r["solver"] for r in two_view} == {"ours", "pycolmap"}
    assert {r["motion"] for r in two_view} == {"baseline", "small", "rotation"}
    for r in two_view:
        assert {"rotation_error_deg", "translation_error_deg", "pure", "failed", "recall", "precision",
                "seconds"} <= set(r)
        assert r["rotation_error_deg"] < 0.5 and r["failed"] == 0
        assert r["pure"] == (r["seeds"] if r["motion"] == "rotation" else 0)
    for r in doc["ply"]:
        assert r["points_read"] == r["points"] and r["colours_equal"] and r["max_xyz_error"] < 1e-5
    assert all(r["max_difference"] < 1e-9 and r["us_per_call"] > 0 for r in doc["so3"])
    assert all(r["refined_median_deg"] < 2.0 for r in doc["chordal"])
    text = format_tables(doc)
    assert "[two-view]" in text and "pycolmap" in text


def test_the_replaced_code_agrees_with_the_former():
    vecs = np.array([[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [0.3, -1.2, 0.5], [math.pi, 0.0, 0.0]])
    np.testing.assert_allclose(rotation_from_axis_angle(vecs), rodrigues_numpy(vecs), atol=1e-12)
    np.testing.assert_allclose(rotation_from_axis_angle(vecs[2]), rodrigues_numpy(vecs[2]), atol=1e-12)
    graph, _, _ = synthetic_view_graph(20, 0.0, 0.0, seed=1)
    former, now = chordal_lstsq(graph), chordal_rotations(graph)
    assert max(rotation_angle_deg(former[k], now[k]) for k in former) < 1e-6


def test_a_solver_that_misses_the_rotation_fails_the_accuracy_check(monkeypatch):
    import edm_sfm.bench.library as library

    def wrong(*args, **kwargs):
        out = ours_two_view(*args, **kwargs)
        return out | {"rotation": rotation_from_axis_angle([0.0, 0.1, 0.0]) @ out["rotation"]}

    monkeypatch.setattr(library, "ours_two_view", wrong)
    rows = two_view_synthetic_rows(200, (0.0,), (0.05,), ("baseline",), (0,))
    ours = next(r for r in rows if r["solver"] == "ours")
    assert ours["rotation_error_deg"] > 5.0


def test_the_command_prints_json(capsys):
    args = build_parser().parse_args(["bench", "library", "--quick", "--parts", "so3", "--json"])
    assert args.func(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert list(printed) == ["so3"] and printed["so3"][0]["operation"].startswith("rodrigues")
