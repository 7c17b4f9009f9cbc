"""Localisation against a map: a panorama left out of the map is posed where it was, an unrelated one is not,
and bad input is a one-line error."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from edm_sfm.bench.localize import _error, bench_scene, summarize
from edm_sfm.cli import main
from edm_sfm.sfm.localize import LocalizeOptions, localize, rms_radius, small_sample_factor
from edm_sfm.sfm.map_uncertainty import pose_covariances
from edm_sfm.sfm.pipeline import ReconstructOptions, reconstruct

OPTIONS = ReconstructOptions(matcher="sift", max_size=512)


@pytest.fixture(scope="module")
def left_out(sample, tmp_path_factory):
    """A map of the sample without its 5th panorama, and that panorama."""
    root = tmp_path_factory.mktemp("loc")
    images = root / "images"
    images.mkdir()
    query = sample["names"][4]
    for name in sample["names"]:
        if name != query:
            shutil.copy(sample["out_dir"] / "images" / name, images / name)
    reconstruct(images, root / "map", OPTIONS, progress=False)
    return root / "map", sample["out_dir"] / "images" / query


def test_a_left_out_panorama_is_posed_where_it_was(sample, left_out):
    map_dir, query = left_out
    (record,) = localize(map_dir, [query], progress=False)
    assert record["ok"], record["reason"]
    error = _error(record, map_dir / "sparse" / "0", sample["poses"])
    # measured at 512 wide: 8.3 mm (0.1 % of the 8.3 m room) and 0.04 degrees
    assert error["position_m"] < 0.003 * sample["scene_extent"] and error["rotation_deg"] < 0.15, error
    assert record["inliers"] >= 20 and len(record["matched_with"]) >= 2
    assert record["sigma_position"] > record["sigma_position_map"] > 0  # the map's own share is in it
    lines = (map_dir / "localize" / "poses.txt").read_text().split()
    assert lines[0] == query.name and len(lines) == 8
    assert json.loads((map_dir / "localize" / "results.json").read_text())[0]["ok"]


def test_the_pose_does_not_depend_on_the_verifying_threads(left_out):
    map_dir, query = left_out
    one, two = (localize(map_dir, [query], options=LocalizeOptions(workers=w), progress=False)[0] for w in (1, 2))
    assert one["ok"] and one["cam_from_world"] == two["cam_from_world"] and one["matched_with"] == two["matched_with"]


def test_an_unrelated_panorama_gets_a_reason_not_a_pose(left_out, tmp_path, capsys):
    map_dir, _ = left_out
    rng = np.random.default_rng(0)
    noise = cv2.GaussianBlur(rng.integers(0, 255, (256, 512, 3), dtype=np.uint8), (0, 0), 1.0)
    cv2.imwrite(str(tmp_path / "elsewhere.png"), noise)
    assert main(["localize", str(map_dir), str(tmp_path / "elsewhere.png"), "--json", "-q"]) == 0
    record = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert record["ok"] is False and record["reason"] and record["cam_from_world"] is None


def test_bad_input_is_one_line_exit_2(left_out, tmp_path, capsys):
    map_dir, query = left_out
    square = tmp_path / "square.png"
    cv2.imwrite(str(square), np.zeros((64, 64, 3), np.uint8))
    for args in (["localize", str(tmp_path / "nomap"), str(query)], ["localize", str(map_dir), str(square)],
                 ["localize", str(map_dir), str(query), "--top-k", "0"]):
        assert main(args) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("edm-sfm: error: "), lines


def test_bench_localize_leave_one_out(sample, tmp_path):
    result = bench_scene(sample["out_dir"] / "images", sample["poses"], tmp_path, OPTIONS, every=5)
    summary = summarize([result])
    assert summary["queries"] == 2 and summary["localised"] == 2 and summary["right"] == 2, result


def test_add_registers_the_query_in_a_new_model_and_keeps_the_old_poses(left_out, sample):
    import pycolmap

    map_dir, query = left_out
    (record,) = localize(map_dir, [query], progress=False, add=True)
    assert record["ok"] and "_registration" not in record
    old = pycolmap.Reconstruction(str(map_dir / "sparse" / "0"))
    new = pycolmap.Reconstruction(str(map_dir / "localize" / "sparse" / "0"))
    assert new.num_reg_images() == old.num_reg_images() + 1
    before = {im.name: np.asarray(im.cam_from_world().translation) for im in old.images.values()}
    for image in new.images.values():
        if image.name in before:
            assert np.allclose(np.asarray(image.cam_from_world().translation), before[image.name], atol=1e-9)
        else:
            assert image.name == query.name and image.num_points3D >= 20
            centre = -image.cam_from_world().rotation.matrix().T @ np.asarray(image.cam_from_world().translation)
            assert np.linalg.norm(centre - np.asarray(record["centre"])) < 0.05
    # new points from the query's matches with map keypoints that observed none, where the true depth says
    new_ids = set(new.points3D) - set(old.points3D)
    # measured: 140 new points, median relative depth error 1.0 %, 4 % of them above 10 %
    assert len(new_ids) >= 50, len(new_ids)
    errors = _depth_errors(new, new_ids, query.name, sample)
    assert np.median(errors) < 0.02 and np.mean(errors > 0.1) < 0.1, (np.median(errors), np.mean(errors > 0.1))
    assert all(new.points3D[i].track.length() >= 2 for i in new_ids)


def _depth_errors(model, point_ids, name, sample) -> np.ndarray:
    """Relative error of each point's distance from the panorama ``name``, against the true depth there
    (the model aligned to the truth by the similarity of its camera centres)."""
    from edm_sfm import sphere
    from edm_sfm.geometry.poses import camera_center
    from edm_sfm.geometry.similarity import align_sim3

    names = [im.name for im in model.images.values()]
    scale, R, t = align_sim3(np.array([model.find_image_with_name(n).projection_center() for n in names]),
                             np.array([camera_center(*sample["poses"][n]) for n in names]))
    depth = np.load(sample["out_dir"] / "depth" / f"{Path(name).stem}.npy")
    Rq, tq = sample["poses"][name]
    xyz = np.array([model.points3D[i].xyz for i in point_ids]) @ (scale * R).T + t
    local = xyz @ Rq.T + tq
    distance = np.linalg.norm(local, axis=1)
    pixels = sphere.bearing_to_pixel(local / distance[:, None], depth.shape[1], depth.shape[0]).astype(int)
    true = depth[pixels[:, 1] % depth.shape[0], pixels[:, 0] % depth.shape[1]]
    return np.abs(distance - true) / true


def test_a_map_made_by_colmap_itself_localises_with_images_given(left_out, tmp_path):
    import pycolmap

    map_dir, query = left_out
    images = map_dir.parent / "images"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "EQUIRECTANGULAR"
    pycolmap.extract_features(tmp_path / "database.db", images, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader)
    pycolmap.match_exhaustive(tmp_path / "database.db")
    models = pycolmap.incremental_mapping(tmp_path / "database.db", images, tmp_path / "sparse")
    assert models and max(m.num_reg_images() for m in models.values()) >= 5
    (record,) = localize(tmp_path / "sparse" / "0", [query], images=images, progress=False)
    assert record["ok"] and record["inliers"] >= 20, record["reason"]


def test_the_maps_pose_covariances_follow_a_similarity_of_the_map(left_out):
    """The covariances are the map's own, not its gauge's: a map moved, turned and scaled as a whole gets the
    same covariances moved, turned and scaled (they would not if the gauge were left in)."""
    import pycolmap

    map_dir, _ = left_out
    model = pycolmap.Reconstruction(str(map_dir / "sparse" / "0"))
    covariances = pose_covariances(model)
    assert len(covariances) == model.num_reg_images()
    quaternion = np.array([0.1, 0.2, 0.3, 0.9]) / np.linalg.norm([0.1, 0.2, 0.3, 0.9])
    scale, turn = 2.5, pycolmap.Rotation3d(quaternion)
    moved = pycolmap.Reconstruction(model)
    moved.transform(pycolmap.Sim3d(scale, turn, np.array([1.0, -2.0, 0.5])))
    Q = turn.matrix()
    for name, covariance in pose_covariances(moved).items():
        np.testing.assert_allclose(covariance[:3, :3], Q @ covariances[name][:3, :3] @ Q.T,
                                   rtol=1e-5, atol=1e-6 * np.abs(covariance[:3, :3]).max())
        np.testing.assert_allclose(covariance[3:, 3:], scale ** 2 * Q @ covariances[name][3:, 3:] @ Q.T,
                                   rtol=1e-5, atol=1e-6 * np.abs(covariance[3:, 3:]).max())
        assert rms_radius(covariance[3:, 3:]) > 0


def test_sigmas_from_few_map_panoramas_are_widened_by_students_t():
    assert small_sample_factor(1000) == pytest.approx(1.0, abs=0.01)
    assert small_sample_factor(10) == pytest.approx((2.32 / 2.0) ** 2, rel=0.03)  # t(9) at the 2-sigma level
    assert small_sample_factor(3) > small_sample_factor(5) > small_sample_factor(10)
    assert rms_radius(np.diag([1.0, 4.0, 4.0])) == pytest.approx(3.0)


def test_the_pairs_disagreement_with_the_pose_is_in_its_uncertainty():
    """A verified pair whose rotation is 1 degree off the 2D-3D pose and whose baseline line passes 2 cm from the
    query's centre adds 1 degree and 2 cm (root-mean-square, by its weight); pairs that agree add nothing."""
    from edm_sfm.geometry import rotation_from_axis_angle
    from edm_sfm.sfm.localize import _consistency_covariance

    R_query, centre = rotation_from_axis_angle(np.array([0.1, 0.4, -0.2])), np.array([1.0, 0.5, 2.0])
    R_map, map_centre = rotation_from_axis_angle(np.array([-0.3, 0.2, 0.1])), np.array([3.0, 0.5, 1.0])

    def pair(turn_deg: float, miss_m: float) -> tuple:
        """map R, t and the pair's map_from_query rotation and (unit) translation."""
        off = rotation_from_axis_angle(np.radians(turn_deg) * np.array([0.0, 0.0, 1.0]))
        towards = centre - map_centre
        side = np.cross(towards, [0.0, 1.0, 0.0])
        seen = towards + miss_m * side / np.linalg.norm(side) * np.linalg.norm(towards) / np.hypot(
            np.linalg.norm(towards), miss_m)  # a line from the map's centre that passes miss_m from the query's
        R_pair = R_map @ (off @ R_query).T  # the query's rotation by this pair: off @ R_query
        return R_map, -R_map @ map_centre, R_pair, R_map @ seen / np.linalg.norm(seen)

    found = (R_query, -R_query @ centre)
    agreeing = _consistency_covariance(found, [pair(0.0, 0.0), pair(0.0, 0.0)], np.array([0.5, 0.5]))
    assert np.abs(agreeing).max() < 1e-20
    both = _consistency_covariance(found, [pair(1.0, 0.02), pair(0.0, 0.0)], np.array([1.0, 0.0]))
    assert np.degrees(rms_radius(both[:3, :3])) == pytest.approx(1.0, rel=1e-6)
    assert rms_radius(both[3:, 3:]) == pytest.approx(0.02, rel=1e-3)
    half = _consistency_covariance(found, [pair(1.0, 0.02), pair(0.0, 0.0)], np.array([0.5, 0.5]))
    assert rms_radius(half[3:, 3:]) == pytest.approx(0.02 / np.sqrt(2), rel=1e-3)
