"""edm_sfm.colmap: ERP database round trips, keypoint quantisation, mapper runs on a synthetic ERP scene."""

from __future__ import annotations

import math

import numpy as np
import pycolmap
import pytest

from edm_sfm import sphere
from edm_sfm.colmap import (
    Config,
    ErpDatabase,
    KeypointQuantizer,
    PairGeometry,
    camera_centers,
    incremental_options,
    run_mapper,
    write_model,
    write_ply,
    write_points_ply,
)
from edm_sfm.evaluation import position_errors
from edm_sfm.geometry.similarity import align_sim3, apply_sim3

W, H = 1024, 512


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return np.array(pycolmap.Rotation3d(q / np.linalg.norm(q)).matrix())


def _pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    t = rng.normal(size=3)
    return _random_rotation(rng), t / np.linalg.norm(t)


# --- database ---------------------------------------------------------------------------------


def test_database_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    kps = {name: (rng.random((50, 2)) * [W, H]).astype(np.float32) for name in "abc"}
    matches = np.stack([np.arange(40), rng.permutation(50)[:40]], axis=1).astype(np.uint32)
    R, t = _pose(rng)
    with ErpDatabase(tmp_path / "database.db") as db:
        ids = {name: db.add_image(f"{name}.jpg", W, H) for name in "ab"}
        ids["c"] = db.add_image("c.jpg", 2 * W, 2 * H)  # second size: second camera and rig
        assert db.add_image("a.jpg", W, H) == ids["a"]  # idempotent
        with pytest.raises(ValueError):
            db.add_image("a.jpg", 2 * W, 2 * H)
        for name, image_id in ids.items():
            db.set_keypoints(image_id, kps[name])
        db.write_pair(ids["a"], ids["b"], matches, PairGeometry(Config.CALIBRATED, R, t, matches[:30]))
        db.write_pair(ids["a"], ids["c"], matches, PairGeometry(Config.PANORAMIC, R))

    with ErpDatabase(tmp_path) as db:  # a folder opens <folder>/database.db
        assert db.image_ids() == {f"{n}.jpg": i for n, i in ids.items()}
        cams = {c.camera_id: c for c in db.db.read_all_cameras()}
        assert len(cams) == 2
        for cam in cams.values():
            assert cam.model == pycolmap.CameraModelId.EQUIRECTANGULAR
            np.testing.assert_array_equal(cam.params, [cam.width, cam.height])
        assert db.image_sizes() == {ids["a"]: (W, H), ids["b"]: (W, H), ids["c"]: (2 * W, 2 * H)}
        rigs = db.db.read_all_rigs()
        assert sorted(int(r.ref_sensor_id.id) for r in rigs) == sorted(cams)
        frames = db.db.read_all_frames()
        assert len(frames) == 3
        for frame in frames:
            (data_id,) = frame.data_ids
            image = db.db.read_image(data_id.id)
            assert image.frame_id == frame.frame_id
            assert data_id.sensor_id.id == image.camera_id
            rig = db.db.read_rig(frame.rig_id)
            assert rig.ref_sensor_id.id == image.camera_id
        for name, image_id in ids.items():
            np.testing.assert_array_equal(db.keypoints(image_id), kps[name])
        np.testing.assert_array_equal(db.read_matches(ids["a"], ids["b"]), matches)
        assert db.pairs() == sorted([(ids["a"], ids["b"]), (ids["a"], ids["c"])])
        geometry = db.read_two_view_geometry(ids["a"], ids["b"])
        assert geometry.config == Config.CALIBRATED
        np.testing.assert_allclose(geometry.rotation, R, atol=1e-12)
        np.testing.assert_allclose(geometry.translation, t, atol=1e-12)
        np.testing.assert_array_equal(geometry.inlier_matches, matches[:30])
        E = np.array(db.db.read_two_view_geometry(ids["a"], ids["b"]).E)
        t_x = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        np.testing.assert_allclose(E, t_x @ R, atol=1e-12)
        panoramic = db.read_two_view_geometry(ids["a"], ids["c"])
        assert panoramic.config == Config.PANORAMIC
        np.testing.assert_allclose(panoramic.translation, 0.0)
        np.testing.assert_array_equal(panoramic.inlier_matches, matches)  # all matches when none given
        assert db.read_two_view_geometry(ids["b"], ids["c"]) is None
        assert db.keypoints(999).shape == (0, 2)


def test_erp_camera_matches_sphere_convention(tmp_path):
    rng = np.random.default_rng(1)
    with ErpDatabase(tmp_path / "database.db") as db:
        cam = db.db.read_camera(db.db.read_image(db.add_image("a.jpg", W, H)).camera_id)
    bearings = rng.normal(size=(100, 3))
    bearings /= np.linalg.norm(bearings, axis=1, keepdims=True)
    uv = sphere.bearing_to_pixel(bearings, W, H)
    np.testing.assert_allclose(cam.img_from_cam(bearings), uv, atol=1e-6)


def test_pair_order_is_swapped_for_colmap(tmp_path):
    rng = np.random.default_rng(2)
    R, t = _pose(rng)
    matches = np.array([[0, 5], [1, 6], [2, 7]], dtype=np.uint32)
    with ErpDatabase(tmp_path / "database.db") as db:
        small, large = db.add_image("a.jpg", W, H), db.add_image("b.jpg", W, H)
        db.set_keypoints(small, np.zeros((10, 2)))
        db.set_keypoints(large, np.zeros((10, 2)))
        # written as (large, small): column 0 indexes `large`, the pose is cam_small_from_cam_large
        db.write_pair(large, small, matches, PairGeometry(Config.CALIBRATED, R, t))
        assert db.pairs() == [(small, large)]
        assert db.has_pair(small, large) and db.has_pair(large, small)
        np.testing.assert_array_equal(db.read_matches(large, small), matches)
        np.testing.assert_array_equal(db.read_matches(small, large), matches[:, ::-1])
        forward = db.read_two_view_geometry(small, large)
        np.testing.assert_allclose(forward.rotation, R.T, atol=1e-12)
        np.testing.assert_allclose(forward.translation, -R.T @ t, atol=1e-12)
        np.testing.assert_array_equal(forward.inlier_matches, matches[:, ::-1])
        backward = db.read_two_view_geometry(large, small)
        np.testing.assert_allclose(backward.rotation, R, atol=1e-12)
        np.testing.assert_allclose(backward.translation, t, atol=1e-12)
        inverted = PairGeometry(Config.CALIBRATED, R, t, matches).inverted()
        np.testing.assert_allclose(inverted.rotation, forward.rotation, atol=1e-12)
        np.testing.assert_allclose(inverted.translation, forward.translation, atol=1e-12)
        # COLMAP stores the pair under (small, large)
        tvg = db.db.read_two_view_geometry(small, large)
        x1 = rng.normal(size=3)
        x2 = np.array(tvg.cam2_from_cam1.rotation.matrix()) @ x1 + np.array(tvg.cam2_from_cam1.translation)
        np.testing.assert_allclose(R @ x2 + t, x1, atol=1e-12)  # cam_small_from_cam_large undoes it


def test_set_keypoints_replaces_and_rewrites(tmp_path):
    with ErpDatabase(tmp_path / "database.db") as db:
        a, b = db.add_image("a.jpg", W, H), db.add_image("b.jpg", W, H)
        db.set_keypoints(a, np.ones((5, 2)))
        db.set_keypoints(a, np.full((8, 2), 2.0))  # write_keypoints alone would fail here
        np.testing.assert_array_equal(db.keypoints(a), np.full((8, 2), 2.0, np.float32))
        db.set_keypoints(b, np.ones((8, 2)))
        db.write_pair(a, b, np.array([[7, 0]]), PairGeometry(Config.CALIBRATED, np.eye(3), [1.0, 0, 0]))
        with pytest.raises(ValueError):
            db.set_keypoints(a, np.ones((4, 2)))  # would orphan keypoint 7 of a
        db.set_keypoints(b, np.ones((3, 2)))  # b only uses keypoint 0
        assert len(db.keypoints(b)) == 3
        with pytest.raises(ValueError):
            db.write_pair(a, b, np.array([[0, 3]]))  # beyond b's keypoints
        # a replaced pair: new matches, a failed geometry keeps no inliers, zero-match pairs stay listed
        db.write_pair(a, b, np.array([[1, 1], [2, 2]]), PairGeometry(Config.DEGENERATE))
        np.testing.assert_array_equal(db.read_matches(a, b), [[1, 1], [2, 2]])
        failed = db.read_two_view_geometry(a, b)
        assert failed.config == Config.DEGENERATE and failed.rotation is None and len(failed.inlier_matches) == 0
        c = db.add_image("c.jpg", W, H)
        db.write_pair(a, c, np.zeros((0, 2)), PairGeometry.from_pose("failed", None, None))
        assert db.pairs() == [(a, b), (a, c)] and db.pairs(include_empty=False) == [(a, b)]


# --- quantiser --------------------------------------------------------------------------------


def test_quantizer_forms_three_view_tracks():
    rng = np.random.default_rng(3)
    ids = (1, 2, 3)
    q = KeypointQuantizer(2.0, {i: (W, H) for i in ids})
    # 200 scene points, observed at cell centres (so that 0.3 px of jitter never leaves the cell)
    cells = rng.choice((W // 2) * (H // 2), size=(3, 200), replace=False)
    truth = {i: np.stack([cells[k] % (W // 2), cells[k] // (W // 2)], 1) * 2.0 + 1.0 for k, i in enumerate(ids)}

    def jitter(points):
        return points + rng.uniform(-0.3, 0.3, size=points.shape)

    ab = q.add_pair(1, 2, jitter(truth[1]), jitter(truth[2]))
    bc = q.add_pair(2, 3, jitter(truth[2]), jitter(truth[3]))
    ac = q.add_pair(1, 3, jitter(truth[1]), jitter(truth[3]))
    assert ab.dtype == np.uint32 and ab.shape == (200, 2)
    for i in ids:
        assert q.num_keypoints(i) == 200
    np.testing.assert_array_equal(ab[:, 1], bc[:, 0])  # the same keypoint of B in A-B and B-C
    np.testing.assert_array_equal(ab[:, 0], ac[:, 0])
    np.testing.assert_array_equal(bc[:, 1], ac[:, 1])
    # the running mean stays within the cell and near the truth
    kps = q.keypoints(2)
    assert kps.dtype == np.float32 and kps.shape == (200, 2)
    assert np.abs(kps[ab[:, 1]] - truth[2]).max() < 0.3


def test_quantizer_dedup_keeps_best_score():
    q = KeypointQuantizer(2.0, {1: (W, H), 2: (W, H)})
    pa = np.array([[10.2, 10.2], [10.8, 10.9], [50.0, 50.0], [90.0, 90.0]])
    pb = np.array([[20.0, 20.0], [30.0, 30.0], [20.5, 20.5], [40.0, 40.0]])
    m = q.add_pair(1, 2, pa, pb, scores=[0.5, 0.9, 0.8, 0.1])
    # A's cell (5, 5) appears twice: the 0.9 one wins; then B's cell (10, 10) is taken by nobody else
    # until the 0.8 match, which gets it; the 0.5 match loses on A.
    assert len(m) == 3
    assert len(set(m[:, 0])) == 3 and len(set(m[:, 1])) == 3
    np.testing.assert_allclose(q.keypoints(1)[m[0, 0]], [10.8, 10.9], atol=1e-6)  # first kept = best score
    np.testing.assert_allclose(q.keypoints(2)[m[0, 1]], [30.0, 30.0], atol=1e-6)
    # greedy, not two-pass: (a1,b1) .9, (a2,b1) .8, (a2,b2) .7 keeps (a1,b1) and (a2,b2)
    q = KeypointQuantizer(2.0)
    m = q.add_pair(1, 2, [[1, 1], [5, 5], [5, 5]], [[1, 1], [1, 1], [9, 9]], scores=[0.9, 0.8, 0.7])
    np.testing.assert_array_equal(q.keypoints(1)[m[:, 0]], [[1, 1], [5, 5]])
    np.testing.assert_array_equal(q.keypoints(2)[m[:, 1]], [[1, 1], [9, 9]])


def test_quantizer_seam():
    q = KeypointQuantizer(2.0, {1: (W, H), 2: (W, H)})
    pa = np.array([[0.1, 100.0], [W - 0.1, 100.0], [W + 0.3, 100.0], [float(W), 100.0], [5.0, float(H)]])
    pb = np.array([[10.0, 10.0], [20.0, 20.0], [30.0, 30.0], [40.0, 40.0], [50.0, 50.0]])
    m = q.add_pair(1, 2, pa, pb)
    kps = q.keypoints(1)
    # u = 0.1 and u = W - 0.1 are in the first and last columns: two keypoints, both inside [0, W)
    # u = W + 0.3 wraps to 0.3 and u = W to 0: both in 0.1's cell, so deduplicated away
    assert len(m) == 3 and len(kps) == 3
    assert kps[:, 0].min() >= 0 and kps[:, 0].max() < W
    np.testing.assert_allclose(kps[m[0, 0]], [0.1, 100.0], atol=1e-5)
    np.testing.assert_allclose(kps[m[1, 0]], [W - 0.1, 100.0], atol=1e-4)
    # a later pair's point at u = W joins the u = 0.1 cell; v = H joins the last row
    m2 = q.add_pair(1, 2, [[float(W), 100.0], [5.0, H - 0.5]], [[60.0, 60.0], [70.0, 70.0]])
    assert m2[0, 0] == m[0, 0] and m2[1, 0] == m[2, 0]
    np.testing.assert_allclose(q.keypoints(1)[m[0, 0]], [0.05, 100.0], atol=1e-5)  # mean of 0.1 and 0


def test_quantizer_seed_resume(tmp_path):
    rng = np.random.default_rng(4)
    first = KeypointQuantizer(2.0, {1: (W, H), 2: (W, H)})
    pa, pb = rng.random((100, 2)) * [W, H], rng.random((100, 2)) * [W, H]
    m1 = first.add_pair(1, 2, pa, pb)
    with ErpDatabase(tmp_path / "database.db") as db:
        a, b = db.add_image("a.jpg", W, H), db.add_image("b.jpg", W, H)
        assert (a, b) == (1, 2)
        db.set_keypoints(a, first.keypoints(1))
        db.set_keypoints(b, first.keypoints(2))
        db.write_pair(a, b, m1, PairGeometry(Config.CALIBRATED, np.eye(3), [1.0, 0.0, 0.0]))
    with ErpDatabase(tmp_path / "database.db") as db:
        resumed = KeypointQuantizer.from_database(db, 2.0)
    before = resumed.keypoints(1).copy()
    np.testing.assert_array_equal(before, first.keypoints(1))
    # the same points again map to the same indices; new points append after the seeds
    m2 = resumed.add_pair(1, 2, pa, pb)
    np.testing.assert_array_equal(m2, m1)
    m3 = resumed.add_pair(1, 3, [[W - 1.0, H - 1.0]], [[1.0, 1.0]])
    assert m3[0, 0] == len(before)
    np.testing.assert_allclose(resumed.keypoints(1)[: len(before)], before, atol=1e-4)
    with pytest.raises(ValueError):
        resumed.seed(1, before)  # seeding after pairs would shift indices


# --- evaluation -------------------------------------------------------------------------------


def test_align_sim3_recovers_a_similarity():
    rng = np.random.default_rng(5)
    src = rng.normal(size=(20, 3))
    R = _random_rotation(rng)
    dst = apply_sim3(src, 2.5, R, np.array([1.0, -2.0, 3.0]))
    scale, R_est, t_est = align_sim3(src, dst)
    assert scale == pytest.approx(2.5)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, [1.0, -2.0, 3.0], atol=1e-10)
    assert position_errors(src, dst).max() < 1e-10
    mirrored = dst * np.array([1.0, 1.0, -1.0])  # a reflection is not a similarity: R stays proper
    assert np.linalg.det(align_sim3(src, mirrored)[1]) == pytest.approx(1.0)


# --- mappers on a synthetic ERP scene ---------------------------------------------------------


def _synthetic_scene(seed: int = 0, n_cams: int = 6, n_points: int = 600) -> dict:
    """Cameras inside a 8 x 3 x 6 m box, random yaw; points on the box's six faces."""
    rng = np.random.default_rng(seed)
    half = np.array([4.0, 1.5, 3.0])
    centers = rng.uniform(-1.0, 1.0, size=(n_cams, 3)) * np.array([2.0, 0.3, 1.5])
    rotations = np.array([sphere.rotation_about_y(rng.uniform(-math.pi, math.pi)) for _ in range(n_cams)])
    points = rng.uniform(-1.0, 1.0, size=(n_points, 3)) * half
    face = rng.integers(0, 6, n_points)
    axis, sign = face // 2, np.where(face % 2 == 0, -1.0, 1.0)
    points[np.arange(n_points), axis] = sign * half[axis]
    return {"centers": centers, "rotations": rotations, "points": points}


def _project(scene: dict, i: int) -> np.ndarray:
    cam = (scene["points"] - scene["centers"][i]) @ scene["rotations"][i].T  # cam_from_world
    return sphere.bearing_to_pixel(cam, W, H)


def _relative_pose(scene: dict, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    """GT cam_j_from_cam_i with a unit translation (what a two-view solver gives)."""
    Ri, Rj = scene["rotations"][i], scene["rotations"][j]
    ti, tj = -Ri @ scene["centers"][i], -Rj @ scene["centers"][j]
    R = Rj @ Ri.T
    t = tj - R @ ti
    return R, t / np.linalg.norm(t)


def _write_scene(scene: dict, database_path, noise_px: float = 0.3) -> list[str]:
    """Every pair's matches (jittered per pair, like dense matches) -> quantised keypoints -> database."""
    rng = np.random.default_rng(1)
    n = len(scene["centers"])
    names = [f"pano_{i:02d}.jpg" for i in range(n)]
    uv = [_project(scene, i) for i in range(n)]
    with ErpDatabase(database_path) as db:
        ids = [db.add_image(name, W, H) for name in names]
        q = KeypointQuantizer.from_database(db, cell_size=2.0)
        matches = {}
        for a in range(n):
            for b in range(a + 1, n):
                pa = uv[a] + rng.normal(scale=noise_px, size=uv[a].shape)
                pb = uv[b] + rng.normal(scale=noise_px, size=uv[b].shape)
                matches[a, b] = q.add_pair(ids[a], ids[b], pa, pb)
        for image_id in ids:
            db.set_keypoints(image_id, q.keypoints(image_id))
        for (a, b), m in matches.items():
            R, t = _relative_pose(scene, a, b)
            if a % 2:  # exercise the reversed order too
                db.write_pair(ids[b], ids[a], m[:, ::-1], PairGeometry(Config.CALIBRATED, R, t).inverted())
            else:
                db.write_pair(ids[a], ids[b], m, PairGeometry(Config.CALIBRATED, R, t))
    return names


@pytest.fixture(scope="module")
def scene_database(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    scene = _synthetic_scene()
    names = _write_scene(scene, root / "database.db")
    (root / "images").mkdir()
    return root, scene, names


def _check_model(model, scene, names, tolerance_m: float) -> None:
    assert model is not None
    centers = camera_centers(model)
    assert sorted(centers) == names, "every image registers"
    estimated = np.array([centers[name] for name in names])
    errors = position_errors(estimated, scene["centers"])
    assert errors.max() < tolerance_m, errors
    assert model.num_points3D() > 400


@pytest.mark.parametrize("mapper", ["incremental", "global"])
def test_mapper_registers_synthetic_scene(scene_database, tmp_path, mapper):
    root, scene, names = scene_database
    options = {"random_seed": 0, "num_threads": 2}
    model = run_mapper(root / "database.db", root / "images", tmp_path / "mapper", mapper, options)
    _check_model(model, scene, names, tolerance_m=0.01)


def test_mapper_without_model_returns_none(tmp_path):
    with ErpDatabase(tmp_path / "database.db") as db:
        for i in range(3):
            db.add_image(f"{i}.jpg", W, H)
    for mapper in ("incremental", "global"):
        assert run_mapper(tmp_path / "database.db", None, tmp_path / mapper, mapper) is None


def test_mapper_options():
    options = incremental_options({"mapper.init_min_tri_angle": 8.0})
    assert options.mapper.init_min_tri_angle == 8.0
    assert not options.ba_refine_focal_length and not options.ba_refine_extra_params
    with pytest.raises(AttributeError):
        incremental_options({"mapper.no_such_option": 1})
    with pytest.raises(ValueError):
        run_mapper("x.db", None, "out", mapper="hierarchical")


def test_write_model_and_ply(scene_database, tmp_path):
    root, scene, names = scene_database
    model = run_mapper(root / "database.db", None, tmp_path / "mapper", "incremental", {"random_seed": 0})
    assert model is not None
    rng = np.random.default_rng(6)
    for point in model.points3D.values():
        point.color = rng.integers(0, 256, 3).astype(np.uint8)
    binary = write_model(model, tmp_path / "out")
    for name in ("cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"):
        assert (binary / name).is_file()
    for name in ("cameras.txt", "images.txt", "points3D.txt", "rigs.txt", "frames.txt"):
        assert (tmp_path / "out" / "sparse" / "0_text" / name).is_file()
    reread = pycolmap.Reconstruction(str(binary))
    assert reread.num_reg_images() == len(names) and reread.num_points3D() == model.num_points3D()
    assert reread.cameras[1].model == pycolmap.CameraModelId.EQUIRECTANGULAR

    ply = write_points_ply(model, tmp_path / "out" / "points.ply")
    o3d = pytest.importorskip("open3d")
    cloud = o3d.io.read_point_cloud(str(ply))
    xyz = np.array([p.xyz for p in model.points3D.values()])
    rgb = np.array([p.color for p in model.points3D.values()])
    np.testing.assert_allclose(np.asarray(cloud.points), xyz, atol=1e-5 * (1 + np.abs(xyz).max()))
    np.testing.assert_array_equal(np.round(np.asarray(cloud.colors) * 255).astype(np.uint8), rgb)
    assert not list((tmp_path / "out").glob(".points.ply.*"))  # no temp file left behind

    write_ply(tmp_path / "empty.ply", np.zeros((0, 3)))
    assert b"element vertex 0" in (tmp_path / "empty.ply").read_bytes()
