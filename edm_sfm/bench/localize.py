"""``edm-sfm bench localize``: leave-one-out localisation on scenes with true poses, and unrelated queries.

For each scene the whole tour is matched once (``reconstruct``); then for each query panorama a map is made
without it from a copy of that database (:func:`edm_sfm.colmap.database.keep_only` drops the query and its
pairs, so nothing about it leaks into the map, and the mapper runs again), the query is localised against it
(:func:`edm_sfm.sfm.localize.localize`), and its pose is compared with the truth after aligning the map to the
truth (robust least-squares Sim(3) of the map's camera centres). *Right* = within 10 cm and 2°. The 1-sigma
position uncertainty (a root-mean-square radius), scaled into metres by the alignment, should cover the true
error twice over for most queries: ``covered_2sigma`` is that fraction. Unrelated queries (other scenes, real rooms)
must not be localised.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np

from edm_sfm.colmap.mapping import registered_poses
from edm_sfm.geometry import rotation_angle_deg
from edm_sfm.geometry.poses import camera_center
from edm_sfm.geometry.similarity import align_sim3_robust, world_rotation_offset
from edm_sfm.images import scan_paths
from edm_sfm.sfm.localize import localize
from edm_sfm.sfm.pipeline import ReconstructOptions, reconstruct
from edm_sfm.sfm.resume import SETTINGS_FILE

RIGHT_M, RIGHT_DEG = 0.10, 2.0


def _map_without(images: Path, full: Path, query: str, out: Path, options: ReconstructOptions) -> None:
    """``out``: the model of ``images`` without ``query``, from a copy of ``full``'s matches (no re-matching)."""
    folder = out / "images"
    folder.mkdir(parents=True, exist_ok=True)
    for path in images.iterdir():
        if path.name != query and not (folder / path.name).exists():
            os.symlink(path.resolve(), folder / path.name)
    shutil.copy(full / "database.db", out / "database.db")
    shutil.copy(full / SETTINGS_FILE, out / SETTINGS_FILE)
    if (full / "features").is_dir() and not (out / "features").exists():
        os.symlink((full / "features").resolve(), out / "features")
    reconstruct(folder, out, options, progress=False)  # drops the query from the database copy


def _error(record: dict, model_dir: Path, truth: dict) -> dict:
    """Position (m) and rotation (deg) error of a localised query, and its 1-sigma position (metres) and rotation,
    in the truth's frame. Positions: the map aligned to the truth by the similarity that fits its camera centres
    best (least squares on the centres within :data:`RIGHT_M` of the truth after a RANSAC over triplets, so that
    a map panorama placed wrong does not bend it). Rotations: after the world rotation that fits the map's own
    camera rotations on those panoramas, as mapping is scored (:func:`edm_sfm.evaluation.rotation_errors_deg`):
    the centres of a tour at one height leave the tilt of the first fit loose (0.3-0.5 degrees on the empty-home
    tours' maps, whose panoramas' rotations agree with the truth's within 0.2 degrees of one common turn)."""
    import pycolmap

    poses = registered_poses(pycolmap.Reconstruction(str(model_dir)))
    names = sorted(set(poses) & set(truth))
    (scale, rotation, shift), inliers = align_sim3_robust(np.array([camera_center(*poses[n]) for n in names]),
                                                          np.array([camera_center(*truth[n]) for n in names]),
                                                          RIGHT_M)
    offset = world_rotation_offset([poses[n][0] for n in names], [truth[n][0] for n in names], inliers)
    R = _rotation(record["cam_from_world"]["quaternion_wxyz"])
    centre = scale * rotation @ np.asarray(record["centre"]) + shift
    R_true, t_true = truth[record["name"]]
    return {"position_m": float(np.linalg.norm(centre - camera_center(R_true, t_true))),
            "rotation_deg": float(rotation_angle_deg(R, R_true @ offset)),
            "sigma_position_m": float(scale * record["sigma_position"]),
            "sigma_rotation_deg": float(record["sigma_rotation_deg"]),
            "parts": {key: record[key] * (scale if key.startswith("sigma_position") else 1.0)
                      for key in record if key.startswith("sigma_") and key not in
                      ("sigma_position", "sigma_rotation_deg")}}


def _rotation(wxyz: list[float]) -> np.ndarray:
    import pycolmap

    w, x, y, z = wxyz
    return np.asarray(pycolmap.Rotation3d(np.array([x, y, z, w])).matrix())


def bench_scene(images: Path, truth: dict, work: Path, options: ReconstructOptions, every: int = 1,
                unrelated: list[Path] = ()) -> dict:
    """Leave-one-out localisation of every ``every``-th panorama of ``images``; ``unrelated`` queries against
    the first map."""
    full = work / "full"
    reconstruct(images, full, options, progress=False)
    names = sorted(p.name for p in images.iterdir() if p.name in truth)[::every]
    rows, wrong_accepts = [], []
    for name in names:
        out = work / "without" / name
        _map_without(images, full, name, out, options)
        start = time.perf_counter()
        (record,) = localize(out, [images / name], progress=False)
        row = {"query": name, "ok": record["ok"], "reason": record["reason"], "inliers": record["inliers"],
               "seconds": round(time.perf_counter() - start, 3)}
        if record["ok"]:
            row.update(_error(record, out / "sparse" / "0", truth))
        rows.append(row)
    if unrelated and names:
        first = work / "without" / names[0]
        wrong_accepts = [r["name"] for r in localize(first, list(unrelated), progress=False) if r["ok"]]
    return {"images": str(images), "queries": rows, "unrelated": len(scan_paths(list(unrelated))) if unrelated else 0,
            "unrelated_localised": wrong_accepts}


def summarize(scenes: list[dict]) -> dict:
    rows = [r for s in scenes for r in s["queries"]]
    ok = [r for r in rows if r["ok"]]
    right = [r for r in ok if r["position_m"] <= RIGHT_M and r["rotation_deg"] <= RIGHT_DEG]
    return {"queries": len(rows), "localised": len(ok), "right": len(right),
            "median_position_m": float(np.median([r["position_m"] for r in ok])) if ok else None,
            "median_rotation_deg": float(np.median([r["rotation_deg"] for r in ok])) if ok else None,
            "covered_2sigma": (sum(r["position_m"] <= 2 * r["sigma_position_m"] for r in ok) / len(ok)) if ok else None,
            "covered_2sigma_rotation": (sum(r["rotation_deg"] <= 2 * r["sigma_rotation_deg"] for r in ok) / len(ok))
            if ok else None,
            "median_seconds": float(np.median([r["seconds"] for r in rows])) if rows else None,
            "unrelated": sum(s["unrelated"] for s in scenes),
            "unrelated_localised": sum(len(s["unrelated_localised"]) for s in scenes)}
