"""``edm-sfm bench export OUT [--format F] [--views V] [--points P] [--dest D]``: export the reconstruction in OUT
(into a temporary folder unless ``--dest``) and check the export: that pycolmap reads the model, every camera is
PINHOLE and every image file is there at its camera's size; how far each exported point reprojects from its
exported observation (pixels, by pycolmap's own projection); how the colour at a point's projection in a view
differs from the colour at its projection in the panorama (median absolute difference, of 255); how far
transforms.json's poses are from the COLMAP export's after the axis change, nerfstudio's rays from the COLMAP
cameras' (or, for ``--views erp``, from the panoramas' bearings), and the rig's poses turned back from the
panoramas'; the seconds and megabytes (10^6 bytes) of the export.

The checks are the tests' too (``tests/test_export.py``). The colour checks sample at most 20000 observations
(seed 0) and read the nearest pixel in both images; ``colour_point_vs_view`` compares the point's own colour with
the view's at its observation (``_over_20``: the share more than 20/255 apart, which observations of hidden
points raise). nerfstudio's rays are computed here as its
``cameras.py`` does: pinhole ``((x - cx) / fx, -(y - cy) / fy, -1)``, equirectangular theta = -pi (x - cx) / fx,
phi = pi (1/2 + (y - cy) / fy), direction ``(-sin theta sin phi, cos phi, -cos theta sin phi)``, both in OpenGL
camera axes, at pixel centres (x + 0.5, y + 0.5).
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from ..dense.pipeline import recorded_images
from ..export import MAX_DENSE_POINTS, export, view_set
from ..fileio import safe_name
from ..sphere import bearing_to_pixel, pixel_to_bearing

COLOUR_SAMPLES = 20000


def disk_mb(folder: Path) -> float:
    """The bytes of the files under ``folder``, in MB (10^6)."""
    return sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file()) / 1e6


def _rgb(path: Path) -> np.ndarray | None:
    picture = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if picture is None else cv2.cvtColor(picture, cv2.COLOR_BGR2RGB)


def _rt(pose: pycolmap.Rigid3d) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)


def _erp_pixel(rgb: np.ndarray, pose: pycolmap.Rigid3d, xyz: np.ndarray) -> np.ndarray:
    """The panorama's colours (N, 3) at the projections of the points ``xyz`` (nearest pixel)."""
    local = np.asarray(pose * xyz).reshape(-1, 3)
    uv = bearing_to_pixel(local / np.linalg.norm(local, axis=1, keepdims=True), rgb.shape[1], rgb.shape[0])
    column = np.floor(uv[:, 0]).astype(np.int64) % rgb.shape[1]
    row = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, rgb.shape[0] - 1)
    return rgb[row, column].astype(np.float64)


def _by_stem(original: pycolmap.Reconstruction) -> dict[str, pycolmap.Image]:
    """The panoramas by the stems the exported view names start with (file stem, or the safe whole name)."""
    images = [im for im in original.images.values() if im.has_pose]
    return {**{safe_name(im.name): im for im in images}, **{Path(im.name).stem: im for im in images}}


def check_colmap(dest: Path, original: pycolmap.Reconstruction, images_dir: Path, views: str,
                 fov_deg: float) -> dict:
    """The COLMAP export in ``dest/sparse/0`` against the panoramas it came from (see the module docstring)."""
    exported = pycolmap.Reconstruction(str(dest / "sparse" / "0"))
    panoramas, rig = _by_stem(original), {v.name: v.erp_from_view for v in view_set(views, fov_deg)}
    observations = sum(len([p for p in im.points2D if p.has_point3D()]) for im in exported.images.values())
    keep = min(1.0, COLOUR_SAMPLES / max(observations, 1))
    rng, loaded = np.random.default_rng(0), {}
    errors, view_vs_pano, point_vs_view, bad_files, pose_error = [], [], [], 0, 0.0
    for image in sorted(exported.images.values(), key=lambda im: im.name):
        camera, picture = exported.cameras[image.camera_id], _rgb(dest / "images" / image.name)
        if picture is None or picture.shape[:2] != (camera.height, camera.width):
            bad_files += 1
            continue
        stem, view = image.name.removesuffix(".jpg").rsplit("__", 1)
        pano = panoramas[stem]
        R, t = _rt(image.cam_from_world())
        R_pano, t_pano = _rt(pano.cam_from_world())
        pose_error = max(pose_error, np.abs(rig[view] @ R - R_pano).max(), np.abs(rig[view] @ t - t_pano).max())
        points = [p for p in image.points2D if p.has_point3D()]
        if not points:
            continue
        xyz = np.array([exported.points3D[p.point3D_id].xyz for p in points])
        uv = np.asarray(camera.img_from_cam(np.asarray(image.cam_from_world() * xyz)))
        errors.append(np.linalg.norm(uv - np.array([p.xy for p in points]), axis=1))
        sample = rng.random(len(points)) < keep
        if sample.any():
            if pano.name not in loaded:
                loaded = {pano.name: _rgb(images_dir / pano.name)}  # the views come panorama by panorama
            pixel = np.clip(np.floor(uv[sample]).astype(np.int64), 0, [camera.width - 1, camera.height - 1])
            here = picture[pixel[:, 1], pixel[:, 0]].astype(np.float64)
            there = _erp_pixel(loaded[pano.name], pano.cam_from_world(), xyz[sample])
            colours = np.array([exported.points3D[p.point3D_id].color for p in points], np.float64)[sample]
            view_vs_pano.append(np.abs(here - there).mean(axis=1))
            point_vs_view.append(np.abs(here - colours).mean(axis=1))
    for frame in exported.frames.values():  # the rig turned back: pano_from_world = erp_from_ref @ rig_from_world
        ref = next(exported.images[d.id] for d in frame.data_ids if exported.images[d.id].camera_id ==
                   exported.rigs[frame.rig_id].ref_sensor_id.id)
        erp_from_ref = rig[ref.name.removesuffix(".jpg").rsplit("__", 1)[1]]
        R, t = _rt(frame.rig_from_world)
        R_pano, t_pano = _rt(panoramas[ref.name.rsplit("__", 1)[0]].cam_from_world())
        pose_error = max(pose_error, np.abs(erp_from_ref @ R - R_pano).max(), np.abs(erp_from_ref @ t - t_pano).max())
    errors_all = np.concatenate(errors) if errors else np.zeros(0)
    gaps = np.concatenate(view_vs_pano) if view_vs_pano else np.zeros(0)
    own = np.concatenate(point_vs_view) if point_vs_view else np.zeros(0)
    return {"model_read": True, "images": exported.num_images(), "cameras_pinhole":
            all(c.model == pycolmap.CameraModelId.PINHOLE for c in exported.cameras.values()),
            "image_files_wrong": bad_files, "points3D": exported.num_points3D(), "observations": int(observations),
            "reprojection_max_px": float(errors_all.max()) if len(errors_all) else math.nan,
            "reprojection_median_px": float(np.median(errors_all)) if len(errors_all) else math.nan,
            "colour_view_vs_panorama_median": float(np.median(gaps)) if len(gaps) else math.nan,
            "colour_point_vs_view_median": float(np.median(own)) if len(own) else math.nan,
            "colour_point_vs_view_over_20": float(np.mean(own > 20.0)) if len(own) else math.nan,
            "colour_samples": int(len(gaps)), "rig_to_panorama_pose_error": float(pose_error)}


def nerfstudio_rays(frame: dict, pixels: np.ndarray, camera_model: str) -> np.ndarray:
    """World directions (N, 3, unit) of nerfstudio's rays through ``pixels`` (N, 2: x, y at centres)."""
    x, y = pixels[:, 0], pixels[:, 1]
    if camera_model == "EQUIRECTANGULAR":
        theta = -math.pi * (x - frame["cx"]) / frame["fl_x"]
        phi = math.pi * (0.5 + (y - frame["cy"]) / frame["fl_y"])
        local = np.stack([-np.sin(theta) * np.sin(phi), np.cos(phi), -np.cos(theta) * np.sin(phi)], axis=1)
    else:
        local = np.stack([(x - frame["cx"]) / frame["fl_x"], -(y - frame["cy"]) / frame["fl_y"], -np.ones_like(x)], 1)
    world = local @ np.asarray(frame["transform_matrix"])[:3, :3].T
    return world / np.linalg.norm(world, axis=1, keepdims=True)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(2.0 * np.arcsin(np.clip(np.linalg.norm(a - b, axis=1) / 2.0, 0.0, 1.0))).max())


def check_transforms(dest: Path, original: pycolmap.Reconstruction) -> dict:
    """``dest/transforms.json``: its poses against the COLMAP export's (pinhole views) or the panoramas' (erp),
    its rays against those cameras' rays, and its image files against ``w h``."""
    document = json.loads((dest / "transforms.json").read_text())
    model = document["camera_model"]
    erp = model == "EQUIRECTANGULAR"
    cameras = original if erp else pycolmap.Reconstruction(str(dest / "sparse" / "0"))
    by_name = {im.name: im for im in cameras.images.values()}
    pose_error, ray_error, bad_files = 0.0, 0.0, 0
    for entry in document["frames"]:
        frame = {**{k: v for k, v in document.items() if k != "frames"}, **entry}
        image = by_name[frame["file_path"].removeprefix("images/")]
        R, t = _rt(image.cam_from_world())
        c2w = np.asarray(frame["transform_matrix"])
        pose_error = max(pose_error, np.abs(c2w[:3, :3] - R.T @ np.diag([1.0, -1.0, -1.0])).max(),
                         np.abs(c2w[:3, 3] + R.T @ t).max())
        picture = cv2.imread(str(dest / frame["file_path"]), cv2.IMREAD_UNCHANGED)
        bad_files += picture is None or picture.shape[:2] != (frame["h"], frame["w"])
        grid = np.stack(np.meshgrid(np.linspace(0, frame["w"] - 1, 9), np.linspace(0, frame["h"] - 1, 9)), -1)
        pixels = grid.reshape(-1, 2).round() + 0.5
        if erp:
            ours = pixel_to_bearing(pixels, frame["w"], frame["h"])
        else:
            camera = cameras.cameras[image.camera_id]
            rays = np.asarray(camera.cam_from_img(pixels))
            ours = np.concatenate([rays, np.ones((len(rays), 1))], axis=1)
        ours = ours @ R  # R^T @ ray, row form: world directions
        ray_error = max(ray_error, _angle_deg(nerfstudio_rays(frame, pixels, model), ours / np.linalg.norm(
            ours, axis=1, keepdims=True)))
    return {"camera_model": model, "frames": len(document["frames"]), "frame_files_wrong": int(bad_files),
            "transforms_pose_error": float(pose_error), "nerfstudio_ray_error_deg": ray_error,
            "ply_file": (dest / document.get("ply_file_path", "points.ply")).is_file()}


def check_cubemap(dest: Path, original: pycolmap.Reconstruction, images_dir: Path) -> dict:
    """``dest/cubemaps.json``: the faces' files and sizes, their poses turned back to the panoramas', and the colour
    at the model's points in a face against the panorama's."""
    record = json.loads((dest / "cubemaps.json").read_text())
    faces, K, size = {v.name: v.erp_from_view for v in view_set("cube")}, np.asarray(record["K"]), record["size"]
    by_name = {im.name: im for im in original.images.values()}
    bad_files, pose_error, gaps = 0, 0.0, []
    for name, entry in record["panoramas"].items():
        pano = by_name[name]
        rgb, (R_pano, t_pano) = _rgb(images_dir / name), _rt(pano.cam_from_world())
        ids = sorted({p.point3D_id for p in pano.points2D if p.has_point3D()})
        xyz = np.array([original.points3D[i].xyz for i in ids]).reshape(-1, 3)
        for face, item in entry.items():
            R, t = np.asarray(item["rotation"]), np.asarray(item["translation"])
            pose_error = max(pose_error, np.abs(faces[face] @ R - R_pano).max(), np.abs(faces[face] @ t - t_pano).max())
            picture = _rgb(dest / item["file"])
            if picture is None or picture.shape[:2] != (size, size):
                bad_files += 1
                continue
            local = xyz @ R.T + t
            front = local[:, 2] > 1e-9
            uv = local[front, :2] / local[front, 2:] @ K[:2, :2].T + K[:2, 2]
            inside = np.all((uv >= 0) & (uv < size), axis=1)
            pixel = np.floor(uv[inside]).astype(np.int64)
            there = _erp_pixel(rgb, pano.cam_from_world(), xyz[front][inside])
            gaps.append(np.abs(picture[pixel[:, 1], pixel[:, 0]].astype(np.float64) - there).mean(axis=1))
    gaps_all = np.concatenate(gaps) if gaps else np.zeros(0)
    return {"faces": sum(len(e) for e in record["panoramas"].values()), "face_files_wrong": bad_files,
            "face_to_panorama_pose_error": float(pose_error), "colour_samples": int(len(gaps_all)),
            "colour_view_vs_panorama_median": float(np.median(gaps_all)) if len(gaps_all) else math.nan}


def check_ply(dest: Path) -> dict:
    """The points (and mesh) that ``ply`` wrote, as open3d reads them."""
    import open3d as o3d

    cloud = o3d.io.read_point_cloud(str(dest / "points.ply"))
    result = {"ply_points": len(cloud.points), "ply_coloured": cloud.has_colors(), "mesh_triangles": 0}
    if (dest / "mesh.ply").is_file():
        result["mesh_triangles"] = len(o3d.io.read_triangle_mesh(str(dest / "mesh.ply")).triangles)
    return result


def run_export_bench(out: str | Path, fmt: str = "colmap-pinhole", views: str = "cube", size: int = 800,
                     fov_deg: float = 90.0, points: str = "sparse", dest: str | Path | None = None,
                     max_points: int = MAX_DENSE_POINTS, progress: bool = False) -> dict:
    """Export ``out`` into ``dest`` (default: a temporary folder, removed afterwards), time it and check it."""
    out = Path(out)
    temporary = None if dest is not None else tempfile.mkdtemp(prefix="edm-sfm-bench-export-")
    target = Path(dest) if dest is not None else Path(temporary) / "export"
    try:
        start = time.perf_counter()
        summary = export(out, target, fmt, views, size, fov_deg, points, progress=progress, max_points=max_points)
        result = {"format": fmt, "views_kind": views, "points": points, "seconds": time.perf_counter() - start,
                  "disk_mb": disk_mb(target), **{f"export_{k}": v for k, v in summary.items() if k != "format"}}
        original, images_dir = pycolmap.Reconstruction(str(out / "sparse" / "0")), recorded_images(out)
        if fmt in ("colmap-pinhole", "nerfstudio") and views != "erp":
            result.update(check_colmap(target, original, images_dir, views, fov_deg))
        if fmt == "nerfstudio":
            result.update(check_transforms(target, original))
        if fmt == "cubemap":
            result.update(check_cubemap(target, original, images_dir))
        if fmt == "ply":
            result.update(check_ply(target))
        return result
    finally:
        if temporary is not None:
            shutil.rmtree(temporary, ignore_errors=True)


def format_table(result: dict) -> str:
    """One ``key: value`` line per figure."""
    return "\n".join(f"{k:>32}: {v:.4g}" if isinstance(v, float) else f"{k:>32}: {v}" for k, v in result.items())
