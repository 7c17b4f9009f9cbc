"""``edm-sfm bench sift``: our SIFT pipeline and COLMAP's own SIFT side by side on the same ERP images.

Ours: features once per image (``FeatureStore``), exhaustive pairs, the project's spherical verification into a
COLMAP database (``match_into_database``, exactly as ``reconstruct``). COLMAP's: ``pycolmap.extract_features``
(EQUIRECTANGULAR camera) and ``pycolmap.match_exhaustive`` with its own geometric verification, into a second
database. Both at the same width (``--max-size``) and thread count, one after the other in one process.
Where the folder is a scene with true poses (``sparse/``, as ``edm-sfm data synth`` writes), a verified pair
is *correct* when its relative rotation is within 2° of the truth and, if both have a baseline, its
translation direction within 10°.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

from edm_sfm.bench.two_view import relative_gt
from edm_sfm.errors import InputError
from edm_sfm.geometry import direction_angle_deg, rotation_angle_deg
from edm_sfm.images import ImageInfo, read_rgb, scan_folder
from edm_sfm.matching import load_matcher
from edm_sfm.matching.pairs import exhaustive_pairs

CORRECT_ROTATION_DEG = 2.0
CORRECT_DIRECTION_DEG = 10.0
SIDES = ("ours", "colmap")


def scene_parts(folder: Path) -> tuple[Path, dict | None]:
    """(images folder, true poses or None): a scene folder (images/ + sparse/) or a plain folder of images."""
    if (folder / "images").is_dir():
        if (folder / "sparse").is_dir():
            from edm_sfm.data.pose_files import load_poses

            return folder / "images", load_poses(folder)
        return folder / "images", None
    return folder, None


def pair_is_correct(truth: dict, name_a: str, name_b: str, rotation: np.ndarray | None,
                    translation: np.ndarray | None) -> bool:
    """Whether an estimated ``cam_b_from_cam_a`` agrees with the true poses (see the module docstring)."""
    if rotation is None:
        return False
    ta = truth[name_a][1]
    r_true, t_true = relative_gt(truth[name_a], truth[name_b])
    if rotation_angle_deg(r_true, np.asarray(rotation)) > CORRECT_ROTATION_DEG:
        return False
    t = np.zeros(3) if translation is None else np.asarray(translation, np.float64)
    if np.linalg.norm(t) < 1e-9 or np.linalg.norm(t_true) < 1e-9 * max(1.0, np.linalg.norm(ta)):
        return True  # a pure rotation on either side: the rotation is all there is to compare
    return direction_angle_deg(t_true, t) <= CORRECT_DIRECTION_DEG


def database_statistics(database: Path, truth: dict | None, raw_matches: dict[tuple[str, str], int]) -> dict:
    """Features per image, raw and inlier matches per pair, verified (and correct) pairs of a database.

    ``raw_matches``: matches per pair before verification (COLMAP stores none for a pair under its 15)."""
    from edm_sfm.colmap import ErpDatabase

    with ErpDatabase(database) as db:
        names = {v: k for k, v in db.image_ids().items()}
        keypoints = [db.db.num_keypoints_for_image(i) for i in names]
        verified, inliers, correct = [], [], 0
        for id_a, id_b in exhaustive_pairs_of(sorted(names)):
            geometry = db.read_two_view_geometry(id_a, id_b)
            if geometry is None or not geometry.is_valid or len(geometry.inlier_matches) < 15:
                continue
            verified.append((names[id_a], names[id_b]))
            inliers.append(len(geometry.inlier_matches))
            if truth is not None:
                correct += pair_is_correct(truth, names[id_a], names[id_b], geometry.rotation, geometry.translation)
    return {"images": len(names), "keypoints_per_image": float(np.median(keypoints)) if keypoints else 0.0,
            "matches_per_pair": float(np.median(list(raw_matches.values()))) if raw_matches else 0.0,
            "verified": len(verified), "correct": correct if truth is not None else None,
            "inliers_per_verified_pair": float(np.median(inliers)) if inliers else 0.0}


def exhaustive_pairs_of(ids: list[int]) -> list[tuple[int, int]]:
    return [(ids[i], ids[j]) for i, j in exhaustive_pairs(len(ids))]


def run_ours(infos: list[ImageInfo], out: Path, max_size: int | None, matcher_options: dict,
             progress: bool = False) -> dict:
    """Our features (timed), then matching + spherical verification into ``out/database.db`` (timed)."""
    from edm_sfm.sfm.pipeline import FeatureStore, ReconstructOptions, _ImageCache, match_into_database

    # no camera-fixed mask on either side: COLMAP's pipeline has none, and the features below are unmasked
    options = ReconstructOptions(matcher="sift", max_size=max_size, matcher_options=matcher_options, auto_mask=False)
    matcher = load_matcher("sift", **matcher_options)
    start = time.perf_counter()
    store = FeatureStore(matcher, out / "features", _ImageCache(max_size, capacity=2), {})
    features = [len(store.get(info)) for info in infos]  # writes out/features/<key>/, as match_into_database reads
    features_s = time.perf_counter() - start
    start = time.perf_counter()
    counts = match_into_database(infos, out / "database.db", options, progress)
    matching_s = time.perf_counter() - start
    raw = {(infos[i].name, infos[j].name): len(store.match(infos[i], infos[j]))
           for i, j in exhaustive_pairs(len(infos))}  # not timed: the database keeps only verified inliers
    return {"features_per_image": float(np.median(features)), "features_s": features_s, "matching_s": matching_s,
            "raw": raw, "extracted_again": counts.get("features_extracted")}


def run_colmap(infos: list[ImageInfo], images: Path, out: Path, max_size: int | None, threads: int,
               max_features: int) -> dict:
    """COLMAP's SIFT extraction (timed) and exhaustive matching with its own verification (timed)."""
    import pycolmap

    database = out / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "EQUIRECTANGULAR"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads, extraction.use_gpu = threads, False
    extraction.max_image_size = max_size or -1
    extraction.sift.max_num_features = max_features
    start = time.perf_counter()
    pycolmap.extract_features(database, images, image_names=[info.name for info in infos],
                              camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    features_s = time.perf_counter() - start
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads, matching.use_gpu = threads, False
    verification = pycolmap.TwoViewGeometryOptions()
    verification.compute_relative_pose = True  # adds cam2_from_cam1 (to score it); the inliers are the same
    start = time.perf_counter()
    pycolmap.match_exhaustive(database, matching_options=matching, verification_options=verification,
                              device=pycolmap.Device.cpu)
    matching_s = time.perf_counter() - start
    db = pycolmap.Database.open(str(database))
    try:
        ids = {image.name: int(image.image_id) for image in db.read_all_images()}
        features = [db.num_keypoints_for_image(ids[info.name]) for info in infos]
        raw = {}
        for i, j in exhaustive_pairs(len(infos)):
            a, b = ids[infos[i].name], ids[infos[j].name]
            raw[(infos[i].name, infos[j].name)] = len(db.read_matches(a, b)) if db.exists_matches(a, b) else 0
    finally:
        db.close()
    return {"features_per_image": float(np.median(features)), "features_s": features_s, "matching_s": matching_s,
            "raw": raw}


def bench_sift(folder: Path, work: Path, max_size: int | None = None, threads: int = 1,
               matcher_options: dict | None = None, mapper: str | None = "gtsam", progress: bool = False) -> dict:
    """Both sides on one folder; one row per side (see :func:`format_table`)."""
    images, truth = scene_parts(folder)
    infos = scan_folder(images)
    if len(infos) < 2:
        raise InputError(f"{images}: needs at least 2 panoramas")
    matcher_options = dict(matcher_options or {})
    cv2.setNumThreads(threads)
    rows = {}
    for side in SIDES:
        out = work / side
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        if side == "ours":
            run = run_ours(infos, out, max_size, matcher_options, progress)
        else:
            run = run_colmap(infos, images, out, max_size, threads, matcher_options.get("max_features", 8192))
        row = {"features_per_image": run["features_per_image"],
               **database_statistics(out / "database.db", truth, run.pop("raw")),
               "features_s": round(run["features_s"], 2), "matching_s": round(run["matching_s"], 2)}
        row["total_s"] = round(row["features_s"] + row["matching_s"], 2)
        if mapper:
            row.update(_map(mapper, out, truth))
        rows[side] = row
    return {"folder": str(folder), "images": len(infos), "pairs": len(infos) * (len(infos) - 1) // 2,
            "width": max_size or infos[0].width, "threads": threads, "truth": truth is not None,
            "matcher_options": matcher_options, "mapper": mapper, "rows": rows,
            "time_ratio": rows["ours"]["total_s"] / max(rows["colmap"]["total_s"], 1e-9)}


def _map(mapper: str, out: Path, truth: dict | None) -> dict:
    from edm_sfm.bench.sfm import run_one, score

    try:
        rec, timings = run_one(mapper, out / "database.db", out)
    except Exception as error:  # a mapper that fails on one side must not hide the other side's numbers
        return {"registered": 0, "mapper_error": f"{type(error).__name__}: {error}"}
    result = {"registered": 0 if rec is None else sum(1 for im in rec.images.values() if im.has_pose),
              "mapping_s": timings["total"]}
    if truth is not None:
        result["accurate"] = score(rec, truth)["accurate"]
    return result


def format_table(result: dict) -> str:
    """One line per side."""
    rows = result["rows"]
    columns = [("features/img", "features_per_image", "{:.0f}"), ("matches/pair", "matches_per_pair", "{:.0f}"),
               ("inliers/ver", "inliers_per_verified_pair", "{:.0f}"), ("verified", "verified", "{}"),
               ("correct", "correct", "{}"), ("feat s", "features_s", "{:.1f}"), ("match s", "matching_s", "{:.1f}"),
               ("total s", "total_s", "{:.1f}"), ("registered", "registered", "{}"), ("accurate", "accurate", "{}")]
    columns = [c for c in columns if any(rows[s].get(c[1]) is not None for s in rows)]
    lines = [f"{result['folder']}: {result['images']} images, {result['pairs']} pairs, width {result['width']}, "
             f"{result['threads']} thread(s)",
             f"{'':<8}" + "".join(f"{name:>13}" for name, _, _ in columns)]
    for side, row in rows.items():
        cells = ["—" if row.get(key) is None else fmt.format(row[key]) for _, key, fmt in columns]
        lines.append(f"{side:<8}" + "".join(f"{c:>13}" for c in cells))
    lines.append(f"time ours / colmap: {result['time_ratio']:.2f}  (matches/pair: median before verification; "
                 "COLMAP keeps none for a pair under 15)")
    return "\n".join(lines)


def make_rotated_copies(source: Path, out: Path, width: int = 1024, seed: int = 0) -> Path:
    """A scene of exact ground truth from real panoramas: every image of ``source`` at ``width`` and a copy turned by
    a random 3-D rotation with changed exposure (gain and gamma), written as ``out/images``, ``out/sparse`` (the
    originals 100 m apart, each copy at its original's centre) and ``out/pairs.txt``."""
    from edm_sfm.data.pose_files import write_gt_model
    from edm_sfm.sphere import look_rotation, rotate_erp
    from edm_sfm.viz import write_rgb

    infos = scan_folder(source)
    rng = np.random.default_rng(seed)
    (out / "images").mkdir(parents=True, exist_ok=True)
    names, poses, pairs = [], [], []
    for k, info in enumerate(infos):
        rgb = read_rgb(info.path, width)
        rotation = look_rotation(rng.uniform(-math.pi, math.pi), rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4)).T
        copy = rotate_erp(rgb, rotation).astype(np.float64) / 255.0
        copy = np.clip(rng.uniform(0.6, 1.4) * copy ** rng.uniform(0.7, 1.4), 0.0, 1.0)
        stem = Path(info.name).stem
        write_rgb(out / "images" / f"{stem}.png", rgb)
        write_rgb(out / "images" / f"{stem}_turned.png", (copy * 255.0 + 0.5).astype(np.uint8))
        centre = np.array([100.0 * k, 0.0, 0.0])
        for name, r in ((f"{stem}.png", np.eye(3)), (f"{stem}_turned.png", rotation)):
            names.append(name)
            poses.append((r, -r @ centre))
        pairs.append(f"{stem}.png {stem}_turned.png 1.0000\n")
    height, width = rgb.shape[:2]  # read_rgb never upscales: the images' own size
    write_gt_model(out / "sparse", names, poses, width, height)
    (out / "pairs.txt").write_text("".join(pairs))
    return out
