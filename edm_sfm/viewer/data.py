"""A ``reconstruct`` output folder gathered into JSON-able data for the viewer and the report.

Poses are COLMAP's ``cam_from_world`` (``x_cam = R x_world + t``), camera x right, y down, z forward; a
panorama's pixel of a world point is :func:`edm_sfm.sphere.bearing_to_pixel` of ``R x + t``
(:func:`erp_pixel_of`). The point cloud is subsampled to at most ``max_points`` (default
``edm_sfm.viewer.DEFAULT_MAX_POINTS``, uniformly at random with a fixed seed) and stored as base64 float32 /
uint8 arrays.
"""

from __future__ import annotations

import base64
import json
import re
import sqlite3
from contextlib import closing
from pathlib import Path

import cv2
import numpy as np

from .. import sphere
from ..errors import InputError
from ..fileio import safe_name, write_bytes
from . import DEFAULT_MAX_POINTS, POINT_SOURCES

PANO_SIZE = (1024, 512)  # the panoramas' thumbnails in the viewer (width, height)
OUTCOMES = ("ok", "pure_rotation", "failed")  # a pair's outcome, by its two-view geometry's config


def read_report(out: str | Path) -> dict:
    """``OUT/report.json``; InputError when ``out`` is not a ``reconstruct`` output folder."""
    out = Path(out)
    if not out.is_dir():
        raise InputError(f"{out}: no such folder")
    path = out / "report.json"
    if not path.is_file():
        raise InputError(f"{out}: not a reconstruction (no report.json; run `edm-sfm reconstruct IMAGES {out}`)")
    try:
        report = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as error:
        raise InputError(f"{path}: not JSON ({error})") from None
    if not isinstance(report, dict):
        raise InputError(f"{path}: not a reconstruct report")
    return report


def load_model(out: str | Path, report: dict | None = None):
    """``OUT/sparse/0`` as a ``pycolmap.Reconstruction``; InputError when the run built no model."""
    import pycolmap

    out = Path(out)
    report = read_report(out) if report is None else report
    model = out / "sparse" / "0"
    if not (model / "images.bin").is_file() and not (model / "images.txt").is_file():
        reason = report.get("no_model_reason", "no sparse/0")
        raise InputError(f"{out}: the reconstruction has no model ({reason})")
    return pycolmap.Reconstruction(str(model))


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The vertices of a binary little-endian PLY: xyz float32 (N, 3) and rgb uint8 (N, 3) (grey without
    colours). Reads any vertex properties (this package's float32 files and open3d's doubles with normals)."""
    path = Path(path)
    types = {"char": "i1", "uchar": "u1", "int8": "i1", "uint8": "u1", "short": "<i2", "ushort": "<u2",
             "int16": "<i2", "uint16": "<u2", "int": "<i4", "uint": "<u4", "int32": "<i4", "uint32": "<u4",
             "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}
    with open(path, "rb") as f:
        header = b""
        while not header.endswith(b"end_header\n"):
            line = f.readline()
            if not line:
                raise InputError(f"{path}: not a PLY file")
            header += line
    text = header.decode("ascii", "replace")
    if "format binary_little_endian" not in text:
        raise InputError(f"{path}: only binary little-endian PLY files are read")
    count, fields, element = 0, [], None
    for line in text.splitlines():
        words = line.split()
        if words[:1] == ["element"]:
            element = words[1]
            if element == "vertex":
                count = int(words[2])
        elif words[:1] == ["property"] and element == "vertex":
            if words[1] == "list" or words[1] not in types:
                raise InputError(f"{path}: unsupported vertex property {' '.join(words[1:])}")
            fields.append((words[2], types[words[1]]))
    vertex = np.memmap(path, dtype=np.dtype(fields), mode="r", offset=len(header), shape=(count,)) if count else \
        np.zeros(0, np.dtype(fields or [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]))
    xyz = np.stack([vertex[c] for c in "xyz"], axis=1).astype(np.float32)
    names = vertex.dtype.names or ()
    if all(c in names for c in ("red", "green", "blue")):
        rgb = np.stack([vertex[c] for c in ("red", "green", "blue")], axis=1).astype(np.uint8)
    else:
        rgb = np.full((count, 3), 160, np.uint8)
    return xyz, rgb


def subsample(count: int, budget: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of at most ``budget`` of ``count`` items, uniformly at random (reproducible by ``seed``)."""
    if count <= budget:
        return np.arange(count)
    return np.sort(np.random.default_rng(seed).choice(count, size=budget, replace=False))


def erp_pixel_of(cam_from_world: tuple[np.ndarray, np.ndarray], points: np.ndarray, width: int,
                 height: int) -> np.ndarray:
    """ERP pixels (..., 2) where a panorama of pose ``(R, t)`` sees world ``points`` (..., 3)."""
    rotation, translation = cam_from_world
    return sphere.bearing_to_pixel(np.asarray(points, np.float64) @ np.asarray(rotation).T + translation,
                                   width, height)


def observation_errors(reconstruction) -> dict[str, np.ndarray]:
    """Each registered image's reprojection errors in pixels, one per observation of a 3D point (the ERP
    distance, the u difference taken across the seam)."""
    errors: dict[str, np.ndarray] = {}
    for image in reconstruction.images.values():
        if not image.has_pose:
            continue
        camera = reconstruction.cameras[image.camera_id]
        observed = [(p.xy, p.point3D_id) for p in image.points2D if p.has_point3D()]
        if not observed:
            errors[image.name] = np.zeros(0)
            continue
        xy = np.array([o[0] for o in observed], np.float64)
        xyz = np.array([reconstruction.points3D[o[1]].xyz for o in observed], np.float64)
        pose = image.cam_from_world()
        uv = erp_pixel_of((np.array(pose.rotation.matrix()), np.array(pose.translation)), xyz,
                          camera.width, camera.height)
        delta = uv - xy
        delta[:, 0] = (delta[:, 0] + camera.width / 2) % camera.width - camera.width / 2
        errors[image.name] = np.hypot(delta[:, 0], delta[:, 1])
    return errors


def pair_table(out: str | Path) -> tuple[list[str], list[dict]]:
    """(every image name of ``OUT/database.db``, in id order; its tried pairs: ``a``, ``b`` (names), ``matches``,
    ``inliers``, ``outcome`` (one of :data:`OUTCOMES`)). Empty when there is no database. Read through SQLite
    read-only (COLMAP's schema), so that looking never writes into, nor waits for, a database in use."""
    path = Path(out) / "database.db"
    if not path.is_file():
        return [], []
    import pycolmap

    config = pycolmap.TwoViewGeometryConfiguration
    outcome = {int(config.CALIBRATED): "ok", int(config.PANORAMIC): "pure_rotation"}
    try:
        with closing(sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)) as db:
            names = dict(db.execute("SELECT image_id, name FROM images ORDER BY image_id").fetchall())
            matches = dict(db.execute("SELECT pair_id, rows FROM matches").fetchall())
            geometries = {p: (rows, c) for p, rows, c in db.execute("SELECT pair_id, rows, config FROM "
                                                                     "two_view_geometries")}
    except sqlite3.Error as error:
        raise InputError(f"{path}: not a readable COLMAP database ({error})") from None
    rows = []
    for pair_id in sorted(set(matches) | set(geometries)):
        a, b = (int(i) for i in pycolmap.pair_id_to_image_pair(pair_id))
        if a not in names or b not in names:
            continue
        inliers, config_id = geometries.get(pair_id, (0, None))
        status = outcome.get(config_id, "failed")
        rows.append({"a": names[a], "b": names[b], "matches": int(matches.get(pair_id, 0)),
                     "inliers": int(inliers) if status != "failed" else 0, "outcome": status})
    return [names[i] for i in sorted(names)], rows


def quaternion_matrix(wxyz: list[float]) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z) (scipy's, which takes x, y, z, w)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = np.asarray(wxyz, np.float64)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def localized_queries(out: str | Path) -> list[dict]:
    """``OUT/localize/results.json``: per query ``name``, ``ok``, ``reason``, and where localised ``centre``,
    ``rotation`` (cam_from_world, row-major 9), ``sigma_position``, ``sigma_rotation_deg``, ``inliers``."""
    path = Path(out) / "localize" / "results.json"
    if not path.is_file():
        return []
    try:
        results = json.loads(path.read_text())
    except ValueError:
        return []
    queries = []
    for r in results if isinstance(results, list) else []:
        entry = {"name": str(r.get("name")), "ok": bool(r.get("ok")), "reason": str(r.get("reason", ""))}
        if entry["ok"] and r.get("centre") and r.get("cam_from_world"):
            rotation = quaternion_matrix(r["cam_from_world"]["quaternion_wxyz"])
            entry.update(centre=[float(v) for v in r["centre"]], rotation=_rounded(rotation.ravel(), 6),
                         sigma_position=float(r.get("sigma_position") or 0.0),
                         sigma_rotation_deg=float(r.get("sigma_rotation_deg") or 0.0),
                         inliers=int(r.get("inliers") or 0))
        queries.append(entry)
    return queries


def _rounded(values, digits: int) -> list[float]:
    return [round(float(v), digits) for v in values]


def _b64(array: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


def cameras(reconstruction) -> list[dict]:
    """Registered images sorted by name: ``name``, ``centre``, ``rotation`` (cam_from_world, row-major 9),
    ``translation``, ``size``, ``error_px`` (mean reprojection error), ``observations``."""
    errors = observation_errors(reconstruction)
    records = []
    for image in sorted((i for i in reconstruction.images.values() if i.has_pose), key=lambda i: i.name):
        pose = image.cam_from_world()
        camera = reconstruction.cameras[image.camera_id]
        e = errors[image.name]
        records.append({"name": image.name, "centre": _rounded(image.projection_center(), 6),
                        "rotation": _rounded(np.array(pose.rotation.matrix()).ravel(), 7),
                        "translation": _rounded(pose.translation, 6), "size": [camera.width, camera.height],
                        "error_px": round(float(e.mean()), 4) if len(e) else None, "observations": int(len(e))})
    return records


def point_cloud(out: Path, reconstruction, source: str, max_points: int, seed: int) -> dict:
    """The cloud to show: ``source`` "sparse" (the model's points3D), "dense" (``dense/points.ply``) or "auto"
    (dense when there is one); subsampled to ``max_points``."""
    if source not in POINT_SOURCES:
        raise InputError(f"--points {source}: choose from {', '.join(POINT_SOURCES)}")
    if max_points < 1:
        raise InputError(f"--max-points {max_points}: must be at least 1")
    dense = out / "dense" / "points.ply"
    if source == "dense" and not dense.is_file():
        raise InputError(f"{out}: no dense cloud (dense/points.ply; run `edm-sfm dense {out}`)")
    if source == "auto":
        source = "dense" if dense.is_file() else "sparse"
    if source == "dense":
        xyz, rgb = read_ply(dense)
    else:
        points = list(reconstruction.points3D.values())
        xyz = np.array([p.xyz for p in points], np.float32).reshape(-1, 3)
        rgb = np.array([p.color for p in points], np.uint8).reshape(-1, 3)
    keep = subsample(len(xyz), max_points, seed)
    return {"source": source, "total": int(len(xyz)), "shown": int(len(keep)), "budget": int(max_points),
            "seed": seed, "xyz": _b64(xyz[keep].astype("<f4")), "rgb": _b64(rgb[keep].astype(np.uint8))}


def loaded_text(data: dict) -> str:
    """What the page sets ``document.body.dataset.loaded`` to, e.g. "3886 points, 10 cameras"."""
    text = f"{data['points']['shown']} points, {len(data['cameras'])} cameras"
    located = sum(q["ok"] for q in data["queries"])
    return text + (f", {located} localised" if located else "")


def gather(out: str | Path, points: str = "auto", max_points: int = DEFAULT_MAX_POINTS, seed: int = 0) -> dict:
    """Everything the viewer shows: ``points`` (:func:`point_cloud`), ``cameras`` (:func:`cameras`), ``pairs``
    (verified pairs between registered cameras: [index a, index b, inliers, outcome]), ``queries``
    (:func:`localized_queries`), ``up`` (the mean of the cameras' up directions, -y), ``loaded``."""
    out = Path(out)
    report = read_report(out)
    reconstruction = load_model(out, report)
    records = cameras(reconstruction)
    index = {c["name"]: k for k, c in enumerate(records)}
    _, rows = pair_table(out)
    pairs = [[index[r["a"]], index[r["b"]], r["inliers"], r["outcome"]] for r in rows
             if r["outcome"] != "failed" and r["a"] in index and r["b"] in index]
    up = -np.array([np.reshape(c["rotation"], (3, 3))[1] for c in records]).mean(axis=0) if records else [0, -1, 0]
    data = {"name": out.resolve().name, "points": point_cloud(out, reconstruction, points, max_points, seed),
            "cameras": records, "pairs": pairs, "queries": localized_queries(out),
            "up": _rounded(sphere.unit(np.asarray(up, np.float64)), 6), "images_dir": report.get("images_dir")}
    data["loaded"] = loaded_text(data)
    return data


def pano_file(name: str) -> str:
    """The file (relative to ``OUT/viewer/``) of a panorama's thumbnail script."""
    return f"panos/{safe_name(name)}.js"


def write_panoramas(data: dict, images_dir: str | Path | None, viewer: Path, size: tuple[int, int] = PANO_SIZE,
                    quality: int = 85) -> int:
    """Each camera's panorama as a JPEG thumbnail (``size``) inside a script ``panos/NAME.js`` that calls
    ``EDM_PANO(name, data URL)``: a script and a data URL load from file:// too, and WebGL may read them (an
    image file from file:// would be cross-origin). Sets each camera's ``pano`` (None where the image is
    missing); keeps a thumbnail newer than its image. Returns how many were written."""
    written = 0
    for camera in data["cameras"]:
        camera["pano"] = None
        source = Path(images_dir) / camera["name"] if images_dir else None
        if source is None or not source.is_file():
            continue
        target = viewer / pano_file(camera["name"])
        camera["pano"] = pano_file(camera["name"])
        if target.is_file() and target.stat().st_mtime >= source.stat().st_mtime:
            continue
        bgr = cv2.imread(str(source), cv2.IMREAD_COLOR)
        if bgr is None:
            camera["pano"] = None
            continue
        bgr = cv2.resize(bgr, size, interpolation=cv2.INTER_AREA)
        ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
        url = "data:image/jpeg;base64," + base64.b64encode(jpeg.tobytes()).decode("ascii")
        write_bytes(target, f"EDM_PANO({json.dumps(camera['name'])}, {json.dumps(url)});\n".encode())
        written += 1
    return written


def js_assignment(name: str, value: object) -> str:
    """``window.NAME = <JSON>;``, safe inside a script file (no ``</script>``)."""
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise ValueError(name)
    text = json.dumps(value, separators=(",", ":")).replace("</", "<\\/")
    return f"window.{name} = {text};\n"
