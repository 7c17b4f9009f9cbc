"""Dataset readers on tiny fixtures written here: Stanford2D3D, Matterport3D (prepared ERP), Replica 360."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from edm_sfm import sphere
from edm_sfm.data import correspondence as corr
from edm_sfm.data import readers
from edm_sfm.data import mesh, render
from edm_sfm.data import textures as tx
from edm_sfm.data.dataset import PairDataset
from edm_sfm.errors import InputError

W, H = 128, 64
REPLICA = Path("/work/shared/data/replica360")


def pose(x: float, z: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    R = sphere.look_rotation(yaw).T
    return R, -R @ np.array([x, -1.5, z])


def small_room() -> mesh.Scene:
    """A 5 x 4 x 2.6 m room with textured walls, a cabinet and a lamp (cheap to build)."""
    rng = np.random.default_rng(2)
    b = mesh.SceneBuilder()
    walls = b.material("walls", tx.bricks(tx.texels((3, 3), 60), rng), (3.0, 3.0))
    floor = b.material("floor", tx.wood(tx.texels((3, 3), 60), rng), (3.0, 3.0))
    pictures = b.material("pictures", tx.photo_tiles(tx.texels((2, 2), 60), rng, tile=40), (2.0, 2.0))
    b.add(mesh.room(5.0, 4.0, 2.6, floor, walls, walls))
    b.add(mesh.box((1.5, -1.8, 0.5), (2.2, 0.0, 1.9), pictures, rng=rng))
    b.light((0.0, -2.3, 0.0))
    return b.build()


@pytest.fixture(scope="module")
def views():
    scene = small_room()
    out = []
    for k, (x, z, yaw) in enumerate(((0.0, -0.5, 0.2), (0.6, -0.3, 1.0))):
        R, t = pose(x, z, yaw)
        rgb, depth = render.render_erp(scene, R, t, W, H, supersample=1, threads=1)
        out.append(readers.View(f"v{k}.png", rgb, depth, (R, t)))
    return scene, out


def check_views(read: list[readers.View], views: list[readers.View], depth_step: float) -> None:
    assert [v.rgb.shape for v in read] == [(H, W, 3)] * len(views)
    for got, want in zip(read, views):
        assert np.abs(got.depth - want.depth).max() <= depth_step
        np.testing.assert_allclose(got.pose[0], want.pose[0], atol=1e-9)
        np.testing.assert_allclose(got.pose[1], want.pose[1], atol=1e-9)
        assert np.array_equal(got.rgb, want.rgb)


def test_stanford2d3d(views, tmp_path) -> None:
    _, views = views
    pano = tmp_path / "area_1" / "pano"
    for sub in ("rgb", "depth", "pose"):
        (pano / sub).mkdir(parents=True)
    for k, v in enumerate(views):
        stem = f"camera_{k:04d}_office_1_frame_equirectangular_domain"
        cv2.imwrite(str(pano / "rgb" / f"{stem}_rgb.png"), cv2.cvtColor(v.rgb, cv2.COLOR_RGB2BGR))
        raw = np.round(v.depth * readers.STANFORD_DEPTH_SCALE).astype(np.uint16)
        if k == 0:
            raw[:2, :3] = readers.STANFORD_MISSING
        cv2.imwrite(str(pano / "depth" / f"{stem}_depth.png"), raw)
        (pano / "pose" / f"{stem}_pose.json").write_text(json.dumps({"camera_rt_matrix": np.c_[v.pose].tolist()}))
    read = readers.read_stanford(tmp_path / "area_1")
    assert read[0].name == "camera_0000_office_1_frame_equirectangular_domain.png"
    assert np.all(read[0].depth[:2, :3] == 0)  # missing
    read[0].depth[:2, :3] = views[0].depth[:2, :3]
    check_views(read, views, 0.5 / readers.STANFORD_DEPTH_SCALE + 1e-6)
    scene = readers.write_scene(tmp_path / "out", read)
    item = PairDataset(scene, size=(W, H), roll_augment=False, min_overlap=0.5)[0]
    assert item["certainty_a"].mean() > 0.5
    with pytest.raises(InputError):
        readers.read_stanford(tmp_path)


def test_matterport3d(views, tmp_path) -> None:
    _, views = views
    scan = tmp_path / "17DRP5sb8fy"
    for sub in ("color", "depth", "pose"):
        (scan / sub).mkdir(parents=True)
    for k, v in enumerate(views):
        name = f"pano{k:02d}"
        cv2.imwrite(str(scan / "color" / f"{name}.png"), cv2.cvtColor(v.rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(scan / "depth" / f"{name}.png"),
                    np.round(v.depth * readers.MATTERPORT_DEPTH_SCALE).astype(np.uint16))
        R, t = v.pose
        world_from_cam = np.eye(4)
        world_from_cam[:3, :3], world_from_cam[:3, 3] = R.T, -R.T @ t
        np.savetxt(scan / "pose" / f"{name}.txt", world_from_cam)
    read = readers.read_matterport(scan)
    check_views(read, views, 0.5 / readers.MATTERPORT_DEPTH_SCALE + 1e-6)
    (scan / "pose" / "pano01.txt").unlink()
    with pytest.raises(InputError):
        readers.read_matterport(scan)


def test_skybox_to_erp_inverts_the_cubemap(views) -> None:
    _, views = views
    erp = cv2.resize(views[0].rgb, (256, 128), interpolation=cv2.INTER_LINEAR)
    faces = [sphere.pinhole_view(erp, sphere.look_rotation(*readers.SKYBOX_FACES[k]), (128, 128), 90.0)[0]
             for k in range(6)]
    back = readers.skybox_to_erp(faces, width=256)
    diff = np.abs(back.astype(float) - erp.astype(float)).mean(-1)
    assert np.median(diff) < 4 and diff.mean() < 8, (np.median(diff), diff.mean())
    shuffled = readers.skybox_to_erp(faces[::-1], width=256)  # wrong face order: clearly worse
    assert np.abs(shuffled.astype(float) - erp.astype(float)).mean() > 3 * diff.mean()


def test_replica_shifted_view_matches_a_true_render(views, tmp_path) -> None:
    scene, views = views
    v = views[0]
    cv2.imwrite(str(tmp_path / "room-rgb.png"), cv2.cvtColor(v.rgb, cv2.COLOR_RGB2BGR))
    readers.write_dpt(tmp_path / "room-depth.dpt", v.depth)
    (read,) = readers.read_replica(tmp_path)
    assert np.array_equal(read.depth, v.depth) and read.name == "room.png"
    read.pose = v.pose  # place the fixture's view where it was rendered, to compare with the truth
    shifted = readers.shifted_view(read, (0.4, 0.0, 0.2), yaw=0.5)
    _, truth = render.render_erp(scene, *shifted.pose, W, H, supersample=1, threads=1)
    have = shifted.depth > 0
    assert have.mean() > 0.85
    rel = np.abs(shifted.depth - truth)[have] / truth[have]
    assert np.median(rel) < 0.01, np.median(rel)
    flow, certain = corr.gt_warp(read.depth, shifted.depth, read.pose, shifted.pose)
    assert certain.mean() > 0.8
    pair = readers.replica_pairs(read, [(0.3, 0, 0)])
    assert [p.name for p in pair] == ["room.png", "room_s0.png"]
    with pytest.raises(InputError):
        readers.read_dpt(tmp_path / "room-rgb.png")


@pytest.mark.skipif(not REPLICA.is_dir(), reason="the Replica 360 images are not on this machine")
def test_real_replica_views_read() -> None:
    views = readers.read_replica(REPLICA)
    assert len(views) == 6 and all(v.depth.shape == (160, 320) and v.depth.min() > 0 for v in views)


def test_data_replica_command_writes_scene_folders(views, tmp_path) -> None:
    import argparse

    from edm_sfm.cli.data import register
    from edm_sfm.data.generate import read_pairs

    _, views = views
    src = tmp_path / "replica360"
    src.mkdir()
    cv2.imwrite(str(src / "room-rgb.png"), cv2.cvtColor(views[0].rgb, cv2.COLOR_RGB2BGR))
    readers.write_dpt(src / "room-depth.dpt", views[0].depth)
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["data", "replica", str(src), str(tmp_path / "out"), "-q"])
    assert args.func(args) == 0
    scene = tmp_path / "out" / "room"
    assert sorted(p.name for p in (scene / "images").iterdir()) == ["room.png", "room_s0.png", "room_s1.png",
                                                                  "room_s2.png"]
    pairs = read_pairs(scene / "pairs.txt")
    assert len(pairs) == 6 and all(0.0 <= o <= 1.0 for _, _, o in pairs)
    with pytest.raises(InputError):
        args.func(parser.parse_args(["data", "replica", str(tmp_path / "missing"), str(tmp_path / "o2")]))
