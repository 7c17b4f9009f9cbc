"""EdmMatcher, the warp sampling and the adapter of the authors' TorchScript release."""

from typing import Tuple

import numpy as np
import pytest
import torch

from edm_sfm.errors import InputError
from edm_sfm.matching.base import Matcher
from edm_sfm.matching.edm import EDM, EdmMatcher, load_edm_matcher, sample_warp
from edm_sfm.matching.edm.layers import base_grid
from edm_sfm.matching.edm.official import OfficialEdmMatcher
from edm_sfm.sphere import pixel_to_bearing, wrap_difference

SHIFT = 0.25  # the dummy release's warp: B is A rolled by a quarter turn (x_n + 0.25, written out in the module)


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)


class RollRelease(torch.nn.Module):
    """Same interface as the authors' model.pt: ``match(A, B, device=, DK_erp=True)`` -> (H, 2W, 4), (H, 2W)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x

    @torch.jit.export
    def match(self, A: torch.Tensor, B: torch.Tensor, device: torch.device,
              DK_erp: bool = True) -> Tuple[torch.Tensor, torch.Tensor]:
        h, w = A.shape[-2], A.shape[-1]
        x = (torch.arange(w, dtype=torch.float32) + 0.5) * (2.0 / w) - 1.0
        y = (torch.arange(h, dtype=torch.float32) + 0.5) * (2.0 / h) - 1.0
        gx = x.view(1, w).expand(h, w)
        gy = y.view(h, 1).expand(h, w)
        fwd = torch.remainder(gx + 0.25 + 1.0, 2.0) - 1.0
        bwd = torch.remainder(gx - 0.25 + 1.0, 2.0) - 1.0
        left = torch.stack([gx, gy, fwd, gy], -1)
        right = torch.stack([bwd, gy, gx, gy], -1)
        certainty = torch.ones(h, 2 * w)
        certainty[: h // 2] = 0.5  # the upper half is unsure: dropped at threshold 0.8
        return torch.cat([left, right], 1).to(device), certainty.to(device)


@pytest.fixture(scope="module")
def release(tmp_path_factory):
    path = tmp_path_factory.mktemp("release") / "model.pt"
    torch.jit.save(torch.jit.script(RollRelease()), str(path))
    return path


def images(width: int = 640, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 255, (width // 2, width, 3), dtype=np.uint8) for _ in range(2)]


def test_official_adapter_paper_sampling(release):
    matcher = load_edm_matcher(weights=str(release), device="cpu", refine=0)  # the exact warp of the test release
    assert isinstance(matcher, OfficialEdmMatcher) and isinstance(matcher, Matcher)
    a, b = images(1280)  # any 2:1 size: matched at 640x320, warp upsampled, points in the inputs' pixels
    matches = matcher.match(a, b)
    assert len(matches) == 5000
    assert (matches.points_a[:, 1] >= 320).all()  # only the certain (lower) half of each image
    du = wrap_difference(matches.points_b[:, 0] - matches.points_a[:, 0], 1280)
    forward = matches.points_a[:, 0] == matches.points_a[:, 0].round() + 0.5  # A→B half: A on pixel centres
    assert np.allclose(np.abs(du), SHIFT * 640, atol=1e-2) and forward.any()
    assert np.allclose(matches.bearings_a, pixel_to_bearing(matches.points_a, 1280, 640))


def test_sparse_matches_are_refined_to_the_photometric_peak(release):
    """The test release's warp is 2 px off the true shift of B (a rolled copy of A): refined and kept matches
    sit on the true shift; on blank images nothing can move and the network's matches are all kept."""
    import cv2

    rng = np.random.default_rng(1)
    a = cv2.GaussianBlur(rng.integers(0, 255, (640, 1280, 3), dtype=np.uint8), (0, 0), 1.5)
    b = np.roll(a, 160 + 2, axis=1)
    matcher = load_edm_matcher(weights=str(release), device="cpu", num_matches=1000)
    matches = matcher.match(a, b)
    du = np.abs(wrap_difference(matches.points_b[:, 0] - matches.points_a[:, 0], 1280))
    assert len(matches) == 1000 and np.median(np.abs(du - 162)) < 0.3
    blank = np.full_like(a, 90)
    unrefined = matcher.match(blank, blank)
    assert len(unrefined) == 1000
    assert np.allclose(np.abs(wrap_difference(unrefined.points_b[:, 0] - unrefined.points_a[:, 0], 1280)), 160,
                       atol=1e-2)


def test_official_adapter_dense_mode(release):
    matcher = OfficialEdmMatcher(release, device="cpu", sample="dense", dense_step=4, num_matches=None, upsample=False,
                                 refine=0)
    matches = matcher.match(*images(640))
    assert len(matches) == (320 // 4 // 2) * (640 // 4)
    assert np.allclose(wrap_difference(matches.points_b[:, 0] - matches.points_a[:, 0], 640), SHIFT * 320, atol=1e-3)


def test_official_adapter_rejects_other_files(tmp_path):
    bad = tmp_path / "model.pt"
    bad.write_bytes(b"not a model")
    with pytest.raises(InputError):
        OfficialEdmMatcher(bad)


def test_sample_warp_modes():
    h, w = 8, 16
    grid = base_grid(1, h, w)[0].numpy()
    warp = np.concatenate([np.concatenate([grid, grid], -1)] * 2, 1)
    certainty = np.zeros((h, 2 * w))
    certainty[:, :5] = 0.9
    ga, gb, scores = sample_warp(warp, certainty, "paper", num_matches=10, seed=1)
    assert len(ga) == 10 and (scores > 0.8).all()
    again = sample_warp(warp, certainty, "paper", num_matches=10, seed=1)
    assert np.array_equal(ga, again[0])
    ga, _, _ = sample_warp(warp, certainty, "dense", dense_step=2, num_matches=None)
    assert len(ga) == (h // 2) * 2  # lattice columns 1 and 3 fall in the certain band
    with pytest.raises(ValueError):
        sample_warp(warp, certainty, "kde")


def test_edm_matcher_protocol_and_upsampling():
    torch.manual_seed(0)
    matcher = EdmMatcher(model=EDM("small"), device="cpu", size=(128, 64), threshold=0.0, num_matches=300)
    assert isinstance(matcher, Matcher) and matcher.name == "edm"
    a, b = images(256)
    warp, certainty = matcher.match_warp(a, b)
    assert warp.shape == (128, 512, 4) and certainty.shape == (128, 512)
    matches = matcher.match(a, b)
    assert len(matches) == 300 and matches.points_a.max() <= 256 and matches.points_b.min() >= 0
    batch = matcher.match_batch([(a, b), (b, a)])
    assert len(batch) == 2 and batch[0][0].shape == (64, 256, 4)


def test_edm_matcher_needs_weights(tmp_path):
    with pytest.raises(InputError):
        EdmMatcher(weights=tmp_path / "missing.safetensors")


def test_speed_benchmark_reports_pairs_per_second_for_batches(capsys):
    from edm_sfm.bench.edm_speed import seconds_per_pair
    from edm_sfm.cli import main
    from edm_sfm.cli.bench_speed import EDM_CONFIGS
    from edm_sfm.matching.edm import CONFIGS

    single = seconds_per_pair(size=(128, 64), threads=1, repeats=1)
    batched = seconds_per_pair(size=(128, 64), threads=1, repeats=1, batch=2)
    assert single["batch"] == 1 and batched["batch"] == 2
    for r in (single, batched):
        assert r["median_s"] > 0 and abs(r["pairs_per_s"] * r["median_s"] - 1.0) < 1e-9
    assert sorted(EDM_CONFIGS) == sorted(CONFIGS)  # the command's --config choices, named without torch
    threads = torch.get_num_threads()
    try:
        assert main(["bench", "edm-speed", "--size", "128x64", "--threads", "1", "--repeats", "1"]) == 0
    finally:
        torch.set_num_threads(threads)
    assert "s per pair" in capsys.readouterr().out
