"""Synthetic ERP scenes: geometry builders, renderer (depth, colour consistency), trajectory, sample folder."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from edm_sfm import sphere
from edm_sfm.data import mesh, pose_files, render, sample
from edm_sfm.geometry.poses import camera_center

W, H = 384, 192  # small renders keep the suite fast


@pytest.fixture(scope="module")
def scene() -> mesh.Scene:
    return sample.sample_scene(0)


def lift(depth: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World points (H, W, 3) of every pixel: depth along its bearing, then world_from_cam."""
    h, w = depth.shape
    cam = sphere.bearing_grid(w, h) * depth[..., None]
    return (cam - t) @ R  # row form of R.T @ (X - t)


def test_builders_face_the_right_way() -> None:
    b = mesh.box((0, -1, 0), (2, 0, 1), 0)
    centres = b.vertices[b.triangles].mean(1)
    assert np.all(np.einsum("ij,ij->i", b.normals(), centres - (1.0, -0.5, 0.5)) > 0)  # outwards
    r = mesh.room(6, 5, 2.7, 0, 1, 2)
    centres = r.vertices[r.triangles].mean(1)
    assert np.all(np.einsum("ij,ij->i", r.normals(), centres - (0.0, -1.35, 0.0)) < 0)  # inwards
    c = mesh.cylinder((0, 0, 0), 0.5, 1.0, 0, segments=16)
    side = c.triangles[: 2 * 16]
    mid = c.vertices[side].mean(1)
    radial = mid * (1, 0, 1)
    assert np.all(np.einsum("ij,ij->i", c.normals()[: 2 * 16], radial) > 0)
    floor_u, floor_v = mesh.face_axes(np.array([0.0, -1.0, 0.0]))
    assert np.allclose(np.cross(floor_u, floor_v), (0, -1, 0))
    wall_u, wall_v = mesh.face_axes(np.array([1.0, 0.0, 0.0]))
    assert np.allclose(wall_v, (0, 1, 0))  # texture rows run down the wall: pictures stand upright


def test_depth_is_distance_along_the_ray(scene: mesh.Scene) -> None:
    R, t = np.eye(3), -np.array([0.0, -1.5, 0.0])  # level camera at the room centre, 1.5 m high
    rgb, depth = render.render_erp(scene, R, t, W, H, supersample=1)
    assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8 and depth.dtype == np.float32
    # pixels looking at the free part of the wall x = +3 (theta 90..100 deg, |phi| < 20 deg)
    uv = sphere.pixel_grid(W, H)
    theta = (uv[..., 0] / W - 0.5) * 2 * math.pi
    phi = (uv[..., 1] / H - 0.5) * math.pi
    sel = (theta > math.radians(90)) & (theta < math.radians(100)) & (np.abs(phi) < math.radians(20))
    expected = 3.0 / (np.sin(theta) * np.cos(phi))
    np.testing.assert_allclose(depth[sel], expected[sel], rtol=1e-5)
    # every lifted pixel of a trajectory view lies on the triangle its ray hit
    R, t = sample.sample_trajectory(0, 2)[1]
    hits = render.cast_erp_rays(scene, R, t, W, H)
    _, depth = render.render_erp(scene, R, t, W, H, supersample=2)
    assert depth.min() > 0  # a closed room: every ray hits
    points = lift(depth, R, t).reshape(-1, 3)
    corners = scene.mesh.vertices[scene.mesh.triangles[hits["tri"].ravel()]]
    normals = scene.mesh.normals()[hits["tri"].ravel()]
    off_plane = np.abs(np.einsum("ij,ij->i", points - corners[:, 0], normals))
    assert off_plane.max() < 2e-5
    e1, e2, p = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0], points - corners[:, 0]
    gram = np.stack([np.stack([(e1 * e1).sum(1), (e1 * e2).sum(1)], 1),
                     np.stack([(e1 * e2).sum(1), (e2 * e2).sum(1)], 1)], 1)
    bary = np.linalg.solve(gram, np.stack([(p * e1).sum(1), (p * e2).sum(1)], 1)[..., None])[..., 0]
    assert np.all(bary > -1e-4) and np.all(bary.sum(1) < 1 + 1e-4)  # inside the triangle
    np.testing.assert_allclose(bary, hits["bary"].reshape(-1, 2), atol=1e-3)


def test_upright(scene: mesh.Scene) -> None:
    R, t = sample.sample_trajectory(0, 1)[0]
    _, depth = render.render_erp(scene, R, t, W, H, supersample=1)
    camera_height = -camera_center(R, t)[1]
    bottom, top = depth[-1].mean(), depth[0].mean()  # rows next to the poles
    assert abs(bottom - camera_height) < 0.05  # floor (or the 12 mm rug) below
    assert abs(top - (sample.ROOM_SIZE[2] - camera_height)) < 0.08  # ceiling (or a lamp panel) above


def test_colours_agree_between_views(scene: mesh.Scene) -> None:
    (R0, t0), (R1, t1) = sample.sample_trajectory(0, 2)
    rgb0, depth0 = render.render_erp(scene, R0, t0, W, H)
    rgb1, depth1 = render.render_erp(scene, R1, t1, W, H)
    world = lift(depth0, R0, t0)
    cam1 = world @ R1.T + t1
    uv1 = sphere.bearing_to_pixel(cam1, W, H)
    col = np.clip(np.floor(uv1[..., 0]).astype(int), 0, W - 1)
    row = np.clip(np.floor(uv1[..., 1]).astype(int), 0, H - 1)
    # visible in view 1 (depth agrees) and away from depth edges in view 0
    range1 = np.linalg.norm(cam1, axis=-1)
    visible = np.abs(depth1[row, col] - range1) < 0.01 * range1
    edges = cv2.dilate((np.abs(cv2.Laplacian(depth0, cv2.CV_32F)) > 0.05).astype(np.uint8), np.ones((5, 5)))
    sel = visible & (edges == 0)
    assert sel.mean() > 0.5
    mx = (uv1[..., 0] - 0.5).astype(np.float32)
    my = (uv1[..., 1] - 0.5).astype(np.float32)
    warped = cv2.remap(rgb1.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    diff = np.abs(warped - rgb0).max(-1)[sel]
    # measured: median 1.8, mean 3.4; the same images misaligned by 3 px give median 5.8, mean 14
    assert np.median(diff) < 3 and np.mean(diff) < 6, (np.median(diff), np.mean(diff))
    assert abs(warped[sel].mean() - rgb0[sel].mean()) < 1.5  # no view-dependent shading bias


def test_trajectory_is_a_plausible_walk() -> None:
    for seed in (0, 1, 2):
        poses = sample.sample_trajectory(seed, 12)
        centres = np.array([camera_center(R, t) for R, t in poses])
        heights = -centres[:, 1]
        assert np.all((heights >= 1.2) & (heights <= 1.7))
        baselines = np.linalg.norm(np.diff(centres, axis=0), axis=1)
        assert np.all((baselines >= 0.3) & (baselines <= 1.0)), baselines
        for R, _ in poses:
            up = R.T @ np.array([0.0, -1.0, 0.0])  # the camera's up axis in the world
            assert math.degrees(math.acos(min(1.0, -up[1]))) <= 3.0 + 1e-9
            assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) > 0
        for x0, z0, x1, z1 in sample._OBSTACLES.values():
            dx = np.maximum(np.maximum(x0 - centres[:, 0], centres[:, 0] - x1), 0)
            dz = np.maximum(np.maximum(z0 - centres[:, 2], centres[:, 2] - z1), 0)
            assert np.all(np.hypot(dx, dz) >= 0.25)
        half = np.array(sample.ROOM_SIZE[:2]) / 2 - 0.5
        assert np.all(np.abs(centres[:, [0, 2]]) <= half)


def test_make_sample_is_deterministic_and_resumable(tmp_path) -> None:
    kwargs = dict(seed=0, num_views=3, width=W, height=H)
    a = sample.make_sample(tmp_path / "a", **kwargs)
    b = sample.make_sample(tmp_path / "b", **kwargs)
    assert a["rendered"] == b["rendered"] == ["pano_000.jpg", "pano_001.jpg", "pano_002.jpg"]
    files = ["poses.json", "scene.ply"] + [f"images/pano_00{i}.jpg" for i in range(3)] + \
        [f"depth/pano_00{i}.npy" for i in range(3)]
    for name in files:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    image = cv2.imread(str(tmp_path / "a" / "images" / "pano_000.jpg"))
    assert image.shape == (H, W, 3)
    depth = np.load(tmp_path / "a" / "depth" / "pano_001.npy")
    assert depth.shape == (H, W) and depth.dtype == np.float32

    # poses.json round trip and the scene extent definition
    poses = pose_files.load_poses(tmp_path / "a")
    assert list(poses) == a["names"]
    for name, (R, t) in a["poses"].items():
        np.testing.assert_allclose(poses[name][0], R, atol=1e-12)
        np.testing.assert_allclose(poses[name][1], t, atol=1e-12)
    doc = json.loads((tmp_path / "a" / "poses.json").read_text())
    assert doc["scene_extent"] == pytest.approx(math.sqrt(6**2 + 5**2 + 2.7**2))
    assert doc["images"]["pano_000.jpg"]["width"] == W

    # the ground-truth COLMAP model carries the same poses
    import pycolmap

    rec = pycolmap.Reconstruction(str(tmp_path / "a" / "sparse_gt"))
    assert rec.num_images() == 3
    for image in rec.images.values():
        R, t = poses[image.name]
        np.testing.assert_allclose(image.cam_from_world().matrix(), np.c_[R, t], atol=1e-9)
        assert rec.cameras[image.camera_id].model == pycolmap.CameraModelId.EQUIRECTANGULAR

    # a re-run skips everything; a missing file is re-made, byte-identical
    before = {n: (tmp_path / "a" / n).stat().st_mtime_ns for n in files}
    again = sample.make_sample(tmp_path / "a", **kwargs)
    assert again["rendered"] == []
    assert before == {n: (tmp_path / "a" / n).stat().st_mtime_ns for n in files}
    (tmp_path / "a" / "images" / "pano_001.jpg").unlink()
    again = sample.make_sample(tmp_path / "a", **kwargs)
    assert again["rendered"] == ["pano_001.jpg"]
    assert (tmp_path / "a" / "images" / "pano_001.jpg").read_bytes() == \
        (tmp_path / "b" / "images" / "pano_001.jpg").read_bytes()
    assert not (tmp_path / "a" / ".partial").exists()  # no temporary files left behind


def test_threads_do_not_change_the_render(scene: mesh.Scene) -> None:
    R, t = sample.sample_trajectory(3, 1)[0]
    one = render.render_erp(scene, R, t, 128, 64, threads=1)
    two = render.render_erp(scene, R, t, 128, 64, threads=2)
    assert np.array_equal(one[0], two[0]) and np.array_equal(one[1], two[1])


def test_render_view_normals_tripod_and_corner_darkening(scene: mesh.Scene) -> None:
    R, t = np.eye(3), -np.array([0.0, -1.5, 0.3])  # level camera, 1.5 m high
    plain = render.render_view(scene, R, t, 128, 64, supersample=1, normals=True, threads=1)
    n = plain["normals"]
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)
    assert np.all(np.einsum("hwc,hwc->hw", n, sphere.bearing_grid(128, 64)) < 0)  # facing the camera
    assert np.allclose(n[-1], (0.0, -1.0, 0.0), atol=1e-4)  # the floor (or rug) below points up (-y)
    # a tripod top (a disc of radius 5 cm, 25 cm under the camera) darkens the nadir
    pole = render.render_view(scene, R, t, 128, 64, supersample=1, tripod_radius=0.05, threads=1)
    np.testing.assert_allclose(pole["depth"][-1], 0.25 / np.cos(np.pi / 128), rtol=1e-4)
    assert pole["rgb"][-1].mean() < 0.12 < plain["rgb"][-1].mean()
    assert np.array_equal(pole["depth"][:32], plain["depth"][:32])  # the upper half is unchanged
    rows = np.flatnonzero((pole["depth"] != plain["depth"]).any(1))
    blob_deg = 90 - ((rows.min() + 0.5) / 64 * 180 - 90)  # angular radius of the blob around the nadir
    assert abs(blob_deg - np.degrees(np.arctan(0.05 / 0.25))) < 3
    # ambient occlusion darkens where the floor meets the walls, not the middle of a wall
    lit = render.render_view(scene, R, t, 128, 64, supersample=1, occlusion=0.8, threads=1)
    ratio = lit["rgb"].mean(-1) / np.maximum(plain["rgb"].mean(-1), 1e-3)
    phi = (np.arange(64) + 0.5) / 64 * 180 - 90
    corner_rows = np.abs(phi - np.degrees(np.arctan(1.5 / 2.8))) < 2  # the floor-wall line behind (z = -2.5)
    mid_rows = np.abs(phi + 5) < 3
    cols = np.r_[0:3, 125:128]  # looking along -z: bare wall and floor
    ratio = ratio[:, cols]
    assert ratio[corner_rows].mean() < 0.9 * ratio[mid_rows].mean()
    assert ratio[mid_rows].mean() > 0.95


def test_textureless_finish_paints_every_wall_and_ceiling() -> None:
    """``finish="textureless"``: plain walls and ceilings, carpet or paint floors; "mixed" stays as it was."""
    from edm_sfm.data.scenes import generate_scene

    names = lambda gen: [m.name for m in gen.scene.materials]  # noqa: E731
    for index in range(4):
        plain = names(generate_scene(5, index, "test", finish="textureless"))
        assert not any(n.startswith(("wall_", "ceiling_", "floor_")) and n not in
                       ("wall_paint", "ceiling_paint", "floor_carpet", "floor_paint") for n in plain), plain
    mixed = [names(generate_scene(5, index, "test")) for index in range(8)]
    assert any(n in ("wall_pictures", "wall_bricks", "wall_plaster", "wall_mural") for m in mixed for n in m)
    assert names(generate_scene(5, 3, "test")) == names(generate_scene(5, 3, "test", finish="mixed"))
    with pytest.raises(ValueError, match="finish"):
        generate_scene(5, 0, "test", finish="glossy")
