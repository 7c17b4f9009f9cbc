"""Export for Gaussian-splatting / NeRF tools: a PINHOLE COLMAP model of virtual views that pycolmap reads,
whose points reproject onto their observations and see the panorama's colours, and a transforms.json with
the same poses."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pycolmap
import pytest

from edm_sfm.cli import main
from edm_sfm.export import OPENGL_FROM_OPENCV, export, view_set
from edm_sfm.images import read_rgb
from edm_sfm.sfm.pipeline import ReconstructOptions, reconstruct
from edm_sfm.sphere import bearing_to_pixel


@pytest.fixture(scope="module")
def model(sample, tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    images = root / "images"
    images.mkdir()
    for name in sample["names"][:5]:
        shutil.copy(sample["out_dir"] / "images" / name, images / name)
    reconstruct(images, root / "rec", ReconstructOptions(matcher="sift", max_size=512), progress=False)
    return root / "rec", images


def test_colmap_pinhole_views_reproject_and_see_the_panoramas_colours(model, tmp_path):
    rec_dir, images = model
    summary = export(rec_dir, tmp_path / "out", "colmap-pinhole", "cube", size=256, progress=False)
    exported = pycolmap.Reconstruction(str(tmp_path / "out" / "sparse" / "0"))
    original = pycolmap.Reconstruction(str(rec_dir / "sparse" / "0"))
    assert summary["views"] == 6 * original.num_reg_images() == exported.num_reg_images()
    assert {c.model for c in exported.cameras.values()} == {pycolmap.CameraModelId.PINHOLE}
    assert exported.num_rigs() == 1 and exported.num_frames() == original.num_reg_images()  # a panorama = a frame
    errors, colour_gaps = [], []
    panoramas = {im.name.rsplit(".", 1)[0]: (im, read_rgb(images / im.name).astype(float))
                 for im in original.images.values()}
    for image in exported.images.values():
        picture = cv2.cvtColor(cv2.imread(str(tmp_path / "out" / "images" / image.name)), cv2.COLOR_BGR2RGB)
        assert picture.shape == (256, 256, 3)
        camera = exported.cameras[image.camera_id]
        pano, rgb = panoramas[image.name.split("__")[0]]
        for point2D in image.points2D:
            xyz = exported.points3D[point2D.point3D_id].xyz
            uv = camera.img_from_cam(image.cam_from_world() * xyz)
            errors.append(np.linalg.norm(uv - point2D.xy))
            local = pano.cam_from_world() * xyz
            p = bearing_to_pixel(local / np.linalg.norm(local), rgb.shape[1], rgb.shape[0])
            here = picture[int(uv[1]), int(uv[0])].astype(float)
            colour_gaps.append(np.abs(here - rgb[int(p[1]) % rgb.shape[0], int(p[0]) % rgb.shape[1]]).mean())
    assert len(errors) > 100 and max(errors) < 0.5
    assert np.median(colour_gaps) <= 3.0, np.median(colour_gaps)  # of 255: resampling and JPEG (measured 2.0)


def test_nerfstudio_poses_are_the_colmap_ones_in_opengl_axes_and_go_back_to_the_panoramas(model, tmp_path):
    rec_dir, _ = model
    export(rec_dir, tmp_path / "ns", "nerfstudio", "ring12", size=128, progress=False)
    transforms = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    exported = pycolmap.Reconstruction(str(tmp_path / "ns" / "sparse" / "0"))
    model_images = pycolmap.Reconstruction(str(rec_dir / "sparse" / "0")).images.values()
    original = {im.name.rsplit(".", 1)[0]: im for im in model_images}
    by_name = {im.name: im for im in exported.images.values()}
    views = {v.name: v for v in view_set("ring12")}
    assert len(transforms["frames"]) == 12 * len(original) and transforms["camera_model"] == "OPENCV"
    for frame in transforms["frames"]:
        name = frame["file_path"].removeprefix("images/")
        pose = by_name[name].cam_from_world()
        R, t = np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)
        c2w = np.asarray(frame["transform_matrix"])
        assert np.allclose(c2w[:3, :3], R.T @ OPENGL_FROM_OPENCV, atol=1e-9)
        assert np.allclose(c2w[:3, 3], -R.T @ t, atol=1e-9)
        stem, view = name.removesuffix(".jpg").split("__")
        pano = original[stem].cam_from_world()
        assert np.allclose(views[view].erp_from_view @ R, pano.rotation.matrix(), atol=1e-9)
        assert np.allclose(views[view].erp_from_view @ t, pano.translation, atol=1e-9)


def test_export_without_a_model_is_one_line_exit_2(tmp_path, capsys):
    assert main(["export", str(tmp_path), str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "no model" in lines[0]


def test_cubemaps_are_six_faces_posed_about_the_panorama(model, tmp_path):
    rec_dir, _ = model
    summary = export(rec_dir, tmp_path / "cm", "cubemap", size=64, progress=False)
    record = json.loads((tmp_path / "cm" / "cubemaps.json").read_text())
    original = pycolmap.Reconstruction(str(rec_dir / "sparse" / "0"))
    assert summary["views"] == 6 * original.num_reg_images() == 6 * len(record["panoramas"])
    faces = {v.name: v for v in view_set("cube")}
    for image in original.images.values():
        for face, entry in record["panoramas"][image.name].items():
            assert cv2.imread(str(tmp_path / "cm" / entry["file"])).shape == (64, 64, 3)
            R = np.asarray(entry["rotation"])
            assert np.allclose(faces[face].erp_from_view @ R, image.cam_from_world().rotation.matrix(), atol=1e-9)
