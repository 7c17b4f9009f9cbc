"""The gtsam mapper on databases it cannot map: it returns no model and a one-line reason, never a traceback."""

from __future__ import annotations

import numpy as np
import pytest

from edm_sfm.colmap.database import ErpDatabase, PairGeometry
from edm_sfm.geometry import rotation_from_axis_angle
from edm_sfm.sfm.gtsam_mapper import run_gtsam_mapper

_MATCHES = np.stack([np.arange(40), np.arange(40)], axis=1).astype(np.uint32)


def _database(path, num_images: int, edges) -> str:
    """A real COLMAP database: ``num_images`` ERP images with 100 keypoints each, and ``edges`` as
    (i, j, status, R, t) two-view geometries with 40 inlier matches (none for "failed")."""
    rng = np.random.default_rng(0)
    with ErpDatabase(path) as db:
        ids = [db.add_image(f"{k}.jpg", 400, 200) for k in range(num_images)]
        for i in ids:
            db.set_keypoints(i, rng.uniform([0, 0], [400, 200], (100, 2)).astype(np.float32))
        for i, j, status, rotation, translation in edges:
            matches = np.zeros((0, 2), np.uint32) if status == "failed" else _MATCHES
            db.write_pair(ids[i], ids[j], matches, PairGeometry.from_pose(status, rotation, translation,
                                                                          None if status == "failed" else matches))
    return str(path)


def _turn(deg: float) -> np.ndarray:
    return rotation_from_axis_angle([0.0, np.radians(deg), 0.0])


CASES = {
    "all rejected": (3, [(0, 1, "failed", np.eye(3), np.zeros(3)), (1, 2, "failed", np.eye(3), np.zeros(3))],
                     "no verified pair"),
    "all pure rotations": (3, [(0, 1, "pure_rotation", _turn(20), np.zeros(3)),
                               (1, 2, "pure_rotation", _turn(15), np.zeros(3))], "only pure rotations"),
    # a loop of four pairs whose rotations compose to 40 degrees: robust averaging rejects every pair
    "no rotations left": (4, [(0, 1, "ok", _turn(40), np.array([1.0, 0.0, 0.0])),
                              (1, 2, "ok", np.eye(3), np.array([0.0, 0.0, 1.0])),
                              (2, 3, "ok", np.eye(3), np.array([-1.0, 0.0, 0.0])),
                              (0, 3, "ok", np.eye(3), np.array([0.0, 0.0, 1.0]))], "rotation averaging"),
    # random keypoints: the 40 matches of the one pair do not triangulate consistently
    "one pair, nothing to triangulate": (3, [(0, 1, "ok", np.eye(3), np.array([1.0, 0.0, 0.0]))], ""),
}


@pytest.mark.parametrize("name", list(CASES))
def test_no_model_with_a_reason(tmp_path, name):
    num_images, edges, words = CASES[name]
    rec, stats = run_gtsam_mapper(_database(tmp_path / "database.db", num_images, edges), None, progress=False)
    assert rec is None and stats["registered"] == 0 and stats["images"] == num_images
    assert words in stats["reason"] and "\n" not in stats["reason"]


def test_reconstruct_reports_why_and_the_cli_says_it(tmp_path, capsys):
    """An all-rejected database (two unrelated noise images): the report names the reason, the CLI prints it."""
    import cv2

    from edm_sfm.cli import main

    rng = np.random.default_rng(1)
    images = tmp_path / "images"
    images.mkdir()
    for k in range(2):  # smooth random blobs: SIFT finds features but the two images have nothing in common
        noise = cv2.GaussianBlur(rng.uniform(0, 255, (128, 256, 3)).astype(np.float32), (0, 0), 2.0)
        cv2.imwrite(str(images / f"{k}.png"), np.clip((noise - 128) * 4 + 128, 0, 255).astype(np.uint8))
    code = main(["reconstruct", str(images), str(tmp_path / "out"), "--matcher", "sift", "-q"])
    err = capsys.readouterr().err
    assert code == 1
    assert "no model" in err and "Traceback" not in err
    import json

    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["registered"] == 0 and report["no_model_reason"]


def test_left_out_panoramas_get_their_reason(tmp_path):
    """Six images: 0-1-2 joined by verified pairs, 3-4 a group of their own, 5 with only a failed pair; with 0 and 1
    registered, 2 was turned away by the mapper, 3 and 4 lie in another group, 5 has no verified pair."""
    from edm_sfm.sfm.left_out import MAPPER, NO_PAIR, left_out, summarize_left_out

    step = np.array([1.0, 0.0, 0.0])
    edges = [(0, 1, "ok", np.eye(3), step), (1, 2, "ok", np.eye(3), step), (3, 4, "ok", np.eye(3), step),
             (4, 5, "failed", np.eye(3), np.zeros(3))]
    reasons = left_out(_database(tmp_path / "database.db", 6, edges), ["0.jpg", "1.jpg"])
    assert set(reasons) == {"2.jpg", "3.jpg", "4.jpg", "5.jpg"}
    assert reasons["2.jpg"] == MAPPER and reasons["5.jpg"] == NO_PAIR
    assert reasons["3.jpg"] == reasons["4.jpg"] and "group of 2 panoramas" in reasons["3.jpg"]
    line = summarize_left_out(reasons)
    assert line.startswith("2 in groups") and "1 with no verified pair" in line and "1 turned away" in line
