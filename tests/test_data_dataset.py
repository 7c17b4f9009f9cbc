"""The data engine end to end: scene folders on disk, the PairDataset contract, roll augmentation, the CLI."""

from __future__ import annotations

import argparse
import json
import math

import cv2
import numpy as np
import pycolmap
import pytest
import torch

from edm_sfm import sphere
from edm_sfm.data import correspondence as corr
from edm_sfm.data import generate as gen
from edm_sfm.data import layouts
from edm_sfm.data.scenes import generate_scene
from edm_sfm.data import textures as tx
from edm_sfm.cli.data import histogram, register
from edm_sfm.data.dataset import PairDataset
from edm_sfm.data.pose_files import load_poses
from edm_sfm.errors import InputError

W, H = 192, 96
CONFIG = gen.SynthConfig(views=3, width=W, height=H, seed=7)


def cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["data", *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    assert cli("synth", "--scenes", "2", "--views-per-scene", "3", "--size", f"{W}x{H}", "--seed", "7",
               "--threads", "1", str(out)) == 0
    return out


def test_scene_folder_layout(dataset) -> None:
    scene = dataset / "scene_0000"
    names = [f"pano_00{k}.png" for k in range(3)]
    assert sorted(p.name for p in (scene / "images").iterdir()) == names
    for name in names:
        image = cv2.imread(str(scene / "images" / name))
        depth = np.load(scene / "depth" / name.replace(".png", ".npy"))
        assert image.shape == (H, W, 3) and depth.shape == (H, W) and depth.dtype == np.float32
        assert depth.max() < 20 and (depth > 0).mean() > 0.99  # closed rooms: every ray hits
    rec = pycolmap.Reconstruction(str(scene / "sparse"))
    assert rec.num_images() == 3
    camera = next(iter(rec.cameras.values()))
    assert camera.model == pycolmap.CameraModelId.EQUIRECTANGULAR and list(camera.params) == [W, H]
    poses = load_poses(scene)
    centres = np.array([-R.T @ t for R, t in poses.values()])
    assert np.all((-centres[:, 1] >= 1.2) & (-centres[:, 1] <= 1.7))  # camera heights above the floor
    pairs = gen.read_pairs(scene / "pairs.txt")
    assert pairs and all(0 < o <= 1 for _, _, o in pairs)
    a, b, o = pairs[0]
    depth = {n: np.load(scene / "depth" / n.replace(".png", ".npy")) for n in (a, b)}
    assert o == pytest.approx(corr.overlap(depth[a], depth[b], poses[a], poses[b]), abs=1e-4)
    import open3d as o3d

    assert len(o3d.io.read_triangle_mesh(str(scene / "scene.ply")).triangles) > 12
    meta = json.loads((scene / "scene.json").read_text())
    assert meta["config"]["width"] == W and meta["kind"] in layouts.PLAN_KINDS


def test_synth_is_deterministic_and_resumable(dataset, tmp_path) -> None:
    before = {p: p.stat().st_mtime_ns for p in dataset.rglob("*") if p.is_file()}
    assert list(gen.synthesize(dataset, 2, CONFIG)) == [(0, None), (1, None)]  # all complete: skipped
    assert before == {p: p.stat().st_mtime_ns for p in dataset.rglob("*") if p.is_file()}
    # a scene rendered again elsewhere is byte-identical
    gen.render_scene(tmp_path, 1, CONFIG, threads=2)
    for name in ("images/pano_001.png", "depth/pano_002.npy", "pairs.txt"):
        assert (tmp_path / "scene_0001" / name).read_bytes() == (dataset / "scene_0001" / name).read_bytes()
    assert not list(tmp_path.glob(".partial_*"))


def test_texture_split_is_disjoint() -> None:
    train, test = tx.TexturePool("train"), tx.TexturePool("test")
    for attr in ("colour", "grey", "detail"):
        assert getattr(train, attr) and getattr(test, attr)
    assert not set(train.colour + train.grey + train.detail) & set(test.colour + test.grey + test.detail)
    assert train.seed_tag != test.seed_tag
    with pytest.raises(ValueError):
        tx.split_names(("a",), "val")


def test_dataset_items_follow_the_contract(dataset) -> None:
    ds = PairDataset(dataset, size=(W, H), roll_augment=True, seed=3, min_overlap=0.1)
    assert len(ds) > 0
    item = ds[0]
    assert item["image_a"].shape == (3, H, W) and item["image_a"].dtype == torch.float32
    assert 0.0 <= float(item["image_a"].min()) and float(item["image_a"].max()) <= 1.0
    for key in ("flow_a", "flow_b"):
        assert item[key].shape == (H, W, 2) and item[key].dtype == torch.float32
        assert float(item[key].abs().max()) <= 1.0 + 1e-6
    for key in ("certainty_a", "certainty_b", "depth_a", "depth_b"):
        assert item[key].shape == (H, W) and item[key].dtype == torch.float32
    assert set(torch.unique(item["certainty_a"]).tolist()) <= {0.0, 1.0}
    assert item["rotation"].shape == (3, 3) and item["translation"].shape == (3,)
    assert item["name_a"].startswith("scene_") and item["name_a"].endswith(".png")
    # the pose is the pose of the rolled views: lifting A's certain pixels with it lands on flow_a
    R, t = item["rotation"].double().numpy(), item["translation"].double().numpy()
    sel = item["certainty_a"].numpy() > 0
    points = sphere.bearing_grid(W, H)[sel] * item["depth_a"].double().numpy()[sel][:, None]
    grid = sphere.bearing_to_grid(points @ R.T + t)
    diff = grid - item["flow_a"].double().numpy()[sel]
    diff[:, 0] = sphere.wrap_difference(diff[:, 0], 2.0)
    assert np.abs(diff).max() < 1e-4
    # resizing: half the stored size gives half-size tensors
    small = PairDataset(dataset, size=(W // 2, H // 2), roll_augment=False, min_overlap=0.1)
    assert small[0]["depth_a"].shape == (H // 2, W // 2)
    with pytest.raises(InputError):
        PairDataset(dataset, min_overlap=1.01)


def test_roll_augmentation_keeps_correspondences_exact(dataset) -> None:
    plain = PairDataset(dataset, size=(W, H), roll_augment=False, min_overlap=0.1)[0]
    ds = PairDataset(dataset, size=(W, H), roll_augment=True, seed=11, min_overlap=0.1)
    rolled = ds[0]
    sa, sb = int(rolled["shift_a"]), int(rolled["shift_b"])
    assert (sa, sb) != (0, 0)
    assert torch.equal(rolled["image_a"], torch.roll(plain["image_a"], sa, dims=2))
    assert torch.equal(rolled["depth_b"], torch.roll(plain["depth_b"], sb, dims=1))
    # A's pixel c moves to c + sa; its match in B moves by sb columns (2 sb / W in grid x)
    expect = torch.roll(plain["flow_a"], sa, dims=1).double().numpy()
    expect[..., 0] = sphere.wrap_difference(expect[..., 0] + 2.0 * sb / W + 1.0, 2.0) - 1.0
    got = rolled["flow_a"].double().numpy()
    cert = torch.roll(plain["certainty_a"], sa, dims=1)
    assert torch.equal(cert, rolled["certainty_a"])
    sel = cert.numpy() > 0
    dx = sphere.wrap_difference(got[..., 0] - expect[..., 0], 2.0)[sel]
    assert np.abs(dx).max() < 1e-4 and np.abs(got[..., 1] - expect[..., 1])[sel].max() < 1e-5
    # the relative pose: R_rolled = Q_b R Q_a^T, t_rolled = Q_b t
    qa, qb = (sphere.rotation_about_y(2 * math.pi * s / W) for s in (sa, sb))
    np.testing.assert_allclose(rolled["rotation"].numpy(), qb @ plain["rotation"].double().numpy() @ qa.T, atol=1e-5)
    np.testing.assert_allclose(rolled["translation"].numpy(), qb @ plain["translation"].double().numpy(), atol=1e-5)
    ds.set_epoch(1)
    assert (int(ds[0]["shift_a"]), int(ds[0]["shift_b"])) != (sa, sb)


def test_pairs_and_show_commands(dataset, tmp_path, capsys) -> None:
    out = tmp_path / "pairs.txt"
    assert cli("pairs", str(dataset), "--min-overlap", "0.0", "--out", str(out)) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == sum(len(gen.read_pairs(s / "pairs.txt")) for s in gen.scene_dirs(dataset))
    assert "overlap histogram" in capsys.readouterr().out
    a, b, _ = lines[0].split()
    picture = tmp_path / "viz.png"
    assert cli("show", str(dataset), a, b, "--out", str(picture)) == 0
    assert cv2.imread(str(picture)).shape == (3 * H, W, 3)
    with pytest.raises(InputError):
        cli("show", str(dataset), "pano_000.png", "pano_001.png", "--out", str(picture))  # ambiguous scene
    with pytest.raises(InputError):
        cli("synth", "--size", "640x640", str(tmp_path / "x"))
    with pytest.raises(InputError):
        cli("pairs", str(tmp_path / "missing"))
    assert histogram([0.05, 0.15, 0.95, 1.0]) == [1, 1, 0, 0, 0, 0, 0, 0, 0, 2]


def test_layouts_cover_every_kind() -> None:
    for kind in layouts.PLAN_KINDS:
        plan = layouts.make_plan(np.random.default_rng(1), kind)
        assert plan.kind == kind and (plan.labels >= 0).sum() > 100
        if kind == "suite":
            assert len(plan.doors) >= 1 and len(set(plan.room_of)) >= 2
    # a suite, and a short corridor where steps along the route alone got stuck (seed 0, scene 27)
    for g, rng in ((generate_scene(0, 3, kind="suite"), np.random.default_rng(0)),
                   (generate_scene(0, 27), np.random.default_rng([tx.SPLIT_SEED["train"], 0, 27, 1]))):
        poses = layouts.walk(g, 6, rng)
        centres = np.array([-R.T @ t for R, t in poses])
        steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
        assert np.all((steps >= 0.3 - 1e-9) & (steps <= 3.0 + 1e-9)), steps
        cells = np.floor(centres[:, [0, 2]] / layouts.CELL).astype(int)
        assert np.all(g.plan.labels[cells[:, 0], cells[:, 1]] >= 0)  # inside the building
        for R, _ in poses:
            tilt = math.degrees(math.acos(min(1.0, (R.T @ np.array([0.0, 1.0, 0.0]))[1])))
            assert tilt <= 5.0 + 1e-6


def test_render_benchmark_runs(capsys) -> None:
    from edm_sfm.bench.render import benchmark
    from edm_sfm.cli import main

    result = benchmark(64, 32, frames=2, scenes=1, threads=1)
    assert result["frames"] == 2 and result["fps"] > 0 and result["width"] == 64
    assert main(["bench", "render", "--size", "64x32", "--frames", "1", "--scenes", "1", "--threads", "1"]) == 0
    assert "frames/s" in capsys.readouterr().out  # edm-sfm bench render
