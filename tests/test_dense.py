"""Dense triangulation and fusion on exact warps made from rendered depth (an independent ground truth)."""

import hashlib
import shutil

import numpy as np
import open3d as o3d
import pytest

from edm_sfm import sphere
from edm_sfm.data.synthetic import make_sample, render_erp, sample_scene, sample_trajectory
from edm_sfm.dense import depth_from_warp, fuse_depths
from edm_sfm.data.correspondence import relative_pose as relative
from edm_sfm.dense.pipeline import DenseOptions, dense_reconstruct

W, H = 256, 128


def exact_warp(depth_a, depth_b, pose_a, pose_b, tolerance=0.05):
    """Lift A's pixels with their depth, project into B; certain where B sees the same surface."""
    rotation, translation = relative(pose_a, pose_b)
    points_b = (sphere.bearing_grid(W, H) * depth_a[..., None]) @ rotation.T + translation
    flow = sphere.bearing_to_grid(points_b)
    uv = sphere.grid_to_pixel(flow, W, H)
    cols = np.clip(uv[..., 0].astype(int), 0, W - 1)
    rows = np.clip(uv[..., 1].astype(int), 0, H - 1)
    seen = depth_b[rows, cols]
    distance = np.linalg.norm(points_b, axis=-1)
    certain = (depth_a > 0) & (seen > 0) & (np.abs(distance - seen) < tolerance * seen)
    return flow, certain.astype(np.float32)


@pytest.fixture(scope="module")
def views():
    scene = sample_scene(0)
    poses = sample_trajectory(0, 10)[:4]
    depths = [render_erp(scene, r, t, W, H, supersample=1)[1] for r, t in poses]
    return scene, poses, depths


def test_exact_warp_gives_back_the_depth(views):
    _, poses, depths = views
    flow, certainty = exact_warp(depths[0], depths[1], poses[0], poses[1])
    estimate = depth_from_warp(flow, certainty, *relative(poses[0], poses[1]))
    valid = estimate.valid
    assert valid.mean() > 0.4 and (certainty[valid] > 0).all()
    np.testing.assert_allclose(estimate.depth[valid], depths[0][valid], rtol=1e-4)
    assert estimate.angle_deg[valid].min() >= 1.0


def test_noisy_warp_is_filtered_and_close(views):
    _, poses, depths = views
    flow, certainty = exact_warp(depths[0], depths[1], poses[0], poses[1])
    noisy = flow + np.random.default_rng(0).normal(0, 0.3 * 2 / W, flow.shape)  # 0.3 px
    estimate = depth_from_warp(noisy, certainty, *relative(poses[0], poses[1]))
    relative_error = np.abs(estimate.depth - depths[0])[estimate.valid] / depths[0][estimate.valid]
    assert estimate.valid.mean() > 0.3 and np.median(relative_error) < 0.02


def test_fusion_keeps_what_pairs_agree_on(views):
    _, poses, depths = views
    estimates = []
    for k in (1, 2, 3):
        flow, certainty = exact_warp(depths[0], depths[k], poses[0], poses[k])
        estimates.append(depth_from_warp(flow, certainty, *relative(poses[0], poses[k])))
    wrong = estimates[2]
    wrong.depth[wrong.valid] *= 1.3  # one pair is badly off everywhere
    fused = fuse_depths(estimates)
    good_both = estimates[0].valid & estimates[1].valid
    assert fused.valid[good_both].mean() > 0.99
    np.testing.assert_allclose(fused.depth[fused.valid], depths[0][fused.valid], rtol=1e-3)
    only_one = estimates[0].valid & ~estimates[1].valid & ~wrong.valid
    assert not fused.valid[only_one].any()  # a single pair is never enough


class ExactDenseMatcher:
    """Dense 'matcher' that looks the rendered depth of each image up: isolates triangulation and fusion."""

    def __init__(self, images, depths, poses):
        self.by_hash = {hashlib.sha1(rgb.tobytes()).digest(): k for k, rgb in enumerate(images)}
        self.depths, self.poses = depths, poses

    def dense(self, rgb_a, rgb_b):
        a, b = (self.by_hash[hashlib.sha1(rgb.tobytes()).digest()] for rgb in (rgb_a, rgb_b))
        return exact_warp(self.depths[a], self.depths[b], self.poses[a], self.poses[b])


def test_dense_reconstruct_end_to_end_and_resume(tmp_path):
    from edm_sfm.images import read_rgb

    sample = make_sample(tmp_path / "sample", num_views=6, width=W * 2, height=H * 2)
    out = tmp_path / "rec"
    shutil.copytree(sample["sparse_gt"], out / "sparse" / "0")
    scene = sample_scene(0)
    names = sample["names"]
    poses = [sample["poses"][n] for n in names]
    images = [read_rgb(sample["out_dir"] / "images" / n, W) for n in names]
    depths = [render_erp(scene, r, t, W, H, supersample=1)[1] for r, t in poses]
    matcher = ExactDenseMatcher(images, depths, poses)
    options = DenseOptions(width=W, partners=3, mesh_depth=7)
    report = dense_reconstruct(out, sample["out_dir"] / "images", matcher, options, progress=False)
    assert report["depth_maps_made"] == 6 and report["points"] > 5000 and report["mesh_triangles"] > 0
    cloud = o3d.io.read_point_cloud(str(out / "dense" / "points.ply"))
    distance = scene.raycaster().compute_distance(o3d.core.Tensor(np.asarray(cloud.points, np.float32))).numpy()
    assert np.median(distance) < 0.01 and np.quantile(distance, 0.9) < 0.03
    assert cloud.has_colors() and cloud.has_normals()
    again = dense_reconstruct(out, sample["out_dir"] / "images", matcher, options, progress=False)
    assert again["depth_maps_made"] == 0 and again["points"] == report["points"]
