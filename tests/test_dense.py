"""Dense triangulation and fusion on exact warps made from rendered depth (an independent ground truth)."""

import hashlib
import shutil

import numpy as np
import open3d as o3d
import pytest

from edm_sfm import sphere
from edm_sfm.data.render import render_erp
from edm_sfm.data.sample import make_sample, sample_scene, sample_trajectory
from edm_sfm.dense import depth_from_warp, fuse_depths
from edm_sfm.dense.pipeline import DenseOptions, dense_reconstruct
from edm_sfm.geometry.poses import relative_motion

W, H = 256, 128


def exact_warp(depth_a, depth_b, pose_a, pose_b, tolerance=0.05):
    """Lift A's pixels with their depth, project into B; certain where B sees the same surface."""
    rotation, translation = relative_motion(pose_a, pose_b)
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
def renders():
    scene = sample_scene(0)
    poses = sample_trajectory(0, 10)[:4]
    return scene, poses, [render_erp(scene, r, t, W, H, supersample=1) for r, t in poses]


@pytest.fixture(scope="module")
def views(renders):
    scene, poses, rendered = renders
    return scene, poses, [depth for _, depth in rendered]


def test_exact_warp_gives_back_the_depth(views):
    _, poses, depths = views
    flow, certainty = exact_warp(depths[0], depths[1], poses[0], poses[1])
    estimate = depth_from_warp(flow, certainty, *relative_motion(poses[0], poses[1]))
    valid = estimate.valid
    assert valid.mean() > 0.4 and (certainty[valid] > 0).all()
    np.testing.assert_allclose(estimate.depth[valid], depths[0][valid], rtol=1e-4)
    assert estimate.angle_deg[valid].min() >= 1.0


def test_noisy_warp_is_filtered_and_close(views):
    _, poses, depths = views
    flow, certainty = exact_warp(depths[0], depths[1], poses[0], poses[1])
    noisy = flow + np.random.default_rng(0).normal(0, 0.3 * 2 / W, flow.shape)  # 0.3 px
    estimate = depth_from_warp(noisy, certainty, *relative_motion(poses[0], poses[1]))
    relative_error = np.abs(estimate.depth - depths[0])[estimate.valid] / depths[0][estimate.valid]
    assert estimate.valid.mean() > 0.3 and np.median(relative_error) < 0.02


def _angle_deg(flow, reference):
    return np.degrees(sphere.angle_between(sphere.grid_to_bearing(flow.astype(np.float64)),
                                           sphere.grid_to_bearing(reference.astype(np.float64))))


@pytest.mark.parametrize("scale", [1.1, 0.9])
def test_epipolar_refinement_recovers_matches_slid_along_the_arc(renders, scale):
    """A warp made from depths 10 % off (matches slid along their epipolar arcs, smoothly, as a network errs)
    is pulled back by the photometric search: median error 1.5-1.8° -> under 0.4°, on the arc."""
    from edm_sfm.dense.epipolar import refine_along_epipolar

    _, poses, rendered = renders
    (rgb_a, depth_a), (rgb_b, depth_b) = rendered[0], rendered[1]
    truth, certain = exact_warp(depth_a, depth_b, poses[0], poses[1])
    slid, _ = exact_warp(depth_a * scale, depth_b, poses[0], poses[1], tolerance=1.0)
    rotation, translation = relative_motion(poses[0], poses[1])
    result = refine_along_epipolar(slid, rgb_a, rgb_b, rotation, translation, radius=8)
    ok = certain > 0
    before, after = _angle_deg(slid, truth)[ok], _angle_deg(result.flow, truth)[ok]
    assert np.median(before) > 1.2 and np.median(after) < 0.4 and result.moved[ok].mean() > 0.6
    normal = np.cross(translation, sphere.bearing_grid(W, H) @ rotation.T)  # epipolar planes in B
    residual = np.abs((sphere.grid_to_bearing(result.flow.astype(np.float64)) * normal).sum(-1))
    assert residual[result.moved].max() < 1e-4 * np.linalg.norm(translation)
    untouched = ~result.moved
    np.testing.assert_array_equal(result.flow[untouched], slid.astype(np.float32)[untouched])


def test_epipolar_refinement_without_baseline_or_with_wrong_sizes(renders):
    from edm_sfm.dense.epipolar import refine_along_epipolar

    _, poses, rendered = renders
    flow = sphere.bearing_to_grid(sphere.bearing_grid(W, H)).astype(np.float32)
    same = refine_along_epipolar(flow, rendered[0][0], rendered[0][0], np.eye(3), np.zeros(3))
    assert not same.moved.any() and np.array_equal(same.flow, flow)
    with pytest.raises(ValueError, match="size"):
        refine_along_epipolar(flow, rendered[0][0][:10], rendered[0][0], np.eye(3), np.ones(3))


def test_fusion_keeps_what_pairs_agree_on(views):
    _, poses, depths = views
    estimates = []
    for k in (1, 2, 3):
        flow, certainty = exact_warp(depths[0], depths[k], poses[0], poses[k])
        estimates.append(depth_from_warp(flow, certainty, *relative_motion(poses[0], poses[k])))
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
