"""Export for Gaussian-splatting / NeRF tools: a PINHOLE COLMAP model of virtual views that pycolmap reads,
whose points reproject onto their observations and see the panorama's colours, and a transforms.json with
the same poses; the dense cloud placed in the views where the depth maps say it is visible; the panoramas
themselves for nerfstudio's EQUIRECTANGULAR camera. The numbers come from :mod:`edm_sfm.bench.export`."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import open3d as o3d
import pycolmap
import pytest

from edm_sfm.bench.export import check_colmap, check_cubemap, check_ply, check_transforms, nerfstudio_rays
from edm_sfm.cli import main
from edm_sfm.colmap.mapping import registered_poses, write_ply
from edm_sfm.dense.cloud import depth_to_points
from edm_sfm.dense.pipeline import recorded_images
from edm_sfm.errors import InputError
from edm_sfm.export import OPENGL_FROM_OPENCV, coverage, export, view_set
from edm_sfm.fileio import write_json
from edm_sfm.geometry.poses import camera_center
from edm_sfm.geometry.similarity import align_sim3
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


@pytest.fixture(scope="module")
def dense_model(model, sample, tmp_path_factory):
    """A copy of ``model`` with what ``edm-sfm dense`` writes, made from the sample's true depth (128 x 64,
    scaled into the model's frame): ``dense/depth/*.npy``, ``dense/points.ply`` with 200 points put behind
    the walls (no panorama can see them), and a 12-triangle ``dense/mesh.ply``. The depth map of the second
    panorama is then halved, as if something stood in front of everything it sees."""
    rec_dir, _ = model
    out = tmp_path_factory.mktemp("dense") / "rec"
    shutil.copytree(rec_dir, out)
    poses = registered_poses(pycolmap.Reconstruction(str(out / "sparse" / "0")))
    names = sorted(poses)
    true_centres = np.array([camera_center(*sample["poses"][n]) for n in names])
    scale, _, _ = align_sim3(true_centres, np.array([camera_center(*poses[n]) for n in names]))
    (out / "dense" / "depth").mkdir(parents=True)
    xyz, rgb = [], []
    for k, name in enumerate(names):
        depth = np.load(sample["out_dir"] / "depth" / (name.rsplit(".", 1)[0] + ".npy"))[4::8, 4::8] * scale
        points, colours = depth_to_points(depth, read_rgb(sample["out_dir"] / "images" / name, 128), *poses[name])
        xyz.append(points)
        rgb.append(colours)
        if k == 0:  # the far pixels of the horizon rows (walls), pushed 1.6 times as far: behind the walls
            assert len(points) == depth.size  # the room is closed: every pixel has a depth
            far = np.argsort(depth[30:34].ravel())[-200:]
            centre = camera_center(*poses[name])
            behind = centre + 1.6 * (points[30 * 128:34 * 128][far] - centre)
            xyz.append(behind)
            rgb.append(np.full((200, 3), 255, np.uint8))
        np.save(out / "dense" / "depth" / f"{name}.npy", (depth / 2 if k == 1 else depth).astype(np.float32))
    write_ply(out / "dense" / "points.ply", np.concatenate(xyz), np.concatenate(rgb))
    write_json(out / "dense" / "report.json", {"voxel_size": 0.0})
    box = o3d.geometry.TriangleMesh.create_box()
    o3d.io.write_triangle_mesh(str(out / "dense" / "mesh.ply"), box)
    return out, behind, names


def test_colmap_pinhole_views_reproject_and_see_the_panoramas_colours(model, tmp_path):
    rec_dir, images = model
    summary = export(rec_dir, tmp_path / "out", "colmap-pinhole", "cube", size=256, progress=False)
    original = pycolmap.Reconstruction(str(rec_dir / "sparse" / "0"))
    check = check_colmap(tmp_path / "out", original, images, "cube", 90.0)
    exported = pycolmap.Reconstruction(str(tmp_path / "out" / "sparse" / "0"))
    assert summary["views"] == 6 * original.num_reg_images() == check["images"]
    assert check["cameras_pinhole"] and check["image_files_wrong"] == 0
    assert exported.num_rigs() == 1 and exported.num_frames() == original.num_reg_images()  # a panorama = a frame
    assert check["observations"] > 100 and check["reprojection_max_px"] < 0.5
    assert check["colour_view_vs_panorama_median"] <= 3.0  # of 255: resampling and JPEG (measured 2.0)
    assert check["rig_to_panorama_pose_error"] < 1e-9
    assert summary["coverage"] == 1.0


def test_nerfstudio_poses_are_the_colmap_ones_in_opengl_axes_and_go_back_to_the_panoramas(model, tmp_path):
    rec_dir, images = model
    export(rec_dir, tmp_path / "ns", "nerfstudio", "ring12", size=128, progress=False)
    transforms = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    original = pycolmap.Reconstruction(str(rec_dir / "sparse" / "0"))
    check = {**check_transforms(tmp_path / "ns", original),
             **check_colmap(tmp_path / "ns", original, images, "ring12", 90.0)}
    assert transforms["camera_model"] == "OPENCV" and check["frames"] == 12 * original.num_reg_images()
    assert check["frame_files_wrong"] == 0 and check["ply_file"]
    assert check["transforms_pose_error"] < 1e-9 and check["rig_to_panorama_pose_error"] < 1e-9
    assert check["nerfstudio_ray_error_deg"] < 1e-6
    views = {v.name: v for v in view_set("ring12")}  # the same, spelled out for one frame
    frame = transforms["frames"][0]
    stem, view = frame["file_path"].removeprefix("images/").removesuffix(".jpg").split("__")
    pano = next(im for im in original.images.values() if im.name.startswith(stem + "."))
    R_pano = pano.cam_from_world().rotation.matrix()
    c2w = np.asarray(frame["transform_matrix"])
    assert np.allclose(c2w[:3, :3], (views[view].erp_from_view.T @ R_pano).T @ OPENGL_FROM_OPENCV, atol=1e-9)
    assert np.allclose(c2w[:3, 3], camera_center(R_pano, pano.cam_from_world().translation), atol=1e-9)


def test_n_horizon_views_with_zenith_and_nadir(model, tmp_path):
    views = view_set("6", 90.0)
    assert [v.name for v in views] == ["y000", "y060", "y120", "y180", "y240", "y300", "up", "down"]
    forward = np.array([v.erp_from_view @ [0.0, 0.0, 1.0] for v in views])
    assert np.allclose(np.degrees(np.arctan2(forward[:6, 0], forward[:6, 2])) % 360, np.arange(0, 360, 60))
    assert np.allclose(forward[6:], [[0, -1, 0], [0, 1, 0]])  # y is down: up is -y
    assert coverage(view_set("8", 90.0), 90.0) == 1.0 and coverage(view_set("6", 100.0), 100.0) == 1.0
    assert 0.99 < coverage(views, 90.0) < 1.0  # slivers between the horizon views' corners and the polar views
    assert coverage(view_set("6", 60.0), 60.0) < 0.95
    for kind, fov in (("5", 70.0), ("2", 170.0), ("37", 90.0), ("eight", 90.0)):
        with pytest.raises(InputError):
            view_set(kind, fov)
    rec_dir, images = model
    summary = export(rec_dir, tmp_path / "n", "colmap-pinhole", "5", size=64, fov_deg=90.0, progress=False)
    original = pycolmap.Reconstruction(str(rec_dir / "sparse" / "0"))
    check = check_colmap(tmp_path / "n", original, images, "5", 90.0)
    assert summary["views"] == 7 * original.num_reg_images() == check["images"] and check["image_files_wrong"] == 0
    assert check["reprojection_max_px"] < 0.5 and check["rig_to_panorama_pose_error"] < 1e-9


def test_nerfstudio_equirectangular_rays_go_through_the_models_points(model, tmp_path):
    rec_dir, images = model
    summary = export(rec_dir, tmp_path / "erp", "nerfstudio", "erp", progress=False)
    document = json.loads((tmp_path / "erp" / "transforms.json").read_text())
    original = pycolmap.Reconstruction(str(rec_dir / "sparse" / "0"))
    check = check_transforms(tmp_path / "erp", original)
    assert summary["views"] == original.num_reg_images() == check["frames"]
    assert document["camera_model"] == "EQUIRECTANGULAR" and check["frame_files_wrong"] == 0
    assert (document["w"], document["h"], document["fl_x"], document["fl_y"]) == (1024, 512, 512.0, 512.0)
    assert check["transforms_pose_error"] < 1e-9 and check["nerfstudio_ray_error_deg"] < 1e-9
    # independent of this package's bearings: nerfstudio's ray through a point's pixel passes through the point
    gaps = []
    for frame in document["frames"]:
        image = next(im for im in original.images.values() if f"images/{im.name}" == frame["file_path"])
        assert (tmp_path / "erp" / frame["file_path"]).read_bytes() == (images / image.name).read_bytes()
        xyz = np.array([original.points3D[p.point3D_id].xyz for p in image.points2D if p.has_point3D()])
        local = np.asarray(image.cam_from_world() * xyz)
        pixels = bearing_to_pixel(local / np.linalg.norm(local, axis=1, keepdims=True), 1024, 512)
        rays = nerfstudio_rays({**document, **frame}, pixels, "EQUIRECTANGULAR")
        towards = xyz - np.asarray(frame["transform_matrix"])[:3, 3]
        gaps.append(np.linalg.norm(rays - towards / np.linalg.norm(towards, axis=1, keepdims=True), axis=1))
    assert len(np.concatenate(gaps)) > 100 and np.concatenate(gaps).max() < 1e-9
    assert main(["export", str(rec_dir), str(tmp_path / "x"), "--views", "erp"]) == 2  # not for COLMAP


def test_dense_points_are_observed_only_where_the_depth_maps_see_them(dense_model, tmp_path):
    out, behind, names = dense_model
    cloud = len(o3d.io.read_point_cloud(str(out / "dense" / "points.ply")).points)
    summary = export(out, tmp_path / "d", "colmap-pinhole", "cube", size=128, points="dense", progress=False)
    original = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    check = check_colmap(tmp_path / "d", original, recorded_images(out), "cube", 90.0)
    assert summary["points_source"] == cloud and 0.5 * cloud < summary["points3D"] < cloud
    assert check["reprojection_max_px"] < 0.5 and check["colour_view_vs_panorama_median"] <= 3.0
    assert check["colour_point_vs_view_median"] <= 6.0  # the point's own colour: seen, not hidden
    exported = pycolmap.Reconstruction(str(tmp_path / "d" / "sparse" / "0"))
    xyz = np.array([p.xyz for p in exported.points3D.values()])
    assert np.min(np.linalg.norm(xyz[:, None] - behind[None], axis=2)) > 1e-6  # none of those behind the walls
    seen = {im.name: im.num_points3D for im in exported.images.values()}
    per_pano = {n: sum(c for k, c in seen.items() if k.startswith(n.rsplit(".", 1)[0] + "__")) for n in names}
    assert min(c for n, c in per_pano.items() if n != names[1]) > 1000
    # the second panorama's depth map says something nearer hides all it sees: a few at depth edges only, where a
    # near point meets the halved far depth
    assert per_pano[names[1]] < 10, per_pano
    few = export(out, tmp_path / "few", "nerfstudio", "cube", size=32, points="dense", progress=False,
                 max_points=3000)
    again = export(out, tmp_path / "again", "nerfstudio", "cube", size=32, points="dense", progress=False,
                   max_points=3000)
    assert few["points3D"] <= 3000 and few["points3D"] == again["points3D"]  # seed 0: the same subset
    assert len(o3d.io.read_point_cloud(str(tmp_path / "few" / "points.ply")).points) == 3000


def test_ply_has_the_dense_cloud_and_the_mesh(dense_model, model, tmp_path):
    out, _, _ = dense_model
    summary = export(out, tmp_path / "p", "ply", points="dense", progress=False)
    check = check_ply(tmp_path / "p")
    assert summary["mesh"] and check["mesh_triangles"] == 12 and check["ply_coloured"]
    assert check["ply_points"] == len(o3d.io.read_point_cloud(str(out / "dense" / "points.ply")).points)
    rec_dir, _ = model  # no dense folder: the sparse points, and no mesh
    summary = export(rec_dir, tmp_path / "s", "ply", progress=False)
    assert summary["mesh"] is None and check_ply(tmp_path / "s")["ply_points"] == len(
        pycolmap.Reconstruction(str(rec_dir / "sparse" / "0")).points3D)


def test_export_without_a_model_is_one_line_exit_2(tmp_path, capsys):
    assert main(["export", str(tmp_path), str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "no model" in lines[0]


def test_dense_export_without_a_dense_cloud_is_one_line_exit_2(model, tmp_path, capsys):
    rec_dir, _ = model
    assert main(["export", str(rec_dir), str(tmp_path / "out"), "--points", "dense"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "no dense cloud" in lines[0]


def test_cubemaps_are_six_faces_posed_about_the_panorama(model, tmp_path):
    rec_dir, images = model
    summary = export(rec_dir, tmp_path / "cm", "cubemap", size=64, progress=False)
    original = pycolmap.Reconstruction(str(rec_dir / "sparse" / "0"))
    check = check_cubemap(tmp_path / "cm", original, images)
    assert summary["views"] == 6 * original.num_reg_images() == check["faces"] and check["face_files_wrong"] == 0
    assert check["face_to_panorama_pose_error"] < 1e-9
    assert check["colour_samples"] > 100 and check["colour_view_vs_panorama_median"] <= 6.0  # 64 px faces


def test_bench_export_prints_the_checks(model, capsys):
    rec_dir, _ = model
    assert main(["bench", "export", str(rec_dir), "--format", "nerfstudio", "--views", "erp", "--json", "-q"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["camera_model"] == "EQUIRECTANGULAR" and result["disk_mb"] > 0 and result["seconds"] > 0
    assert math.isfinite(result["nerfstudio_ray_error_deg"]) and result["frame_files_wrong"] == 0


def test_masks_follow_the_maps_own_nadir_cap_and_user_masks(model, tmp_path):
    """The views' masks are the masks the map was matched with: its --mask-nadir cap and its --masks folder."""
    import cv2

    out, images = model
    copy = tmp_path / "rec"
    shutil.copytree(out, copy)
    user = tmp_path / "user_masks"
    user.mkdir()
    first = sorted(p.name for p in images.iterdir())[0]
    blocked = np.full((256, 512), 255, np.uint8)
    blocked[:, 64:192] = 0  # a quarter of the first panorama's longitudes, centred on a side face
    cv2.imwrite(str(user / f"{first}.png"), blocked)
    report = json.loads((copy / "report.json").read_text())
    report["options"].update({"mask_nadir": 30.0, "mask_dir": str(user)})
    write_json(copy / "report.json", report)
    export(copy, tmp_path / "d", views="cube", size=64, progress=False)
    masks = tmp_path / "d" / "masks"
    stems = sorted({p.name.split("__")[0] for p in masks.iterdir()})
    assert len(stems) == 5  # every panorama has the nadir cap
    down = cv2.imread(str(masks / f"{stems[1]}__down.jpg.png"), cv2.IMREAD_GRAYSCALE)
    front = cv2.imread(str(masks / f"{stems[1]}__front.jpg.png"), cv2.IMREAD_GRAYSCALE)
    # a 30 degree cap in a 90 degree face: a disc of radius tan 30 / tan 45 of the half-width, 26 % of the face
    assert down[32, 32] == 0 and down[0, 0] == 255 and 0.2 < (down == 0).mean() < 0.32 and (front == 255).all()
    blocked_views = [(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) == 0).mean()
                     for p in sorted(masks.glob(f"{stems[0]}__*.png")) if "down" not in p.name and "up" not in p.name]
    assert max(blocked_views) > 0.9  # the user's mask covers one side face of the first panorama
