"""The dense benchmark's measures on a mesh whose answer is known."""

import numpy as np
import open3d as o3d

from edm_sfm.bench.dense import depth_absrel, surface_metrics


def test_surface_metrics_on_a_cube(tmp_path):
    mesh = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0)
    o3d.io.write_triangle_mesh(str(tmp_path / "box.ply"), mesh)
    on_surface = np.asarray(mesh.sample_points_uniformly(50_000).points)
    exact = surface_metrics(on_surface, tmp_path / "box.ply", samples=20_000)
    assert exact["accuracy_median_m"] < 1e-5 and exact["completeness"] > 0.99
    half = on_surface[on_surface[:, 2] < 0.5]  # only part of the cube is covered
    partial = surface_metrics(half, tmp_path / "box.ply", samples=20_000)
    assert 0.3 < partial["completeness"] < 0.7
    seen = surface_metrics(half, tmp_path / "box.ply", samples=20_000, centres=np.array([[0.5, 0.5, -2.0]]))
    assert 0.1 < seen["visible_fraction"] < 0.25 and seen["completeness_visible"] > 0.99  # one face is seen
    lifted = surface_metrics(np.array([[0.5, 0.5, 1.02]]), tmp_path / "box.ply", samples=1000)
    assert abs(lifted["accuracy_median_m"] - 0.02) < 1e-5 and lifted["points"] == 1


def test_depth_absrel_scales_model_depth(tmp_path):
    ours, truth = tmp_path / "ours", tmp_path / "truth"
    ours.mkdir(), truth.mkdir()
    gt = np.full((64, 128), 2.0, np.float32)
    np.save(truth / "p.npy", gt)
    model = np.full((32, 64), 2.0 * 1.1 / 2.0, np.float32)  # model units: half the metres, 10 % too far
    model[:, :8] = 0  # unknown pixels are ignored
    np.save(ours / "p.npy", model)
    np.save(ours / "p.confidence.npy", np.ones_like(model))
    assert abs(depth_absrel(ours, truth, scale=2.0) - 0.1) < 1e-6


def test_ground_truth_matcher_gives_the_true_warp(tmp_path):
    """The oracle of `bench dense --matcher oracle` recognises the pipeline's images and returns the true
    correspondences: triangulating them with the true poses gives the rendered depth."""
    from edm_sfm.bench.dense import GroundTruthMatcher
    from edm_sfm.geometry.poses import relative_motion
    from edm_sfm.data.sample import make_sample
    from edm_sfm.dense.triangulate import depth_from_warp
    from edm_sfm.images import read_rgb

    sample = make_sample(tmp_path / "s", num_views=2, width=256, height=128, supersample=1, gt_model=False)
    oracle = GroundTruthMatcher(sample, 128)
    a, b = sample["names"]
    load = lambda n: read_rgb(sample["out_dir"] / "images" / n, 128)  # noqa: E731
    flow, certainty = oracle.dense(load(a), load(b))
    assert flow.shape == (64, 128, 2) and certainty.mean() > 0.3
    rotation, translation = relative_motion(sample["poses"][a], sample["poses"][b])
    estimate = depth_from_warp(flow, certainty, rotation, translation, 0.5, 1.0, 1.0)
    truth = oracle.depth[a]
    known = estimate.depth > 0
    assert known.mean() > 0.2
    assert np.median(np.abs(estimate.depth[known] - truth[known]) / truth[known]) < 0.02


def test_dense_bench_on_a_data_engine_scene_with_the_oracle(tmp_path):
    """`bench dense --scene DIR --matcher oracle`: a generated room on its true poses is reconstructed
    exactly where it is reconstructed (4 views at 256x128 cover a fraction); a folder that is not a scene is a clear
    error."""
    import pytest

    from edm_sfm.bench.dense import run_scene_bench
    from edm_sfm.data import generate
    from edm_sfm.dense.pipeline import DenseOptions
    from edm_sfm.errors import InputError

    list(generate.synthesize(tmp_path / "data", 1, generate.SynthConfig(views=4, width=256, height=128), threads=1))
    scene = generate.scene_dirs(tmp_path / "data")[0]
    options = DenseOptions(width=256, partners=3, mesh=False)
    result = run_scene_bench(scene, tmp_path / "work", None, matcher="oracle", options=options)
    assert result["accuracy_median_m"] < 0.01 and result["completeness_visible"] > 0.2 and "sparse" not in result
    with pytest.raises(InputError, match="not a scene"):
        run_scene_bench(tmp_path / "data", tmp_path / "work", None, matcher="oracle", options=options)
