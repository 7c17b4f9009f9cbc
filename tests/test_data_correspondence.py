"""Ground-truth correspondences: A->B->A round trip, colour agreement, overlap vs baseline, pose conventions."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from edm_sfm import sphere
from edm_sfm.data import correspondence as corr
from edm_sfm.data import mesh, render
from edm_sfm.data import textures as tx
from edm_sfm.geometry.poses import as_rt, camera_center, pose_from_center, relative_motion

W, H = 256, 128


def pillar_room() -> mesh.Scene:
    """A 6 x 5 x 2.7 m room, textured, with four pillars and a cabinet that occlude each other."""
    rng = np.random.default_rng(5)
    b = mesh.SceneBuilder()
    photos = tx.available_photos(tx.COLOUR_PHOTOS)
    walls = b.material("walls", tx.collage(tx.texels((6, 3), 80), rng, names=photos), (6.0, 3.0))
    floor = b.material("floor", tx.wood(tx.texels((4, 4), 80), rng), (4.0, 4.0))
    ceiling = b.material("ceiling", tx.ceiling_panels(tx.texels((3, 3), 80), rng, panel=60), (3.0, 3.0))
    b.add(mesh.room(6.0, 5.0, 2.7, floor, ceiling, walls))
    stone = b.material("stone", tx.bricks(tx.texels((2, 2), 80), rng), (2.0, 2.0))
    for x, z in ((-1.5, 1.0), (0.0, 1.4), (1.5, 1.0), (0.8, -1.5)):
        b.add(mesh.cylinder((x, 0.0, z), 0.25, 2.7, stone, segments=24))
    b.add(mesh.box((-2.9, -1.8, -1.5), (-2.4, 0.0, 0.5), stone, rng=rng))
    b.light((0.0, -2.4, 0.0))
    return b.build()


def pose_at(x: float, z: float, yaw: float = 0.0, height: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    R = sphere.look_rotation(yaw, math.radians(1.0), math.radians(-0.5)).T
    return R, -R @ np.array([x, -height, z])


@pytest.fixture(scope="module")
def scene() -> mesh.Scene:
    return pillar_room()


@pytest.fixture(scope="module")
def pair(scene):
    """Two views 0.9 m apart (constant lighting: the renderer's shading is view-independent)."""
    pa, pb = pose_at(-0.3, -0.4, 0.3), pose_at(0.5, -0.1, 2.0, 1.35)
    va = render.render_view(scene, *pa, W, H, supersample=2, occlusion=0.5, threads=1)
    vb = render.render_view(scene, *pb, W, H, supersample=2, occlusion=0.5, threads=1)
    return va, vb, pa, pb


def bilinear_bearings(flow: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of the bearings of a flow field (H, W, 2) at grid points (N, 2); seam-safe."""
    bearings = sphere.grid_to_bearing(flow).astype(np.float32)
    pad = np.concatenate([bearings[:, -1:], bearings, bearings[:, :1]], axis=1)
    uv = sphere.grid_to_pixel(at, flow.shape[1], flow.shape[0])
    mx = (uv[:, 0] - 0.5 + 1).astype(np.float32)[None]
    my = (uv[:, 1] - 0.5).astype(np.float32)[None]
    out = cv2.remap(pad, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def test_round_trip_returns_within_half_a_pixel(pair) -> None:
    va, vb, pa, pb = pair
    flow_ab, cert_ab = corr.gt_warp(va["depth"], vb["depth"], pa, pb)
    flow_ba, cert_ba = corr.gt_warp(vb["depth"], va["depth"], pb, pa)
    assert flow_ab.shape == (H, W, 2) and flow_ab.dtype == np.float32 and cert_ab.dtype == bool
    assert 0.3 < cert_ab.mean() < 0.99  # occlusions exist, most of the room is shared
    # a valid pixel whose four bilinear neighbours in B are valid comes back to itself
    uv_b = sphere.grid_to_pixel(flow_ab, W, H) - 0.5
    c0 = np.floor(uv_b[..., 0]).astype(int)
    r0 = np.clip(np.floor(uv_b[..., 1]).astype(int), 0, H - 2)
    ok = cert_ab.copy()
    near = [(r0 + dr, (c0 + dc) % W) for dr in (0, 1) for dc in (0, 1)]
    depths = np.stack([vb["depth"][r, c] for r, c in near])
    for r, c in near:  # certain back into A, and on one surface (no depth step between the neighbours)
        ok &= cert_ba[r, c]
    ok &= depths.max(0) < 1.03 * depths.min(0)
    assert ok.mean() > 0.3
    back = bilinear_bearings(flow_ba, flow_ab[ok])
    start = sphere.bearing_grid(W, H)[ok]
    error_px = sphere.angle_between(back.astype(np.float64), start) / (2 * math.pi / W)
    assert np.percentile(error_px, 99.5) < 0.5 and np.median(error_px) < 0.1, (np.median(error_px), error_px.max())


def test_matching_pixels_have_matching_colours(pair) -> None:
    va, vb, pa, pb = pair
    rgb_a, rgb_b = tx.to_uint8(va["rgb"]).astype(np.float32), tx.to_uint8(vb["rgb"]).astype(np.float32)
    flow, certain = corr.gt_warp(va["depth"], vb["depth"], pa, pb)
    warped = corr.warp_image(rgb_b, flow)
    edges = cv2.dilate((np.abs(cv2.Laplacian(va["depth"], cv2.CV_32F)) > 0.05).astype(np.uint8), np.ones((5, 5)))
    sel = certain & (edges == 0)
    diff = np.abs(warped - rgb_a).max(-1)[sel]
    assert np.median(diff) < 6 and np.mean(diff) < 10, (np.median(diff), np.mean(diff))
    # the same check with B's pixels shifted by 3 px fails: the test has teeth
    wrong = corr.warp_image(rgb_b, flow + np.float32([6.0 / W, 0.0]))
    assert np.mean(np.abs(wrong - rgb_a).max(-1)[sel]) > 1.5 * np.mean(diff)
    # the uncertain pixels include the occluded ones: their colours disagree much more often
    occluded = ~certain & (va["depth"] > 0) & (edges == 0)
    assert np.mean(np.abs(warped - rgb_a).max(-1)[occluded]) > 2 * np.mean(diff)


def test_overlap_falls_as_the_baseline_grows(scene) -> None:
    def depth(pose):
        return render.render_view(scene, *pose, 128, 64, supersample=1, shadows=False, threads=1)["depth"]

    start = pose_at(-0.5, -0.5, 0.0)
    d0 = depth(start)
    values = []
    for baseline in (0.0, 0.4, 1.0, 2.0, 3.0):
        other = pose_at(-0.5 + baseline, -0.5 + 0.3 * baseline, 1.0)
        values.append(corr.overlap(d0, depth(other), start, other))
    assert values[0] > 0.97  # a pure rotation sees everything
    assert all(a > b for a, b in zip(values, values[1:])), values
    one_way = corr.overlap_one_way(d0, depth(other), start, other)
    assert values[-1] <= one_way + 1e-9  # the pair's overlap is the min of both directions
    assert corr.overlap(d0, depth(other), start, other, reduce="mean") >= values[-1]


def test_pose_forms_and_relative_motion() -> None:
    R, t = pose_at(1.0, 2.0, 0.7)
    m34 = np.c_[R, t]
    m44 = np.vstack([m34, [0, 0, 0, 1]])
    for form in ((R, t), m34, m44):
        Rf, tf = as_rt(form)
        np.testing.assert_allclose(Rf, R) and np.testing.assert_allclose(tf, t)
    with pytest.raises(ValueError):
        as_rt(np.eye(3))
    pa, pb = pose_at(0, 0, 0.1), pose_at(1, 0.5, 2.0)
    R_ba, t_ba = relative_motion(pa, pb)
    X = np.array([0.3, -1.0, 2.0])
    np.testing.assert_allclose(R_ba @ (pa[0] @ X + pa[1]) + t_ba, pb[0] @ X + pb[1], atol=1e-12)
    centre = camera_center(*pa)
    np.testing.assert_allclose(pa[0] @ centre + pa[1], 0.0, atol=1e-12)
    np.testing.assert_allclose(pose_from_center(pa[0], centre)[1], pa[1], atol=1e-12)


def test_no_depth_gives_no_certainty() -> None:
    depth = np.full((16, 32), 2.0, np.float32)
    depth[:, :4] = 0
    flow, certain = corr.gt_warp(depth, depth, pose_at(0, 0), pose_at(0, 0))
    assert not certain[:, :4].any() and certain[:, 4:].all()
    np.testing.assert_allclose(flow, sphere.pixel_to_grid(sphere.pixel_grid(32, 16), 32, 16), atol=1e-6)
    assert np.isfinite(flow).all()
