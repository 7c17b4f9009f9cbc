"""EDM network: shapes and layout, GP, spherical embedding, seam-aware sampling, weights I/O, an overfit."""


import cv2
import numpy as np
import pytest
import torch

from edm_sfm.matching.edm.embedding import SphericalEmbedding
from edm_sfm.matching.edm.gp import GaussianProcess
from edm_sfm.matching.edm.layers import base_grid, sample_erp, upsample_bearings
from edm_sfm.matching.edm.model import CONFIGS, EDM, count_parameters, load_model, normalise_images, save_weights
from edm_sfm.matching.edm.refiner import local_correlation
from edm_sfm.sphere import grid_to_bearing, wrap_difference
from edm_sfm.train.loss import edm_loss

H, W = 64, 128


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)
    torch.manual_seed(0)


def texture(height: int = H, width: int = W, seed: int = 0) -> torch.Tensor:
    """A smooth random colour texture, periodic in width: (1, 3, H, W) in [0, 1]."""
    rng = np.random.default_rng(seed)
    img = np.pad(rng.random((height, width, 3)).astype(np.float32), ((8, 8), (8, 8), (0, 0)), mode="wrap")
    img = cv2.GaussianBlur(img, (0, 0), 1.5)[8:-8, 8:-8]
    img = (img - img.min()) / (img.max() - img.min())
    return torch.from_numpy(img).permute(2, 0, 1)[None]


def test_match_shapes_and_release_layout():
    model = EDM("small").eval()
    a, b = normalise_images(texture()), normalise_images(texture(seed=1))
    warp, certainty = model.match(torch.cat([a, b]), torch.cat([b, a]))
    assert warp.shape == (2, H, 2 * W, 4) and certainty.shape == (2, H, 2 * W)
    grid = base_grid(2, H, W)
    assert torch.allclose(warp[:, :, :W, :2], grid) and torch.allclose(warp[:, :, W:, 2:], grid)
    assert warp.abs().max() <= 1.0 + 1e-6
    assert certainty.min() >= 0 and certainty.max() <= 1
    preds = model(a, b)
    assert sorted(preds) == [1, 2, 4, 8, 16, 32]
    assert preds[32]["bearing"].shape == (2, 3, H // 32, W // 32)
    assert torch.allclose(preds[1]["bearing"].norm(dim=1), torch.ones(2, H, W), atol=1e-5)


def test_configs_sizes():
    small, paper = EDM("small"), EDM(CONFIGS["paper"])
    assert 1e6 < count_parameters(small) < 3e6
    assert count_parameters(paper) > 30 * count_parameters(small)
    assert count_parameters(paper.encoder) == pytest.approx(23.5e6, rel=0.01)  # ResNet50 without its fc


def test_gp_interpolates_matching_features():
    gp = GaussianProcess(tau=5.0, sigma_n=0.1)
    feats = torch.nn.functional.normalize(torch.randn(1, 256, 4, 8), dim=1)
    chi = torch.randn(1, 16, 4, 8)
    mu = gp(feats, feats, chi)
    assert torch.allclose(mu, chi, atol=0.1 * chi.abs().max())
    shifted = torch.roll(feats, 3, dims=-1)  # A's cell c looks like B's cell c + 3
    assert torch.allclose(gp(feats, shifted, chi), torch.roll(chi, -3, dims=-1), atol=0.1 * chi.abs().max())


def test_spherical_embedding_is_continuous_across_the_seam():
    chi = SphericalEmbedding(32, scale=1.0)(1, 16, 32).detach()
    seam = (chi[..., 0] - chi[..., -1]).abs().mean()
    inner = (chi[..., 0] - chi[..., 1]).abs().mean()
    far = (chi[..., 0] - chi[..., 16]).abs().mean()
    assert seam == pytest.approx(float(inner), rel=0.1) and far > 3 * seam


def test_sample_erp_wraps_the_seam():
    feat = torch.randn(1, 2, 4, 8)
    on_seam = torch.tensor([[[[1.0, -0.75]]]])  # x = 1: half-way between the last and the first column
    expected = 0.5 * (feat[..., 0, 0] + feat[..., 0, -1])
    assert torch.allclose(sample_erp(feat, on_seam)[..., 0, 0], expected, atol=1e-6)
    grid = torch.rand(1, 3, 5, 2) * 2 - 1
    assert torch.allclose(sample_erp(feat, grid), sample_erp(feat, grid + torch.tensor([2.0, 0.0])), atol=1e-5)


def test_local_correlation_peaks_at_the_match_across_the_seam():
    fa = torch.randn(1, 64, 8, 16)
    fb = torch.roll(fa, 5, dims=-1)
    grid = base_grid(1, 8, 16).clone()
    grid[..., 0] = wrap_difference(grid[..., 0] + 2 * 5 / 16 + 2 * 1 / 16, 2.0)  # one cell right of the match
    corr = local_correlation(fa, fb, grid, radius=1)
    assert (corr.argmax(1)[:, 1:-1] == 3).all()  # offset (dx = -1, dy = 0) is index 3 of the 3x3 window


def test_upsample_bearings_is_seam_free():
    coarse = grid_to_bearing(base_grid(1, 8, 16)).permute(0, 3, 1, 2)
    fine = grid_to_bearing(base_grid(1, 16, 32)).permute(0, 3, 1, 2)
    up = upsample_bearings(coarse, (16, 32))
    angle = torch.rad2deg(torch.acos((up * fine).sum(1).clamp(-1, 1)))
    assert angle[:, 1:-1].max() < 1.0  # every column (the seam too) of the rows off the poles


def test_weights_roundtrip_safetensors(tmp_path):
    model = EDM("small").eval()
    path = tmp_path / "edm.safetensors"
    save_weights(model, path, {"steps": "0"})
    loaded = load_model(path)
    assert loaded.config == model.config
    a, b = normalise_images(texture()), normalise_images(texture(seed=1))
    assert torch.equal(model.match(a, b)[0], loaded.match(a, b)[0])


def test_overfit_an_azimuth_roll_matches_across_the_seam():
    """A pair that is an exact roll of one image: after a short overfit the warp is the roll, seam included."""
    k = 32
    a = texture()
    b = torch.roll(a, k, dims=-1)
    grid = base_grid(1, H, W)
    flow_a, flow_b = grid.clone(), grid.clone()
    flow_a[..., 0] = wrap_difference(grid[..., 0] + 2 * k / W, 2.0)
    flow_b[..., 0] = wrap_difference(grid[..., 0] - 2 * k / W, 2.0)
    flow, certainty = torch.cat([flow_a, flow_b]), torch.ones(2, H, W)
    model = EDM("small")
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.0)
    na, nb = normalise_images(a), normalise_images(b)
    first = None
    for _ in range(45):
        loss, _ = edm_loss(model.train()(na, nb), flow, certainty)
        first = float(loss.detach()) if first is None else first
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert float(loss) < 0.05 * first
    warp, _ = model.eval().match(na, nb)
    dx = wrap_difference(warp[0, :, :W, 2] - flow_a[0, ..., 0], 2.0) * W / 2
    dy = (warp[0, :, :W, 3] - flow_a[0, ..., 1]) * H / 2
    error = torch.sqrt(dx**2 + dy**2)[4:-4]  # rows off the poles
    assert float(error.median()) < 2.0
    seam = W - k  # A's columns next to this one match across B's seam
    assert float(error[:, seam - 3:seam + 3].median()) < 3.0 and float(error[:, -3:].median()) < 3.0
    back = wrap_difference(warp[0, :, W:, 0] - flow_b[0, ..., 0], 2.0) * W / 2
    assert float(back.abs()[4:-4].median()) < 2.0


def test_resizing_an_erp_map_keeps_it_aligned_up_and_down():
    """A map linear in the column (x = column centre) resized x2 and x1/2 stays the column centre there."""
    from edm_sfm.matching.edm.layers import upsample_erp

    def columns(w):
        x = (torch.arange(w, dtype=torch.float64) + 0.5) / w
        return torch.stack([torch.cos(2 * torch.pi * x), torch.sin(2 * torch.pi * x)])[None, :, None].expand(1, 2, 4, w)

    for src, dst in ((64, 128), (128, 64), (192, 64)):
        resized = upsample_erp(columns(src).float(), (4, dst)).double()
        angle = torch.atan2(resized[0, 1], resized[0, 0]) % (2 * torch.pi)
        expected = 2 * torch.pi * (torch.arange(dst, dtype=torch.float64) + 0.5) / dst
        assert torch.allclose(angle, expected.expand_as(angle), atol=2e-2 if dst > src else 1e-3), (src, dst)
