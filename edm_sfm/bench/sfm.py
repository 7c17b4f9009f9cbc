"""``edm-sfm bench sfm``: the three mappers on the same synthetic ERP databases.

A scene is a room mesh from the data engine (the bundled sample room, or layouts built with its mesh builders)
and a walking loop of panoramas. Points are sampled on the surfaces, kept where visible (ray-cast occlusion),
projected with :func:`edm_sfm.sphere.bearing_to_pixel` plus pixel noise; each pair of nearby cameras gets the
matches of their common points plus random outlier matches, and a few far pairs get consistent but wrong
matches (a rotated copy: the "symmetric room" confusion). Every pair is verified by *our* two-view solver and
written into an :class:`~edm_sfm.colmap.ErpDatabase` exactly as the reconstruction pipeline does. Then the
``gtsam``, ``colmap-incremental`` and ``colmap-global`` mappers run on that database and are scored after a
Sim(3) alignment (:func:`edm_sfm.evaluation.evaluate_poses`).
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pycolmap

from edm_sfm import sphere
from edm_sfm.colmap import ErpDatabase, PairGeometry, run_mapper
from edm_sfm.data.mesh import Scene, box, room
from edm_sfm.data.render import first_surface
from edm_sfm.data.sample import sample_scene, sample_trajectory
from edm_sfm.evaluation import accurate_poses, evaluate_poses
from edm_sfm.geometry import relative_pose
from edm_sfm.geometry.poses import camera_center, pose_from_center

MAPPERS = ("gtsam", "colmap-incremental", "colmap-global")
LAYOUTS = ("sample", "hall", "two-rooms")
Pose = tuple[np.ndarray, np.ndarray]


@dataclass
class SceneSpec:
    """One synthetic database: layout, number of panoramas, seed and the match model."""

    layout: str = "sample"
    num_views: int = 20
    seed: int = 0
    width: int = 2048
    num_points: int = 8000
    detect_ratio: float = 0.8  # a visible point is a keypoint of an image with this probability
    pixel_noise: float = 0.5
    noise: str = "pixel"  # "pixel": isotropic in ERP pixels (a detector on the ERP image); "angular": isotropic
    # on the sphere with the same sigma at the equator (dense spherical matches such as EDM's)
    outlier_ratio: float = 0.2  # fraction of a pair's matches that are random
    wrong_pairs: int = 2
    wrong_kind: str = "rotation"  # "rotation": a false pure rotation; "symmetric": the room turned 180° about its
    # centre (a false motion with translation, verified "ok": the symmetric-room confusion of indoor SfM)
    max_pair_distance: float = 3.0  # metres; farther pairs are not matched (a matcher fails there)
    min_common: int = 30
    max_matches: int = 400


# --- scenes and trajectories -----------------------------------------------------------------


def _hall() -> tuple[Scene, np.ndarray]:
    """A 12 x 4 x 3 m hall with four pillars on its axis; a loop around them."""
    parts = [room(12.0, 4.0, 3.0, 0, 0, 0)]
    parts += [box((x - 0.2, -3.0, -0.2), (x + 0.2, 0.0, 0.2), 0) for x in (-3.6, -1.2, 1.2, 3.6)]
    loop = np.array([(-5.0, -1.1), (5.0, -1.1), (5.0, 1.1), (-5.0, 1.1)])
    return Scene(type(parts[0]).concat(parts), []), loop


def _two_rooms() -> tuple[Scene, np.ndarray]:
    """Two 5.5 x 5 x 2.7 m rooms joined by a 1 m doorway in a partition wall; a figure-of-eight walk."""
    parts = [room(11.0, 5.0, 2.7, 0, 0, 0),
             box((-0.1, -2.7, -2.5), (0.1, 0.0, -0.5), 0), box((-0.1, -2.7, 0.5), (0.1, 0.0, 2.5), 0),
             box((-0.1, -2.7, -0.5), (0.1, -2.1, 0.5), 0),  # lintel
             box((-4.0, -0.8, 1.2), (-2.8, 0.0, 2.0), 0), box((3.0, -1.8, -2.4), (4.5, 0.0, -1.9), 0)]
    loop = np.array([(-1.2, -0.1), (1.2, -0.1), (3.0, -1.3), (4.3, 0.0), (3.0, 1.5), (1.2, 0.15), (-1.2, 0.15),
                     (-3.0, 0.6), (-4.3, -0.5), (-3.0, -1.6)])
    return Scene(type(parts[0]).concat(parts), []), loop


def _walk(loop: np.ndarray, num_views: int, rng: np.random.Generator) -> list[Pose]:
    """Poses along a closed polyline: steps 0.4-0.85 m, heights 1.25-1.65 m, yaw random walk, tilt <= 3°."""
    closed = np.vstack([loop, loop[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    s = (rng.uniform(0, arc[-1]) + np.concatenate([[0.0], np.cumsum(rng.uniform(0.4, 0.85, num_views - 1))])) % arc[-1]
    xz = np.stack([np.interp(s, arc, closed[:, k]) for k in range(2)], axis=1) + rng.normal(0, 0.05, (num_views, 2))
    heights = np.clip(1.45 + np.cumsum(rng.uniform(-0.1, 0.1, num_views)), 1.25, 1.65)
    yaws = rng.uniform(-math.pi, math.pi) + np.cumsum(rng.uniform(-1.0, 1.0, num_views))
    poses = []
    for (x, z), h, yaw in zip(xz, heights, yaws):
        tilt, direction = math.radians(rng.uniform(0.0, 3.0)), rng.uniform(0.0, 2 * math.pi)
        R = sphere.look_rotation(float(yaw), tilt * math.cos(direction), tilt * math.sin(direction)).T
        poses.append(pose_from_center(R, np.array([x, -h, z])))
    return poses


def scene_and_poses(layout: str, num_views: int, seed: int) -> tuple[Scene, list[Pose]]:
    """The mesh and the ground-truth ``cam_from_world`` poses of a layout (world y down, floor y = 0)."""
    if layout == "sample":
        return sample_scene(seed), sample_trajectory(seed, num_views)
    builders = {"hall": _hall, "two-rooms": _two_rooms}
    if layout not in builders:
        raise ValueError(f"unknown layout {layout!r}; choose from {LAYOUTS}")
    scene, loop = builders[layout]()
    return scene, _walk(loop, num_views, np.random.default_rng([seed, 7]))


def surface_points(scene: Scene, count: int, rng: np.random.Generator) -> np.ndarray:
    """Points uniformly (by area) on the mesh, nudged 1 mm off the surface along the normal."""
    v = scene.mesh.vertices[scene.mesh.triangles]
    normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    area = 0.5 * np.linalg.norm(normals, axis=1)
    tri = rng.choice(len(area), count, p=area / area.sum())
    a, b = rng.random((2, count))
    flip = a + b > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    p = v[tri, 0] + a[:, None] * (v[tri, 1] - v[tri, 0]) + b[:, None] * (v[tri, 2] - v[tri, 0])
    return p + 1e-3 * normals[tri] / (2 * area[tri, None])


def visibility(scene: Scene, poses: list[Pose], points: np.ndarray) -> np.ndarray:
    """(V, N) bool: the point is the first surface hit on the ray from the camera centre."""
    raycaster = scene.raycaster()
    return np.stack([first_surface(raycaster, camera_center(R, t), points) for R, t in poses])


# --- the database --------------------------------------------------------------------------------


def _project(R: np.ndarray, t: np.ndarray, points: np.ndarray, width: int, noise: float, model: str,
             rng: np.random.Generator) -> np.ndarray:
    """Noisy ERP pixels of world points; ``model`` "pixel" or "angular" (see :class:`SceneSpec`)."""
    b = sphere.unit(points @ R.T + t)
    if model == "angular":
        b = b + rng.normal(0, noise * 2 * math.pi / width, b.shape)  # tangent part ~ isotropic on the sphere
        noise = 0.0
    uv = sphere.bearing_to_pixel(b, width, width // 2) + rng.normal(0, noise, (len(points), 2))
    uv[:, 0] %= width
    uv[:, 1] = np.clip(uv[:, 1], 0.0, width // 2 - 1e-3)
    return uv


def make_database(path: str | Path, spec: SceneSpec) -> dict:
    """Write a verified ERP database for ``spec``; returns ``names``, ``poses`` ({name: (R, t)}) and counts."""
    rng = np.random.default_rng([spec.seed, 11])
    scene, poses = scene_and_poses(spec.layout, spec.num_views, spec.seed)
    points = surface_points(scene, spec.num_points, rng)
    visible = visibility(scene, poses, points) & (rng.random((len(poses), len(points))) < spec.detect_ratio)
    width, height = spec.width, spec.width // 2
    names = [f"pano_{k:03d}.jpg" for k in range(len(poses))]
    keypoints, index = [], []  # per image: keypoints (pixels); point id -> keypoint index (-1 = none)
    for k, (R, t) in enumerate(poses):
        ids = np.flatnonzero(visible[k])
        distractors = rng.uniform((0, 0), (width, height), (int(0.2 * len(ids)) + 20, 2))
        keypoints.append(np.vstack([_project(R, t, points[ids], width, spec.pixel_noise, spec.noise, rng),
                                    distractors]))
        lookup = np.full(len(points), -1)
        lookup[ids] = np.arange(len(ids))
        index.append(lookup)
    centres = np.array([camera_center(R, t) for R, t in poses])
    counts = {"pairs": 0, "ok": 0, "pure_rotation": 0, "failed": 0, "wrong_pairs": 0}
    pair_matches = {}
    for i in range(len(poses)):
        for j in range(i + 1, len(poses)):
            if np.linalg.norm(centres[i] - centres[j]) > spec.max_pair_distance:
                continue
            common = np.flatnonzero(visible[i] & visible[j])
            if len(common) < spec.min_common:
                continue
            common = rng.permutation(common)[: spec.max_matches]
            inliers = np.stack([index[i][common], index[j][common]], axis=1)
            pair_matches[(i, j)] = np.vstack([inliers, _outliers(inliers, len(keypoints[i]), len(keypoints[j]),
                                                                 spec.outlier_ratio, rng)])
    far = [(i, j) for i in range(len(poses)) for j in range(i + 1, len(poses)) if (i, j) not in pair_matches]
    for n in rng.permutation(len(far))[: spec.wrong_pairs]:
        i, j = far[n]
        if spec.wrong_kind == "symmetric":
            pair_matches[(i, j)] = _symmetric_matches(keypoints, points, visible, index, poses, centres,
                                                      i, j, spec, rng)
        else:
            pair_matches[(i, j)] = _wrong_matches(keypoints, i, j, width, rng)
        counts["wrong_pairs"] += 1
    path = Path(path)
    if path.exists():
        path.unlink()
    max_error_deg = 2.0 * 360.0 / width  # the pipeline's default: 2 px
    with ErpDatabase(path) as db:
        ids = [db.add_image(n, width, height) for n in names]
        for k, kps in enumerate(keypoints):
            db.set_keypoints(ids[k], kps)
        for (i, j), matches in sorted(pair_matches.items()):
            ba = sphere.pixel_to_bearing(keypoints[i][matches[:, 0]], width, height)
            bb = sphere.pixel_to_bearing(keypoints[j][matches[:, 1]], width, height)
            pose = relative_pose(ba, bb, max_error_deg=max_error_deg, min_inliers=15, seed=i * 1000 + j)
            status = pose.status if pose.num_inliers >= 15 else "failed"
            geometry = PairGeometry.from_pose(status, pose.rotation, pose.translation,
                                              matches[pose.inliers].astype(np.uint32))
            db.write_pair(ids[i], ids[j], matches.astype(np.uint32), geometry)
            counts["pairs"] += 1
            counts[status] += 1
    return {"names": names, "poses": dict(zip(names, poses)), "counts": counts,
            "keypoints": int(sum(len(k) for k in keypoints))}


def _outliers(inliers: np.ndarray, n_i: int, n_j: int, ratio: float, rng: np.random.Generator) -> np.ndarray:
    """Random one-to-one matches between keypoints that are not already matched in this pair."""
    count = int(round(len(inliers) * ratio / (1.0 - ratio)))
    free_i = np.setdiff1d(np.arange(n_i), inliers[:, 0])
    free_j = np.setdiff1d(np.arange(n_j), inliers[:, 1])
    count = min(count, len(free_i), len(free_j))
    return np.stack([rng.choice(free_i, count, replace=False), rng.choice(free_j, count, replace=False)], axis=1)


def _wrong_matches(keypoints: list[np.ndarray], i: int, j: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """Consistent matches under a false pure rotation: keypoints of i mapped by a random yaw onto new keypoints
    of j (a repeated-structure confusion that two-view verification accepts and only cycles can reject)."""
    height = width // 2
    pick = rng.choice(len(keypoints[i]), min(200, len(keypoints[i])), replace=False)
    R = sphere.rotation_about_y(rng.uniform(0.5, 2 * math.pi - 0.5))
    b = sphere.pixel_to_bearing(keypoints[i][pick], width, height) @ R.T
    uv = sphere.bearing_to_pixel(b, width, height) + rng.normal(0, 0.5, (len(pick), 2))
    uv[:, 0] %= width
    uv[:, 1] = np.clip(uv[:, 1], 0.0, height - 1e-3)
    start = len(keypoints[j])
    keypoints[j] = np.vstack([keypoints[j], uv])
    return np.stack([pick, start + np.arange(len(pick))], axis=1)


def _symmetric_matches(keypoints: list[np.ndarray], points: np.ndarray, visible: np.ndarray, index: list[np.ndarray],
                       poses: list[Pose], centres: np.ndarray, i: int, j: int, spec: SceneSpec,
                       rng: np.random.Generator) -> np.ndarray:
    """Matches of i's keypoints to new keypoints of j where j would see the room turned 180° about the vertical
    axis through the walk's centre: geometrically consistent with a false motion *with* translation, so the
    two-view check calls the pair "ok"; only the global structure (cycles, tracks) can reject it."""
    ids = np.flatnonzero(visible[i])
    ids = rng.choice(ids, min(200, len(ids)), replace=False)
    centre = centres.mean(axis=0) * np.array([1.0, 0.0, 1.0])
    turned = (points[ids] - centre) @ sphere.rotation_about_y(math.pi).T + centre
    uv = _project(*poses[j], turned, spec.width, spec.pixel_noise, spec.noise, rng)
    start = len(keypoints[j])
    keypoints[j] = np.vstack([keypoints[j], uv])
    return np.stack([index[i][ids], start + np.arange(len(ids))], axis=1)


# --- running and scoring ---------------------------------------------------------------------------


def model_poses(reconstruction: pycolmap.Reconstruction | None) -> dict[str, Pose]:
    if reconstruction is None:
        return {}
    out = {}
    for image in reconstruction.images.values():
        if image.has_pose:
            pose = image.cam_from_world()
            out[image.name] = (np.asarray(pose.rotation.matrix()), np.asarray(pose.translation))
    return out


def run_one(mapper: str, database: Path, work: Path) -> tuple[pycolmap.Reconstruction | None, dict]:
    """One mapper on a database; returns the model and its stage timings."""
    start = time.perf_counter()
    if mapper == "gtsam":
        from edm_sfm.sfm.gtsam_mapper import run_gtsam_mapper

        rec, stats = run_gtsam_mapper(database, None, progress=False)
        timings = dict(stats["timings_s"])
    else:
        rec = run_mapper(database, None, work / mapper, mapper=mapper.removeprefix("colmap-"))
        timings = {}
    timings["total"] = round(time.perf_counter() - start, 3)
    return rec, timings


ACCURATE_POSITION_M = 0.1  # an image is "accurate" within 10 cm and 2° of the truth (robust Sim(3) alignment)
ACCURATE_ROTATION_DEG = 2.0


def score(rec: pycolmap.Reconstruction | None, reference: dict[str, Pose]) -> dict:
    """Registered count, accurate count (:data:`ACCURATE_POSITION_M`, :data:`ACCURATE_ROTATION_DEG`), median
    rotation / position error (metres, after a Sim(3) alignment of all registered images), mean angular error."""
    from edm_sfm.sfm.model_output import mean_angular_error_deg

    est = model_poses(rec)
    ev = evaluate_poses(est, reference)
    return {"registered": len(est), "images": len(reference),
            **accurate_poses(est, reference, ACCURATE_POSITION_M, ACCURATE_ROTATION_DEG),
            "median_rotation_error_deg": ev["median_rotation_error_deg"],
            "median_position_error_m": ev["median_position_error"],
            "max_position_error_m": ev["max_position_error"],
            "mean_angular_error_deg": mean_angular_error_deg(rec) if rec is not None else float("nan")}


def bench_scene(spec: SceneSpec, mappers=MAPPERS, work: Path | None = None) -> dict:
    """Build one database and run every mapper on it."""
    with tempfile.TemporaryDirectory(prefix="edm_bench_sfm_") as tmp:
        work = Path(work or tmp)
        work.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        data = make_database(work / "database.db", spec)
        row = {"scene": asdict(spec), "database": {**data["counts"], "seconds": round(time.perf_counter() - start, 2)},
               "mappers": {}}
        for mapper in mappers:
            rec, timings = run_one(mapper, work / "database.db", work)
            row["mappers"][mapper] = {**score(rec, data["poses"]), "seconds": timings}
    return row


def format_table(rows: list[dict]) -> str:
    lines = [f"{'scene':<22}{'mapper':<20}{'reg':>7}{'rot°':>8}{'pos m':>9}{'ang°':>8}{'sec':>8}"]
    for row in rows:
        s = row["scene"]
        name = f"{s['layout']}/{s['num_views']}/s{s['seed']}"
        for mapper, r in row["mappers"].items():
            lines.append(f"{name:<22}{mapper:<20}{r['registered']:>3}/{r['images']:<3}"
                         f"{r['median_rotation_error_deg']:>8.3f}{r['median_position_error_m']:>9.4f}"
                         f"{r['mean_angular_error_deg']:>8.3f}{r['seconds']['total']:>8.2f}")
    return "\n".join(lines)


def summarize(rows: list[dict]) -> dict:
    """Per mapper: total registered, median of the per-scene median position errors, total seconds."""
    out = {}
    for mapper in rows[0]["mappers"] if rows else ():
        rs = [row["mappers"][mapper] for row in rows]
        pos = [r["median_position_error_m"] for r in rs]
        out[mapper] = {"registered": int(sum(r["registered"] for r in rs)), "images": int(sum(r["images"] for r in rs)),
                       "median_position_error_m": float(np.nanmedian(pos)) if np.isfinite(pos).any() else float("nan"),
                       "seconds": round(sum(r["seconds"]["total"] for r in rs), 2)}
    return out
