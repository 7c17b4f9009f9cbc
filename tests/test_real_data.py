"""Real-photo training pairs and the EDM diagnostics: rotation scenes through a 360° camera, mixing datasets in
fixed shares, the per-stride error bench and the frozen-feature probe."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import torch

from edm_sfm import sphere
from edm_sfm.bench.edm_stages import auroc, stage_statistics
from edm_sfm.bench.features import probe
from edm_sfm.data.dataset import MixedPairs, PairDataset
from edm_sfm.data.rotations import write_rotation_scene
from edm_sfm.data.pose_files import poses_document
from edm_sfm.errors import InputError
from edm_sfm.images import parse_size

W, H = 128, 64


def _panorama(seed: int = 0) -> np.ndarray:
    """A textured RGB panorama: smooth colour blobs plus fine noise, so that every region is distinctive."""
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0, 255, (8, 16, 3)).astype(np.float32)
    import cv2

    image = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC) + rng.normal(0, 12, (H, W, 3))
    return np.clip(image, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def rotation_scene(tmp_path_factory):
    return write_rotation_scene(_panorama(), tmp_path_factory.mktemp("rot") / "room", copies=2, seed=3,
                                capture_effects=True)


def test_rotation_scene_has_the_tripod_fixed_and_exact_ground_truth(rotation_scene):
    depth = [np.load(rotation_scene / "depth" / f"view_{k}.npy") for k in range(3)]
    tripod = depth[0] == 0
    assert 0.01 < tripod.mean() < 0.2 and tripod[-1].all() and not tripod[: H // 2].any()  # at the nadir only
    assert all(np.array_equal(d == 0, tripod) for d in depth)  # one rig: the same pixels in every view
    assert set(np.unique(depth[0])) == {0.0, 1.0}
    item = PairDataset(rotation_scene, size=(W, H), roll_augment=False)[0]
    doc = json.loads((rotation_scene / "poses.json").read_text())
    R = np.array(doc["images"]["view_1.png"]["cam_from_world"]["rotation"])  # cam_b_from_cam_a (A = identity)
    assert np.allclose(item["rotation"].numpy(), R, atol=1e-6) and np.allclose(item["translation"].numpy(), 0)
    bearings = sphere.bearing_grid(W, H)
    truth = sphere.bearing_to_grid(bearings @ R.T)
    valid = item["certainty_a"].numpy() > 0.5
    assert np.allclose(item["flow_a"].numpy()[valid], truth[valid], atol=1e-5)
    assert not valid[tripod].any()  # A's tripod sees nothing of the room
    b_tripod = sphere.bearing_to_grid(bearings @ R.T)  # where A's pixels land in B: B's tripod is no match either
    rows = np.clip(((b_tripod[..., 1] + 1) * H / 2).astype(int), 0, H - 1)
    cols = ((b_tripod[..., 0] + 1) * W / 2).astype(int) % W
    assert not valid[tripod[rows, cols]].any()
    assert 0.7 < valid.mean() < 0.99


def test_mixed_pairs_keep_their_shares():
    big, small = list(range(30)), ["a", "b", "c"]
    mixed = MixedPairs([big, small], [3, 1])
    items = [mixed[k] for k in range(len(mixed))]
    assert len(mixed) == 40  # every item of the big set once, the small one a quarter of the mix
    from_small = [x for x in items if isinstance(x, str)]
    assert len(from_small) == 10 and {from_small.count(x) for x in small} == {3, 4}  # repeated evenly
    assert sorted(x for x in items if not isinstance(x, str)) == big
    assert len(MixedPairs([big, small], [1, 3])) == 120  # the big set once, a quarter of the mix
    plain = MixedPairs([big, small])  # default: concatenation
    assert len(plain) == 33 and plain[32] == "c" and plain[0] == 0
    assert len(MixedPairs([big, small], [1, 0])) == 30  # a zero share leaves a dataset out
    with pytest.raises(InputError):
        MixedPairs([big, small], [1])


def test_train_on_two_datasets_with_shares(tmp_path, rotation_scene, capsys):
    from edm_sfm.cli.train import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["train", str(rotation_scene), str(rotation_scene), str(tmp_path / "run"), "--shares", "1",
                              "1", "--steps", "1", "--batch-size", "2", "--size", "128x64", "--min-stride", "4",
                              "--threads", "1", "-q"])
    assert args.func(args) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["steps"] == 1
    args = parser.parse_args(["train", str(rotation_scene), str(tmp_path / "run2"), "--shares", "1", "2", "-q"])
    with pytest.raises(InputError, match="--shares"):
        args.func(args)


def test_auroc():
    assert auroc(np.array([0.1, 0.2, 0.8, 0.9]), np.array([False, False, True, True])) == 1.0
    assert auroc(np.array([0.9, 0.8, 0.2, 0.1]), np.array([False, False, True, True])) == 0.0
    assert auroc(np.array([0.5, 0.5, 0.5, 0.5]), np.array([False, True, False, True])) == 0.5  # ties count half
    assert math.isnan(auroc(np.array([0.5, 0.6]), np.array([True, True])))


class _Oracle(torch.nn.Module):
    """A stand-in network that predicts the ground truth at every stride and is certain exactly where it is
    right: the statistics must then read 0° and a perfect certainty."""

    strides = (32, 16, 8, 4, 2, 1)

    def __init__(self, item: dict) -> None:
        super().__init__()
        self.item = item

    def forward(self, image_a, image_b):
        from edm_sfm.train.loss import downsample_gt

        flow = torch.stack([self.item["flow_a"], self.item["flow_b"]])
        certainty = torch.stack([self.item["certainty_a"], self.item["certainty_b"]])
        preds = {}
        for s in self.strides:
            target, valid = downsample_gt(flow, certainty, s)
            preds[s] = {"bearing": target, "logit": (valid - 0.5) * 20}
        return preds


def test_stage_statistics_of_a_perfect_network(rotation_scene):
    dataset = PairDataset(rotation_scene, size=(W, H), roll_augment=False)
    result = stage_statistics(_Oracle(dataset[0]), [dataset[0]])
    for s in result["strides"].values():
        assert s["median_deg"] < 1e-3 and s["within_cell"] == 100.0 and s["auroc"] > 0.999
        assert s["trusted_right"] == 100.0 and s["right_trusted"] == 100.0
    wrong = stage_statistics(_Oracle(dataset[0]), [dataset[1]])  # the truth of another pair: far off everywhere
    assert all(s["median_deg"] > 10 and s["within_cell"] < 50 for k, s in wrong["strides"].items() if k <= 16)


def test_feature_probe_finds_every_cell_of_an_identical_view(tmp_path):
    import cv2

    scene = tmp_path / "same"
    (scene / "images").mkdir(parents=True)
    (scene / "depth").mkdir()
    image = _panorama(1)
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(scene / "images" / name), image)
        np.save(scene / "depth" / name.replace(".png", ".npy"), np.ones((H, W), np.float32))
    (scene / "poses.json").write_text(json.dumps(poses_document(["a.png", "b.png"], [(np.eye(3), np.zeros(3))] * 2,
                                                                W, H, 0.0, 0)))
    (scene / "pairs.txt").write_text("a.png b.png 1.0\n")
    result = probe(PairDataset(scene, size=(W, H), roll_augment=False), ["xfeat"], stride=8)
    assert result["networks"]["xfeat"]["nn_right"] > 95 and result["networks"]["xfeat"]["mutual_right"] > 95


def test_parse_size():
    assert parse_size("640x320") == (640, 320) and parse_size("64X32", 32) == (64, 32)
    for bad in ("640", "640x300", "96x48"):
        with pytest.raises(InputError, match="--size"):
            parse_size(bad, 32)
