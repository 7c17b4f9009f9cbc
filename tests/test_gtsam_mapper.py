"""The gtsam mapper end to end on a synthetic verified ERP database (the benchmark's generator)."""

import numpy as np
import pycolmap
import pytest

from edm_sfm.bench import sfm as bench
from edm_sfm.colmap import write_model
from edm_sfm.evaluation import evaluate_poses
from edm_sfm.geometry.poses import camera_center
from edm_sfm.sfm.gtsam_mapper import GtsamMapperOptions, run_gtsam_mapper
from edm_sfm.sfm.model_output import mean_angular_error_deg

SPEC = bench.SceneSpec(layout="hall", num_views=12, seed=1, width=1024, num_points=2500, wrong_pairs=3,
                       outlier_ratio=0.25)


@pytest.fixture(scope="module")
def database(tmp_path_factory):
    path = tmp_path_factory.mktemp("gtsam") / "database.db"
    data = bench.make_database(path, SPEC)
    return path, data


@pytest.fixture(scope="module")
def mapped(database):
    path, data = database
    rec, stats = run_gtsam_mapper(path, None, GtsamMapperOptions(scale_from="camera-height=1.45"), progress=False)
    return rec, stats, data


def test_registers_all_with_accurate_poses(mapped):
    rec, stats, data = mapped
    assert rec is not None and rec.num_reg_images() == SPEC.num_views
    est = bench.model_poses(rec)
    ev = evaluate_poses(est, data["poses"])
    assert ev["median_position_error"] < 0.01 and ev["max_position_error"] < 0.05  # metres
    assert ev["median_rotation_error_deg"] < 0.2
    assert stats["mean_angular_error_deg"] < 0.3
    assert set(stats["timings_s"]) >= {"view_graph", "rotations", "translations", "tracks", "bundle_adjustment"}
    assert stats["bundle_loss"]["final"] == "huber"  # Gaussian keypoint noise: no heavy tail after the first round


def test_heavy_tailed_matches_get_the_cauchy_final_bundle_adjustment(database, tmp_path):
    """Every keypoint moved by 1 px noise and a tenth by 6 px more (like a dense matcher's structured errors): the
    residuals after the first (Cauchy) round are heavy-tailed, so the later rounds and the final BA keep Cauchy."""
    import shutil

    from edm_sfm.colmap.database import ErpDatabase

    path = tmp_path / "database.db"
    shutil.copy(database[0], path)
    rng = np.random.default_rng(0)
    with ErpDatabase(path) as db:
        for image_id in db.image_sizes():
            keypoints = db.keypoints(image_id).copy()
            keypoints += rng.normal(0, 1.0, keypoints.shape)
            moved = rng.random(len(keypoints)) < 0.1
            keypoints[moved] += rng.normal(0, 6.0, (int(moved.sum()), 2))
            db.set_keypoints(image_id, keypoints)
    rec, stats = run_gtsam_mapper(path, None, progress=False)
    assert stats["bundle_loss"]["final"] == "cauchy" and stats["bundle_loss"]["heavy_tail_fraction"] > 0.005
    assert rec.num_reg_images() == SPEC.num_views


def test_wrong_pairs_are_pruned(mapped):
    _, stats, data = mapped
    assert data["counts"]["wrong_pairs"] == 3
    removed = (stats["counts"]["view_graph"]["cycle_outliers"]
               + stats["counts"]["rotations"]["removed_rotation_outliers"])
    assert removed >= 3


def test_scale_from_camera_height(mapped):
    rec, stats, data = mapped
    est = bench.model_poses(rec)
    names = sorted(est)
    true_heights = np.array([-camera_center(*data["poses"][n])[1] for n in names])
    # the mapper was told 1.45 m; rescale the truth so that its median camera height is 1.45 m too
    ref = np.array([camera_center(*data["poses"][n]) for n in names]) * (1.45 / np.median(true_heights))
    got = np.array([camera_center(*est[n]) for n in names])
    ratio = np.linalg.norm(got[1:] - got[0], axis=1) / np.linalg.norm(ref[1:] - ref[0], axis=1)
    assert abs(np.median(ratio) - 1.0) < 0.03
    assert stats["scale"]["kind"] == "camera-height"


def test_gauge_first_camera_is_world(mapped):
    rec, _, _ = mapped
    first = rec.images[min(rec.reg_image_ids())].cam_from_world()
    assert np.allclose(first.rotation.matrix(), np.eye(3), atol=1e-6)
    assert np.allclose(first.translation, 0.0, atol=1e-6)


def test_scale_from_distance(database):
    path, data = database
    a, b = "pano_000.jpg", "pano_006.jpg"
    true = np.linalg.norm(camera_center(*data["poses"][a]) - camera_center(*data["poses"][b]))
    options = GtsamMapperOptions(scale_from=f"distance={a},{b},{true:.6f}", ba_rounds=1, pose_graph=False)
    rec, _ = run_gtsam_mapper(path, None, options, progress=False)
    poses = bench.model_poses(rec)
    got = np.linalg.norm(camera_center(*poses[a]) - camera_center(*poses[b]))
    assert got == pytest.approx(true, rel=1e-6)
    def spread(centres):  # the largest distance between two cameras (frame-independent)
        return np.max(np.linalg.norm(centres[:, None] - centres[None], axis=-1))

    got_spread = spread(np.array([camera_center(*p) for p in poses.values()]))
    assert got_spread == pytest.approx(spread(np.array([camera_center(*data["poses"][n]) for n in poses])), rel=0.01)


def test_points_behind_the_cameras_are_kept(mapped):
    rec, _, _ = mapped
    behind = total = 0
    for image in rec.images.values():
        pose = image.cam_from_world()
        xyz = np.array([rec.points3D[p.point3D_id].xyz for p in image.points2D if p.has_point3D()])
        z = (xyz @ np.asarray(pose.rotation.matrix()).T + pose.translation)[:, 2]
        behind += int((z < 0).sum())
        total += len(z)
    assert behind > 0.2 * total  # a 360° camera sees half its points with z < 0
    assert mean_angular_error_deg(rec) < 0.3


def test_output_is_a_colmap_model(mapped, tmp_path):
    rec, _, _ = mapped
    model_dir = write_model(rec, tmp_path)
    back = pycolmap.Reconstruction(str(model_dir))
    assert back.num_reg_images() == rec.num_reg_images() and back.num_points3D() == rec.num_points3D()
    cam = next(iter(back.cameras.values()))
    assert cam.model == pycolmap.CameraModelId.EQUIRECTANGULAR and (cam.width, cam.height) == (1024, 512)
    back.update_point_3d_errors()
    assert back.compute_mean_reprojection_error() < 1.5  # ERP pixels
    point = next(iter(back.points3D.values()))
    assert point.track.length() >= 2


def test_bench_sfm_command_parses():
    from edm_sfm.cli import build_parser

    args = build_parser().parse_args(["bench", "sfm", "--views", "10,20", "--layouts", "hall", "--json"])
    assert args.views == [10, 20] and args.layouts == "hall" and args.json and callable(args.func)


def test_points_take_colours_from_the_images(database, tmp_path):
    import cv2

    path, data = database
    for name in data["names"]:
        cv2.imwrite(str(tmp_path / name), np.full((512, 1024, 3), (50, 100, 200), np.uint8))  # BGR
    rec, _ = run_gtsam_mapper(path, tmp_path, GtsamMapperOptions(ba_rounds=1, pose_graph=False), progress=False)
    colours = np.array([p.color for p in rec.points3D.values()])
    assert np.abs(colours.astype(int) - (200, 100, 50)).max() <= 3


def test_no_model_without_verified_pairs(tmp_path):
    from edm_sfm.colmap import ErpDatabase
    from edm_sfm.errors import InputError

    with ErpDatabase(tmp_path / "database.db") as db:
        db.add_image("a.jpg", 200, 100)
        db.add_image("b.jpg", 200, 100)
    rec, stats = run_gtsam_mapper(tmp_path / "database.db", None, progress=False)
    assert rec is None and stats["registered"] == 0
    with pytest.raises(InputError):
        run_gtsam_mapper(tmp_path / "missing.db", None, progress=False)


def test_bench_scene_row_and_table():
    spec = bench.SceneSpec(layout="two-rooms", num_views=8, seed=2, width=1024, num_points=1500)
    row = bench.bench_scene(spec, ["gtsam"])
    result = row["mappers"]["gtsam"]
    assert result["registered"] == 8 and result["median_position_error_m"] < 0.02
    assert "bundle_adjustment" in result["seconds"] and result["seconds"]["total"] > 0
    assert "two-rooms/8/s2" in bench.format_table([row])
    assert bench.summarize([row])["gtsam"]["registered"] == 8


def test_pixel_noise_covariance_matches_monte_carlo_in_gtsam_tangent_basis():
    """Pixel-isotropic noise, pushed through the ERP projection, has the covariance the BA weights with
    (in the basis of GTSAM's residual, measured.localCoordinates(projected)); near a pole east-west shrinks."""
    import gtsam

    from edm_sfm import sphere
    from edm_sfm.sfm.bundle import pixel_noise_covariances

    width, height, rng = 1024, 512, np.random.default_rng(0)
    for uv in [(300.5, 256.0), (900.0, 60.0), (40.0, 470.0)]:
        bearing = sphere.pixel_to_bearing(np.array([uv]), width, height)[0]
        measured = gtsam.Unit3(bearing)
        noisy = sphere.pixel_to_bearing(np.array(uv) + rng.normal(0, 1.0, (4000, 2)), width, height)
        local = np.array([measured.localCoordinates(gtsam.Unit3(b)) for b in noisy])
        predicted = pixel_noise_covariances(bearing[None], 2 * np.pi / width)[0]
        assert np.allclose(np.cov(local.T), predicted, rtol=0.1, atol=0.1 * predicted.max())
    north, east = np.linalg.eigvalsh(pixel_noise_covariances(sphere.pixel_to_bearing(
        np.array([[900.0, 60.0]]), width, height), 1.0)[0])[::-1]
    assert east / north == pytest.approx(np.cos(np.radians(90 - 60 * 180 / 512)) ** 2, rel=1e-6)


def test_symmetric_room_confusions_pass_two_view_checks_but_not_the_mapper(tmp_path):
    """Wrong pairs under a false motion with translation (the room turned 180°) are verified "ok" pair by pair;
    the mapper's cycle and rotation checks still reject them and every pose stays right."""
    spec = bench.SceneSpec(layout="hall", num_views=12, seed=2, width=1024, num_points=2500, wrong_pairs=3,
                           outlier_ratio=0.3, wrong_kind="symmetric")
    data = bench.make_database(tmp_path / "database.db", spec)
    assert data["counts"]["wrong_pairs"] == 3 and data["counts"]["pure_rotation"] == 0
    rec, stats = run_gtsam_mapper(tmp_path / "database.db", None, progress=False)
    ev = evaluate_poses(bench.model_poses(rec), data["poses"])
    assert rec.num_reg_images() == spec.num_views and ev["max_position_error"] < 0.05


def test_without_baseline_lengths_the_model_grows_from_the_best_pair(database, monkeypatch):
    """No two pairs share tracks enough to give a length ratio (sparse matches on plain walls): instead of placing
    every image by translation directions alone, the mapper keeps the best-supported pair and poses the others
    against its points, round after round; all images come back accurate."""
    from edm_sfm.sfm import baseline_lengths

    monkeypatch.setattr(baseline_lengths, "length_ratios", lambda graph, tracks: [])
    path, data = database
    rec, stats = run_gtsam_mapper(path, None, GtsamMapperOptions(resection_rounds=8), progress=False)
    assert (stats["counts"]["pose_graph"]["positioned_from_lengths"] == 2
            and "seed_pair" in stats["counts"]["pose_graph"])
    assert rec is not None and rec.num_reg_images() == SPEC.num_views
    ev = evaluate_poses(bench.model_poses(rec), data["poses"])
    assert ev["max_position_error"] < 0.05 and ev["median_rotation_error_deg"] < 0.2


def test_each_stage_is_reported_once(database, capsys, caplog):
    """With progress on, a stage is one line on stderr and not also a log record (it used to be both)."""
    import logging

    caplog.set_level(logging.INFO)
    path, _ = database
    run_gtsam_mapper(path, None, progress=True)
    err = capsys.readouterr().err
    logged = [r.getMessage() for r in caplog.records if "gtsam mapper: view_graph" in r.getMessage()]
    assert err.count("gtsam mapper: view_graph") == 1 and not logged
