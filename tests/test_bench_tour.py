"""`bench tour`: robust pose scoring and the whole pipeline on a rendered walk-through."""

import numpy as np
import pytest

from edm_sfm import sphere
from edm_sfm.evaluation import accurate_poses, evaluate_poses
from edm_sfm.geometry.similarity import align_sim3_robust, apply_sim3


def _poses(centres: np.ndarray, rng: np.random.Generator) -> dict:
    out = {}
    for k, c in enumerate(centres):
        R = sphere.rotation_about_y(rng.uniform(-np.pi, np.pi))
        out[f"p{k}"] = (R, -R @ c)
    return out


def test_robust_alignment_ignores_images_metres_off():
    """Eight cameras right up to a similarity and two metres off: the robust fit finds the eight, the plain one
    would be smeared by the two."""
    rng = np.random.default_rng(0)
    ref = rng.uniform(-3, 3, (10, 3))
    R = sphere.rotation_about_y(0.7)
    est = (ref - 0.5) @ R / 2.0  # ref = 2 R est + 0.5
    est[8:] += [[2.0, 0.0, 1.0], [-1.5, 0.5, 0.0]]
    (scale, rotation, translation), inliers = align_sim3_robust(est, ref, threshold=0.1)
    assert inliers.tolist() == [True] * 8 + [False] * 2
    assert scale == pytest.approx(2.0) and np.allclose(apply_sim3(est[:8], scale, rotation, translation), ref[:8])


def test_accurate_poses_counts_images_within_position_and_rotation_limits():
    rng = np.random.default_rng(1)
    truth = _poses(rng.uniform(-3, 3, (6, 3)), rng)
    estimate = {name: (R, t * 3.0) for name, (R, t) in truth.items()}  # same poses at 3x the scale
    name, (R, t) = "p5", truth["p5"]
    turned = sphere.rotation_about_y(np.radians(5.0)) @ R  # right centre, rotation 5° off
    estimate[name] = (turned, -turned @ (-R.T @ t) * 3.0)
    estimate["p4"] = (truth["p4"][0], truth["p4"][1] * 3.0 + 3.0)  # centre ~3 m off (1 unit at 3x)
    out = accurate_poses(estimate, truth, max_position_error=0.1, max_rotation_error_deg=2.0)
    assert out["accurate"] == 4 and out["accurate_median_position_error"] < 1e-9
    assert accurate_poses({}, truth, 0.1, 2.0)["accurate"] == 0


def test_tour_bench_on_a_rendered_walk_through(tmp_path):
    """Two mappers on one SIFT database of a rendered walk-through (6 views, 512x256: a hard case for SIFT, where
    COLMAP's incremental mapper finds no initial pair): gtsam places half the panoramas within 10 cm and 2° and
    none wrong (the two that no baseline length reaches are left out rather than placed by directions alone),
    the database is kept for a re-run (no pair matched twice), and a folder without scenes is a one-line error."""
    from edm_sfm.bench.tour import bench_tour, summarize
    from edm_sfm.data import generate
    from edm_sfm.errors import InputError

    list(generate.synthesize(tmp_path / "data", 1, generate.SynthConfig(views=6, width=512, height=256), threads=1))
    scene = generate.scene_dirs(tmp_path / "data")[0]
    result = bench_tour(scene, tmp_path / "work", ["sift"], ["gtsam", "colmap-incremental"])
    row = result["rows"][0]
    assert row["pairs"]["selected"] == 15 and row["pairs"]["matched"] == 15
    gtsam = row["mappers"]["gtsam"]
    assert gtsam["accurate"] >= 3 and gtsam["registered"] == gtsam["accurate"], gtsam
    for r in row["mappers"].values():
        assert r["images"] == 6 and 0 <= r["accurate"] <= r["registered"] <= 6
    again = bench_tour(scene, tmp_path / "work", ["sift"], ["gtsam"])
    assert again["rows"][0]["pairs"]["matched"] == 0
    spec = bench_tour(scene, tmp_path / "work", ["sift:max_features=2048"], ["gtsam"], max_error_px=3.0)
    assert spec["rows"][0]["pairs"]["matched"] == 15  # its own database: options are part of the folder name
    assert (tmp_path / "work" / scene.name / "sift_max_features=2048_err3px" / "database.db").is_file()
    summary = summarize([result])["sift"]
    assert summary["gtsam"]["images"] == 6 and sum(s["scenes_won"] for s in summary.values()) == 1
    with pytest.raises(InputError, match="not a scene"):
        bench_tour(tmp_path / "data", tmp_path / "work", ["sift"], ["gtsam"])


def test_rotation_errors_are_well_posed_on_a_straight_walk():
    """Cameras on a line (a corridor): the whole model turned about the line leaves the centres where they are,
    so only an alignment taken from the orientations sees that the rotations are still exact."""
    rng = np.random.default_rng(2)
    truth = _poses(np.stack([np.linspace(0, 6, 6), np.zeros(6), np.zeros(6)], axis=1), rng)
    c, s = np.cos(0.5), np.sin(0.5)
    roll = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # about the walk's (x) axis
    estimate = {n: (R @ roll.T, t) for n, (R, t) in truth.items()}  # world turned by `roll`: centres unchanged
    result = evaluate_poses(estimate, truth)
    assert result["median_position_error"] < 1e-9 and result["median_rotation_error_deg"] < 1e-6
    assert accurate_poses(estimate, truth, 0.1, 2.0)["accurate"] == 6
