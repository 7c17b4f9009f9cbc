"""The edm-sfm command end to end: reconstruct the sample, resume, draw matches, reject bad input."""

import json
import subprocess
import sys

import cv2
import numpy as np
import open3d as o3d
import pycolmap
import pytest

from edm_sfm.demo import estimated_poses
from edm_sfm.evaluation import evaluate_poses


def edm_sfm(*args, check_rc=None):
    result = subprocess.run([sys.executable, "-m", "edm_sfm.cli", *map(str, args)], capture_output=True, text=True)
    if check_rc is not None:
        assert result.returncode == check_rc, result.stderr[-2000:]
    return result


@pytest.fixture(scope="module")
def reconstruction(sample, tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    edm_sfm("reconstruct", sample["out_dir"] / "images", out, "--matcher", "sift", "-q", check_rc=0)
    return out


def test_reconstruct_registers_every_panorama_accurately(sample, reconstruction):
    report = json.loads((reconstruction / "report.json").read_text())
    assert report["images"] == report["registered"] == len(sample["names"]) and report["left_out"] == {}
    assert set(report["timings_s"]) >= {"load_images", "matching", "mapping"}
    metrics = evaluate_poses(estimated_poses(reconstruction / "sparse" / "0"), sample["poses"])
    assert metrics["median_position_error"] < 0.02 * sample["scene_extent"]
    assert metrics["median_rotation_error_deg"] < 1.0


def test_outputs_open_in_colmap_and_open3d(reconstruction):
    model = pycolmap.Reconstruction(str(reconstruction / "sparse" / "0"))
    camera = next(iter(model.cameras.values()))
    assert camera.model == pycolmap.CameraModelId.EQUIRECTANGULAR and list(camera.params) == [1024, 512]
    assert model.num_points3D() > 500 and (reconstruction / "sparse" / "0_text" / "images.txt").exists()
    cloud = o3d.io.read_point_cloud(str(reconstruction / "points.ply"))
    assert len(cloud.points) == model.num_points3D() and cloud.has_colors()
    assert np.asarray(cloud.colors).std() > 0.05  # real colours, not all black
    with pycolmap.Database.open(str(reconstruction / "database.db")) as db:
        assert db.num_images() == model.num_reg_images() and db.num_verified_image_pairs() > 0


def test_rerun_resumes_without_matching_again(sample, reconstruction):
    edm_sfm("reconstruct", sample["out_dir"] / "images", reconstruction, "--matcher", "sift", "-q", check_rc=0)
    report = json.loads((reconstruction / "report.json").read_text())
    assert report["pairs"]["matched"] == 0 and report["pairs"]["selected"] == 45
    assert report["pairs"]["ok"] == 45 and report["pairs"]["median_inliers"] > 100
    assert report["registered"] == 10


@pytest.mark.parametrize("mapper", ["colmap-global", "gtsam"])
def test_other_mappers_on_the_same_database(sample, reconstruction, tmp_path, mapper):
    out = tmp_path / mapper
    out.mkdir()
    (out / "database.db").write_bytes((reconstruction / "database.db").read_bytes())
    edm_sfm("reconstruct", sample["out_dir"] / "images", out, "--matcher", "sift", "--mapper", mapper, "-q", check_rc=0)
    metrics = evaluate_poses(estimated_poses(out / "sparse" / "0"), sample["poses"])
    assert all(v is not None for v in metrics["per_image"].values())
    assert metrics["median_position_error"] < 0.02 * sample["scene_extent"]


def test_match_draws_the_pair(sample, tmp_path):
    a, b = sample["images"][0], sample["images"][1]
    result = edm_sfm("match", a, b, "--out", tmp_path / "viz.png", "--max-size", "512", check_rc=0)
    assert "inliers" in result.stdout
    viz = cv2.imread(str(tmp_path / "viz.png"))
    assert viz.shape == (512, 512, 3)


def test_help_teaches():
    for command in ("reconstruct", "match", "demo"):
        assert "usage: edm-sfm " + command in edm_sfm(command, "--help", check_rc=0).stdout
    assert "examples:" in edm_sfm("--help", check_rc=0).stdout


@pytest.mark.parametrize("bad", [("--matcher", "sift", "--scale-from", "camera-height=tall"),
                                 ("--matcher", "aliked", "--detect-scale", "9"),
                                 ("--matcher", "aliked+sift", "--detect-scale", "twice")])
def test_bad_option_exits_2_before_work(sample, tmp_path, bad):
    result = edm_sfm("reconstruct", sample["out_dir"] / "images", tmp_path / "out", "--mapper", "gtsam", *bad,
                     check_rc=2)
    assert result.stderr.startswith("edm-sfm: error: ") and "Traceback" not in result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("bad", ["empty", "not_2_to_1", "corrupt_jpeg", "not_an_image", "missing"])
def test_bad_input_exits_2_with_one_line(tmp_path, bad):
    folder = tmp_path / "images"
    folder.mkdir()
    good = np.random.default_rng(0).integers(0, 255, (64, 128, 3), dtype=np.uint8)
    if bad != "empty":
        cv2.imwrite(str(folder / "good.jpg"), good)
    if bad == "not_2_to_1":
        cv2.imwrite(str(folder / "square.png"), good[:, :64])
    elif bad == "corrupt_jpeg":
        data = (folder / "good.jpg").read_bytes()
        (folder / "cut.jpg").write_bytes(data[: len(data) // 2])
    elif bad == "not_an_image":
        (folder / "notes.txt").write_text("not a panorama")
    elif bad == "missing":
        folder = tmp_path / "nowhere"
    result = edm_sfm("reconstruct", folder, tmp_path / "out", check_rc=2)
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("edm-sfm: error: ")
    assert not (tmp_path / "out" / "database.db").exists()


def test_reconstruct_with_edm_weights_writes_dense_matches(sample, tmp_path):
    """--matcher edm --weights FILE runs the whole path (dense matches -> quantised keypoints -> database);
    untrained weights match nothing useful, so this checks the plumbing, not accuracy."""
    from dataclasses import replace

    import torch

    from edm_sfm.matching.edm.model import CONFIGS, EDM, save_weights

    torch.manual_seed(0)
    weights = tmp_path / "untrained.safetensors"
    model = EDM(CONFIGS["small"])
    model.config = replace(model.config, size=(128, 64))
    save_weights(model, weights)
    images = tmp_path / "images"
    images.mkdir()
    for path in sample["images"][:3]:
        (images / path.name).write_bytes(path.read_bytes())
    out = tmp_path / "out"
    result = edm_sfm("reconstruct", images, out, "--matcher", "edm", "--weights", weights, "-q")
    assert result.returncode in (0, 1) and "Traceback" not in result.stderr, result.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["pairs"]["matched"] == 3 and report["options"]["matcher"] == "edm"


def test_building_the_cli_loads_no_heavy_library():
    """`edm-sfm --help` and argument errors stay fast: torch, open3d and gtsam load only in the commands."""
    import subprocess
    import sys

    code = ("import sys, edm_sfm.cli as c; c.build_parser(); "
            "print(sorted(m for m in ('torch', 'open3d', 'gtsam') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
