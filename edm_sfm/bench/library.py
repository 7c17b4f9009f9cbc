"""``edm-sfm bench library``: the project's hand-written geometry against the libraries that do the same: the
spherical two-view solver (:func:`edm_sfm.geometry.relative_pose`) against pycolmap's
``estimate_two_view_geometry`` on two ``EQUIRECTANGULAR`` cameras, on synthetic bearings and on real SIFT pairs;
the PLY writers against pycolmap's ``export_PLY`` and open3d; Rodrigues and Kabsch against scipy's ``Rotation``;
the chordal rotation initialisation against GTSAM's ``InitializePose3``.

Parts (``--parts``): ``two-view`` (synthetic matches: baseline, small baseline, pure rotation, per outlier ratio and
noise, several seeds: rotation and translation-direction errors, pure rotations recognised, inlier recall /
precision, seconds), ``two-view-real`` (``--data``: the outdoor pairs, no ground truth, so the two solvers'
agreement; the Poly Haven CC0 panoramas against a turned, re-exposed copy, an exact pure rotation), ``ply``,
``so3``, ``chordal`` (:mod:`edm_sfm.bench.library_parts`). A part whose hand-written code was replaced by the
library call compares against the former code, kept in the benchmark as its reference. Each decision is written
in the docstring of the function it concerns.
"""

from __future__ import annotations

import math
import statistics
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pycolmap

from ..geometry import direction_angle_deg, relative_pose, rotation_angle_deg, rotation_from_axis_angle
from ..sphere import bearing_to_pixel, unit

PARTS = ("two-view", "two-view-real", "ply", "so3", "chordal")
MOTIONS = {"baseline": 1.0, "small": 0.1, "rotation": 0.0}  # baseline length; the points lie 2-10 away
SOLVERS = ("ours", "pycolmap")
WIDTH = 2048  # the virtual ERP camera that carries synthetic bearings to pycolmap as pixels


# --- two-view -----------------------------------------------------------------------------------


def synthetic_pair(num: int, outlier_ratio: float, noise_deg: float, baseline: float,
                   seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bearings (a, b) of points all around camera a (2-10 away), ``X_b = R X_a + t`` with a random rotation of
    10-60° and |t| = ``baseline``, isotropic angular noise, and a share of b's bearings replaced by random ones.
    Returns (bearings_a, bearings_b, R, t, true inlier mask)."""
    rng = np.random.default_rng(seed)
    rotation = rotation_from_axis_angle(unit(rng.normal(size=3)) * math.radians(rng.uniform(10.0, 60.0)))
    translation = unit(rng.normal(size=3)) * baseline
    points = unit(rng.normal(size=(num, 3))) * rng.uniform(2.0, 10.0, (num, 1))
    sigma = math.radians(noise_deg)
    ba = unit(unit(points) + rng.normal(0.0, sigma, (num, 3)))
    bb = unit(unit(points @ rotation.T + translation) + rng.normal(0.0, sigma, (num, 3)))
    outliers = rng.permutation(num)[:int(round(outlier_ratio * num))]
    bb[outliers] = unit(rng.normal(size=(len(outliers), 3)))
    inliers = np.ones(num, bool)
    inliers[outliers] = False
    return ba, bb, rotation, translation, inliers


def erp_camera(width: int, height: int) -> pycolmap.Camera:
    """A pycolmap ``EQUIRECTANGULAR`` camera (its pixel <-> ray map is :mod:`edm_sfm.sphere`'s)."""
    return pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.EQUIRECTANGULAR, 0, width, height)


def pycolmap_two_view(points_a: np.ndarray, points_b: np.ndarray, size_a: tuple[int, int], size_b: tuple[int, int],
                      max_error_deg: float, seed: int = 0) -> dict:
    """pycolmap's ``estimate_two_view_geometry`` on ERP pixels (pose computed, the same RANSAC confidence and
    trials as :func:`relative_pose`, its threshold in pixels of camera a). Returns rotation, translation (unit, or
    zero for PANORAMIC), inlier mask, status ("ok" for CALIBRATED and PLANAR, whose pose comes from the homography,
    "pure_rotation" for PANORAMIC, else "failed") and pycolmap's configuration."""
    options = pycolmap.TwoViewGeometryOptions()
    options.compute_relative_pose = True
    options.ransac.max_error = max_error_deg / 360.0 * size_a[0]
    options.ransac.confidence = 0.9999
    options.ransac.max_num_trials = 10000
    options.ransac.random_seed = seed
    matches = np.repeat(np.arange(len(points_a), dtype=np.uint32)[:, None], 2, axis=1)
    geometry = pycolmap.estimate_two_view_geometry(erp_camera(*size_a), np.asarray(points_a, np.float64),
                                                   erp_camera(*size_b), np.asarray(points_b, np.float64), matches,
                                                   options)
    config = pycolmap.TwoViewGeometryConfiguration(int(geometry.config))
    mask = np.zeros(len(points_a), bool)
    mask[np.asarray(geometry.inlier_matches, np.int64).reshape(-1, 2)[:, 0]] = True
    pose = geometry.cam2_from_cam1
    status = {"CALIBRATED": "ok", "PLANAR": "ok", "PANORAMIC": "pure_rotation"}.get(config.name, "failed")
    if pose is None or status == "failed":
        return {"rotation": np.eye(3), "translation": np.zeros(3), "inliers": mask, "status": "failed",
                "config": config.name}
    translation = unit(np.asarray(pose.translation, np.float64)) if status == "ok" else np.zeros(3)
    return {"rotation": np.asarray(pose.rotation.matrix()), "translation": translation, "inliers": mask,
            "status": status, "config": config.name}


def ours_two_view(bearings_a: np.ndarray, bearings_b: np.ndarray, max_error_deg: float, seed: int = 0) -> dict:
    """:func:`relative_pose` as a dict like :func:`pycolmap_two_view`'s."""
    pose = relative_pose(bearings_a, bearings_b, max_error_deg=max_error_deg, seed=seed)
    return {"rotation": pose.rotation, "translation": pose.translation, "inliers": pose.inliers,
            "status": pose.status, "config": pose.status}


def _timed(fn: Callable[[], dict]) -> dict:
    started = time.perf_counter()
    out = fn()
    out["seconds"] = time.perf_counter() - started
    return out


def _solve(solver: str, ba: np.ndarray, bb: np.ndarray, max_error_deg: float, seed: int) -> dict:
    if solver == "ours":
        return _timed(lambda: ours_two_view(ba, bb, max_error_deg, seed))
    size = (WIDTH, WIDTH // 2)
    return _timed(lambda: pycolmap_two_view(bearing_to_pixel(ba, *size), bearing_to_pixel(bb, *size), size, size,
                                            max_error_deg, seed))


def _translation_error(estimate: dict, translation_gt: np.ndarray) -> float:
    """Direction error (degrees) of a baseline motion; 90 when the solver gave no translation."""
    if np.linalg.norm(estimate["translation"]) == 0:
        return 90.0
    return direction_angle_deg(estimate["translation"], translation_gt)


def _median(values: Sequence[float]) -> float:
    values = [v for v in values if math.isfinite(v)]
    return float(statistics.median(values)) if values else float("nan")


def two_view_synthetic_rows(num: int = 3000, outlier_ratios: Sequence[float] = (0.0, 0.3, 0.6),
                            noises_deg: Sequence[float] = (0.05, 0.1), motions: Sequence[str] = tuple(MOTIONS),
                            seeds: Sequence[int] = (0, 1, 2, 3, 4), max_error_deg: float = 0.5) -> list[dict]:
    """One row per (motion, outlier ratio, noise, solver): medians over the seeds of the rotation error, the
    translation-direction error (baseline motions; 90 where a solver called it a pure rotation), inlier recall
    and precision against the true inliers, seconds; ``pure``: the seeds called a pure rotation."""
    _solve("ours", *synthetic_pair(200, 0.0, 0.05, 1.0, 99)[:2], max_error_deg, 0)  # warm-up (imports, caches)
    _solve("pycolmap", *synthetic_pair(200, 0.0, 0.05, 1.0, 99)[:2], max_error_deg, 0)
    rows = []
    for motion in motions:
        for ratio in outlier_ratios:
            for noise in noises_deg:
                runs: dict[str, list] = {s: [] for s in SOLVERS}
                for seed in seeds:
                    ba, bb, rotation, translation, truth = synthetic_pair(num, ratio, noise, MOTIONS[motion], seed)
                    for solver in SOLVERS:
                        est = _solve(solver, ba, bb, max_error_deg, seed)
                        hits = int(np.count_nonzero(est["inliers"] & truth))
                        runs[solver].append({
                            "rotation_error_deg": (rotation_angle_deg(est["rotation"], rotation)
                                                   if est["status"] != "failed" else float("nan")),
                            "translation_error_deg": (_translation_error(est, translation) if MOTIONS[motion] > 0
                                                      else float("nan")),
                            "pure": est["status"] == "pure_rotation", "failed": est["status"] == "failed",
                            "recall": hits / max(int(truth.sum()), 1),
                            "precision": hits / max(int(est["inliers"].sum()), 1), "seconds": est["seconds"]})
                for solver, found in runs.items():
                    rows.append({"motion": motion, "outlier_ratio": ratio, "noise_deg": noise, "solver": solver,
                                 "matches": num, "seeds": len(found),
                                 **{k: _median([f[k] for f in found]) for k in
                                    ("rotation_error_deg", "translation_error_deg", "recall", "precision",
                                     "seconds")},
                                 "max_rotation_error_deg": max((f["rotation_error_deg"] for f in found),
                                                               default=float("nan")),
                                 "pure": sum(f["pure"] for f in found), "failed": sum(f["failed"] for f in found)})
    return rows


def real_pairs(data: Path, per_set: int | None = None) -> list[tuple[str, Path, Path, int]]:
    """(set, image a, image b, rotation seed) of the shared real panoramas that exist under ``data``: ``outdoor``
    (sphorb_pairs, stella_vslam_pair; no ground truth) and ``rotation`` (each polyhaven_indoor panorama against a
    turned copy, seed > 0)."""
    outdoor = [("sphorb_pairs", "1_1.jpg", "1_2.jpg"), ("sphorb_pairs", "2_1.jpg", "2_2.jpg"),
               ("stella_vslam_pair", "equirectangular_image_001.jpg", "equirectangular_image_002.jpg")]
    pairs = [("outdoor", data / d / a, data / d / b, 0) for d, a, b in outdoor if (data / d / a).is_file()
             and (data / d / b).is_file()][:per_set]
    indoor = sorted((data / "polyhaven_indoor").glob("*.jpg"))[:per_set]
    return pairs + [("rotation", p, p, k + 1) for k, p in enumerate(indoor)]


def turned_copy(rgb: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(the panorama seen by the camera turned 20-120° about a random axis, with another exposure and gamma;
    that rotation R, ``X_b = R X_a``), as ``bench verify`` makes its rotation pairs."""
    from ..sphere import rotate_erp

    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    rotation = rotation_from_axis_angle(axis * rng.uniform(math.radians(20), math.radians(120)) / np.linalg.norm(axis))
    turned = rotate_erp(rgb, rotation).astype(np.float64)
    gain, gamma = rng.uniform(0.6, 1.4), rng.uniform(0.8, 1.25)
    return np.clip(255.0 * (np.clip(turned * gain, 0, 255) / 255.0) ** gamma, 0, 255).astype(np.uint8), rotation


def two_view_real_rows(data: Path, width: int = 1024, max_error_px: float = 2.0,
                       per_set: int | None = None) -> list[dict]:
    """One row per real pair (SIFT matches at ``width``, threshold ``max_error_px`` at that width): each solver's
    status, inliers and seconds, their agreement (rotation angle and translation-direction angle between the two
    estimates), and for the rotation set the rotation error of each."""
    from ..images import read_rgb
    from ..matching import load_matcher

    matcher = load_matcher("sift")
    max_error_deg = max_error_px * 360.0 / width
    rows = []
    for kind, path_a, path_b, seed in real_pairs(Path(data), per_set):
        rgb_a = read_rgb(path_a, width)
        rgb_b, rotation = turned_copy(rgb_a, seed) if seed else (read_rgb(path_b, width), None)
        m = matcher.match(rgb_a, rgb_b)
        size_a, size_b = (rgb_a.shape[1], rgb_a.shape[0]), (rgb_b.shape[1], rgb_b.shape[0])
        est = {"ours": _timed(lambda: ours_two_view(m.bearings_a, m.bearings_b, max_error_deg)),
               "pycolmap": _timed(lambda: pycolmap_two_view(m.points_a, m.points_b, size_a, size_b, max_error_deg))}
        row = {"set": kind, "pair": f"{path_a.stem}@{seed}" if seed else f"{path_a.stem}-{path_b.stem}",
               "matches": len(m),
               "rotation_between_deg": rotation_angle_deg(est["ours"]["rotation"], est["pycolmap"]["rotation"]),
               "translation_between_deg": direction_angle_deg(est["ours"]["translation"],
                                                              est["pycolmap"]["translation"]),
               "shared_inliers": int(np.count_nonzero(est["ours"]["inliers"] & est["pycolmap"]["inliers"]))}
        for solver, e in est.items():
            row |= {f"{solver}_status": e["config"], f"{solver}_inliers": int(e["inliers"].sum()),
                    f"{solver}_seconds": e["seconds"],
                    f"{solver}_rotation_error_deg": (rotation_angle_deg(e["rotation"], rotation)
                                                     if rotation is not None else float("nan"))}
        rows.append(row)
    return rows


# --- the runner and the tables -------------------------------------------------------------------


def run(parts: Sequence[str] = PARTS, quick: bool = False, data: Path | None = None,
        seeds: int | None = None, matches: int | None = None) -> dict[str, list[dict]]:
    """The rows of each part asked for (``quick``: small sizes, for tests and a first look)."""
    from . import library_parts

    unknown = set(parts) - set(PARTS)
    if unknown:
        raise ValueError(f"unknown part(s) {', '.join(sorted(unknown))} (choose from {', '.join(PARTS)})")
    seed_list = tuple(range(seeds if seeds else (1 if quick else 5)))
    doc: dict[str, list[dict]] = {}
    if "two-view" in parts:
        doc["two-view"] = two_view_synthetic_rows(
            matches or (300 if quick else 3000), (0.0, 0.3) if quick else (0.0, 0.3, 0.6),
            (0.05,) if quick else (0.05, 0.1), seeds=seed_list)
    if "two-view-real" in parts:  # no rows without the shared data
        doc["two-view-real"] = (two_view_real_rows(Path(data), per_set=1 if quick else None)
                                if data is not None and Path(data).is_dir() else [])
    if "ply" in parts:
        doc["ply"] = library_parts.ply_rows((10_000,) if quick else (100_000, 1_000_000))
    if "so3" in parts:
        doc["so3"] = library_parts.so3_rows(200 if quick else 5000)
    if "chordal" in parts:
        doc["chordal"] = library_parts.chordal_rows((30,) if quick else (30, 100, 200), (1.0,) if quick else (1.0, 3.0),
                                                    (0.0, 0.1), seed_list if not quick else (0,))
    return doc


def _cell(value: object) -> str:
    if isinstance(value, float):
        if not math.isfinite(value):
            return "-"
        return f"{value:.4g}" if abs(value) < 1e4 else f"{value:.3e}"
    return str(value)


def format_rows(rows: list[dict], columns: Sequence[str] | None = None) -> str:
    """A plain table of rows (the keys of the first row, or ``columns``)."""
    if not rows:
        return "(no rows)"
    columns = list(columns or rows[0])
    cells = [[_cell(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[k]) for row in cells)) for k, c in enumerate(columns)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)


_COLUMNS = {
    "two-view": ("motion", "outlier_ratio", "noise_deg", "solver", "rotation_error_deg", "max_rotation_error_deg",
                 "translation_error_deg", "pure", "failed", "recall", "precision", "seconds"),
    "two-view-real": ("set", "pair", "matches", "ours_status", "pycolmap_status", "ours_inliers", "pycolmap_inliers",
                      "shared_inliers", "rotation_between_deg", "translation_between_deg", "ours_rotation_error_deg",
                      "pycolmap_rotation_error_deg", "ours_seconds", "pycolmap_seconds"),
}


def format_tables(doc: dict[str, list[dict]]) -> str:
    """Every part's table under its name."""
    return "\n\n".join(f"[{part}]\n{format_rows(rows, _COLUMNS.get(part))}" for part, rows in doc.items())
