"""Two-view benchmark on the paper's protocol: relative pose from the matched bearings by the
project's two-view solver (:func:`edm_sfm.geometry.relative_pose`),
error = max(rotation angle, translation-direction angle folded to [0, 90]), failures 90°, AUC@5/10/20.

``edm-sfm bench two-view DATASET [--matcher sift edm ...] [--weights W] [--official model.pt] [--json]``.
A DATASET is one scene folder or a root of scene folders (the data engine's layout). A scene holds ``images/``, its
true cam_from_world poses (``poses.json`` as ``make_sample`` writes, or a ``sparse/`` COLMAP model), optionally
``depth/*.npy`` and ``pairs.txt`` (see :func:`load_pairs`).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import InputError
from ..geometry import direction_angle_deg, relative_pose, rotation_angle_deg

THRESHOLDS = (5.0, 10.0, 20.0)
FAILURE_DEG = 90.0


def pose_auc(errors: Sequence[float], thresholds: Sequence[float] = THRESHOLDS) -> list[float]:
    """Area under the recall-vs-error curve up to each threshold, in percent (SuperGlue's pose AUC)."""
    errors = np.sort(np.nan_to_num(np.asarray(errors, dtype=np.float64), nan=FAILURE_DEG))
    if not len(errors):
        return [0.0 for _ in thresholds]
    recall = (np.arange(len(errors)) + 1) / len(errors)
    errors, recall = np.r_[0.0, errors], np.r_[0.0, recall]
    aucs = []
    for t in thresholds:
        last = np.searchsorted(errors, t)
        e = np.r_[errors[:last], t]
        r = np.r_[recall[:last], recall[last - 1]]
        aucs.append(float(np.trapezoid(r, x=e) / t * 100.0))
    return aucs


def pose_error_deg(rotation: np.ndarray, translation: np.ndarray, rotation_gt: np.ndarray,
                   translation_gt: np.ndarray) -> float:
    """max(rotation angle, translation-direction angle folded to [0, 90]); 90 when t is zero or undefined.

    A pair with no baseline (``translation_gt`` zero: a turned copy of a panorama) has no translation
    direction to get right: its error is the rotation angle alone."""
    err_r = rotation_angle_deg(rotation, rotation_gt)
    if np.linalg.norm(translation_gt) < 1e-9:
        return float(min(err_r, FAILURE_DEG))
    err_t = direction_angle_deg(translation, translation_gt)
    if not math.isfinite(err_t):
        return FAILURE_DEG
    return float(min(max(err_r, min(err_t, 180.0 - err_t)), FAILURE_DEG))


def relative_gt(pose_a: tuple[np.ndarray, np.ndarray],
                pose_b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """cam_b_from_cam_a (R, t) of two cam_from_world poses."""
    (ra, ta), (rb, tb) = pose_a, pose_b
    rotation = rb @ ra.T
    return rotation, tb - rotation @ ta


def pair_overlap(depth_a: np.ndarray, depth_b: np.ndarray, pose_a, pose_b) -> float:
    """GT overlap of a pair (the data package's depth-consistency rule, the weaker direction)."""
    from ..data.correspondence import overlap

    return overlap(depth_a, depth_b, pose_a, pose_b)


def _poses(scene: Path) -> dict:
    from ..data.pose_files import load_poses

    return load_poses(scene)


def _scenes(dataset: Path) -> list[Path]:
    if (dataset / "poses.json").exists() or (dataset / "pairs.txt").exists():
        return [dataset]
    scenes = (sorted(p for p in dataset.iterdir() if p.is_dir() and (p / "pairs.txt").exists())
              if dataset.is_dir() else [])
    if not scenes:
        raise InputError(f"{dataset}: not a dataset (images/ with poses.json or pairs.txt, or scene folders)")
    return scenes


def load_pairs(dataset: str | Path, window: int = 2, min_overlap: float = 0.3) -> list[tuple[Path, str, str]]:
    """The benchmark's pairs ``(scene folder, name_a, name_b)`` of a DATASET (one scene or a root of scenes).

    A scene's ``pairs.txt`` (``name_a name_b [overlap]`` a line) gives its pairs, filtered by the overlap
    column; otherwise every pair at most ``window`` apart in name order, filtered by the GT overlap from
    ``depth/`` when present.
    """
    pairs = []
    for scene in _scenes(Path(dataset)):
        listed = scene / "pairs.txt"
        if listed.exists():
            for line in listed.read_text().splitlines():
                fields = line.split()
                if len(fields) >= 2 and not line.startswith("#"):
                    if len(fields) < 3 or float(fields[2]) >= min_overlap:
                        pairs.append((scene, fields[0], fields[1]))
            continue
        names = sorted(p.name for p in (scene / "images").iterdir() if not p.name.startswith("."))
        candidates = [(a, b) for i, a in enumerate(names) for b in names[i + 1:i + 1 + window]]
        depth = scene / "depth"
        poses = _poses(scene) if depth.is_dir() and min_overlap > 0 else None
        for a, b in candidates:
            da, db = depth / (Path(a).stem + ".npy"), depth / (Path(b).stem + ".npy")
            if poses is not None and da.exists() and db.exists():
                if pair_overlap(np.load(da), np.load(db), poses[a], poses[b]) < min_overlap:
                    continue
            pairs.append((scene, a, b))
    return pairs


def _features_once(matcher: object):
    """A ``match(path_a, rgb_a, path_b, rgb_b)`` that extracts a FeatureMatcher's features once per image
    (their seconds are charged to the first pair that needs them); other matchers match each pair."""
    from ..matching.base import FeatureMatcher

    if not isinstance(matcher, FeatureMatcher):
        return lambda path_a, rgb_a, path_b, rgb_b: matcher.match(rgb_a, rgb_b)
    cache: dict[Path, object] = {}

    def match(path_a: Path, rgb_a: np.ndarray, path_b: Path, rgb_b: np.ndarray):
        for path, rgb in ((path_a, rgb_a), (path_b, rgb_b)):
            if path not in cache:
                cache[path] = matcher.features(rgb)
        return matcher.match_features(cache[path_a], cache[path_b])

    return match


def _solve(solver: str, matches, max_error_deg: float, gravity: tuple) -> object:
    """The relative pose of one pair's matches by ``solver``: "upright" where both panoramas have a gravity
    (:func:`~edm_sfm.geometry.upright.upright_relative_pose`), else the 5-point solver; or as ``relative_pose``."""
    if solver == "upright":
        if gravity[0] is not None and gravity[1] is not None:
            from ..geometry.upright import upright_relative_pose

            return upright_relative_pose(matches.bearings_a, matches.bearings_b, gravity[0].down, gravity[1].down,
                                         max_error_deg)
        solver = "five-point"
    return relative_pose(matches.bearings_a, matches.bearings_b, max_error_deg=max_error_deg, solver=solver)


def run_two_view(dataset: str | Path, matchers: dict[str, object], window: int = 2, min_overlap: float = 0.3,
                 max_pairs: int | None = None, max_error_deg: float = 0.5, progress: bool = False,
                 mask_nadir_deg: float = 0.0, solver: str | Sequence[str] = "five-point") -> dict:
    """AUC@5/10/20, median error and seconds per pair of every matcher (name -> object with ``match``).

    ``mask_nadir_deg`` drops the matches within that angle of the nadir in either panorama (a tripod).
    ``solver``: one or several of :data:`~edm_sfm.geometry.SOLVERS` and "upright" (each panorama's gravity from
    its vertical lines, :mod:`edm_sfm.geometry.gravity`, and the 3-DoF upright solver; the 5-point one for a pair
    where a gravity is not found, counted in ``five_point_fallbacks``); each pair is matched once for all of them,
    and with several the results are named ``MATCHER/SOLVER``."""
    from tqdm import tqdm

    from ..images import read_rgb

    dataset = Path(dataset)
    pairs = load_pairs(dataset, window, min_overlap)
    pairs = pairs[:max_pairs] if max_pairs else pairs
    if not pairs:
        raise InputError(f"{dataset}: no pairs to benchmark")
    poses = {scene: _poses(scene) for scene in {p[0] for p in pairs}}
    images: dict[Path, np.ndarray] = {}
    results = {"dataset": str(dataset), "pairs": len(pairs), "matchers": {}}
    min_y = math.cos(math.radians(mask_nadir_deg)) if mask_nadir_deg > 0 else 2.0  # bearing y points down
    solvers = [solver] if isinstance(solver, str) else list(solver)
    gravities: dict[Path, object] = {}
    if "upright" in solvers:
        from ..geometry.gravity import estimate_gravity
    for name, matcher in matchers.items():
        errors = {s: [] for s in solvers}
        seconds = {s: [] for s in solvers}
        counts, fallbacks = [], 0
        match = _features_once(matcher)
        for scene, a, b in tqdm(pairs, desc=f"two-view ({name})", disable=not progress, unit="pair"):
            path_a, path_b = scene / "images" / a, scene / "images" / b
            for path in (path_a, path_b):
                if path not in images:
                    images[path] = read_rgb(path)
                if "upright" in solvers and path not in gravities:
                    gravities[path] = estimate_gravity(images[path])
            started = time.perf_counter()
            matches = match(path_a, images[path_a], path_b, images[path_b])
            matches = matches.select((matches.bearings_a[:, 1] < min_y) & (matches.bearings_b[:, 1] < min_y))
            matched_s = time.perf_counter() - started
            counts.append(len(matches))
            rotation_gt, translation_gt = relative_gt(poses[scene][a], poses[scene][b])
            gravity = (gravities.get(path_a), gravities.get(path_b))
            fallbacks += "upright" in solvers and (gravity[0] is None or gravity[1] is None)
            for s in solvers:
                started = time.perf_counter()
                estimate = _solve(s, matches, max_error_deg, gravity)
                seconds[s].append(matched_s + time.perf_counter() - started)
                errors[s].append(FAILURE_DEG if estimate.status == "failed" else
                                 pose_error_deg(estimate.rotation, estimate.translation, rotation_gt, translation_gt))
        for s in solvers:
            aucs = pose_auc(errors[s])
            row = {**{f"auc@{int(t)}": auc for t, auc in zip(THRESHOLDS, aucs)},
                   "median_error_deg": float(np.median(errors[s])), "seconds_per_pair": float(np.mean(seconds[s])),
                   "mean_matches": float(np.mean(counts)), "errors_deg": [float(e) for e in errors[s]]}
            if s == "upright":
                row["five_point_fallbacks"] = int(fallbacks)
            results["matchers"][name if len(solvers) == 1 else f"{name}/{s}"] = row
    return results


def format_table(results: dict) -> str:
    width = max([14] + [len(name) + 2 for name in results["matchers"]])
    lines = [f"{results['dataset']}: {results['pairs']} pairs",
             f"{'matcher':<{width}}{'AUC@5':>8}{'AUC@10':>8}{'AUC@20':>8}{'median°':>9}{'matches':>9}{'s/pair':>8}"]
    for name, r in results["matchers"].items():
        lines.append(f"{name:<{width}}{r['auc@5']:>8.2f}{r['auc@10']:>8.2f}{r['auc@20']:>8.2f}"
                     f"{r['median_error_deg']:>9.2f}{r['mean_matches']:>9.0f}{r['seconds_per_pair']:>8.2f}")
    return "\n".join(lines)


def parse_key_values(text: str, where: str) -> dict:
    """``"a=1,b=0.5,c=true,d=erp"`` -> {"a": 1, "b": 0.5, "c": True, "d": "erp"}; InputError naming ``where``."""
    options: dict = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"{where}: option {item!r} must be written KEY=VALUE")
        if value.lower() in ("true", "false"):
            options[key] = value.lower() == "true"
            continue
        for kind in (int, float):
            try:
                options[key] = kind(value)
                break
            except ValueError:
                continue
        else:
            options[key] = value
    return options


def parse_matcher_spec(spec: str) -> tuple[str, dict]:
    """``"aliked:projection=erp,max_keypoints=2048"`` -> ("aliked", {"projection": "erp", "max_keypoints": 2048})."""
    name, _, rest = spec.partition(":")
    return name, parse_key_values(rest, f"--matcher {spec}")


def build_matchers(names: Sequence[str], weights: str | None, official: str | None, device: str) -> dict:
    """Matchers by spec (``NAME`` or ``NAME:KEY=VALUE,...``, see :func:`parse_matcher_spec`)."""
    matchers = {}
    for spec in names:
        name, options = parse_matcher_spec(spec)
        try:
            matchers[spec] = _build_one(name, options, weights, device)
        except TypeError as error:  # an option the matcher does not take
            raise InputError(f"--matcher {spec}: {error}") from None
    if official:
        from ..matching.edm.official import OfficialEdmMatcher

        matchers["edm-official"] = OfficialEdmMatcher(official, device=device)
    return matchers


def _build_one(name: str, options: dict, weights: str | None, device: str):
    from ..matching import load_matcher

    if name in ("edm", "edm-raw"):  # edm-raw: without the photometric refinement of the matches
        from ..matching.edm import load_edm_matcher

        return load_edm_matcher(weights,
                                **{"device": device, **({"refine": 0} if name == "edm-raw" else {}), **options})
    if {"aliked", "disk"} & set(name.split("+")):  # a learned detector, alone or in a union
        return load_matcher(name, **{"device": device, **options})
    return load_matcher(name, **options)
