"""``edm-sfm export``: a reconstruction of panoramas as the pinhole data that Gaussian-splatting and NeRF tools
read (they reject EQUIRECTANGULAR cameras).

Every registered panorama is rendered into virtual pinhole views sharing its centre (``cube``: the six 90°
faces; ``ring12``: four yaws at pitches -45°, 0°, 45°, 90° views, as COLMAP's ``pycolmap.panorama`` does),
each posed as ``view_from_world = view_from_pano @ pano_from_world``. Formats:

- ``colmap-pinhole``: ``DEST/images/<stem>__<view>.jpg`` and ``DEST/sparse/0`` (PINHOLE cameras, one per
  view direction, in one rig: each panorama is a frame of it), the 3D points with their observations reprojected into
  the views where they fall; ``DEST/masks/`` when the map masked a tripod (COLMAP style, 0 = ignore);
- ``nerfstudio``: the same views and ``DEST/transforms.json`` (camera-to-world in OpenGL axes: x right, y up,
  z back; ``fl_x fl_y cx cy w h`` per frame) with ``ply_file_path`` pointing at the points;
- ``cubemap``: ``DEST/cubemaps/<panorama>/<face>.jpg`` (six 90° faces) and ``DEST/cubemaps.json`` (each
  face's pose and intrinsics);
- ``ply``: the coloured points (``--points dense``: the dense cloud of ``edm-sfm dense``).

Not yet: the dense points in
the COLMAP export, the equirectangular nerfstudio variant.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pycolmap
from tqdm import tqdm

from .colmap.mapping import write_model, write_points_ply
from .errors import InputError
from .fileio import safe_name, write_json
from .geometry.poses import camera_center
from .images import read_rgb
from .sphere import CUBE_FACES, look_rotation, pinhole_intrinsics, pinhole_view
from .viz import write_rgb

FORMATS = ("colmap-pinhole", "nerfstudio", "cubemap", "ply")
OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0])


@dataclass
class View:
    """A virtual pinhole camera of a panorama: ``name``, ``erp_from_view`` (3x3)."""

    name: str
    erp_from_view: np.ndarray


def view_set(kind: str) -> list[View]:
    """``cube`` (6 faces) or ``ring12`` (yaws 0, 90, 180, 270 at pitches -45, 0, 45 degrees)."""
    if kind == "cube":
        return [View(name, look_rotation(yaw, pitch)) for name, (yaw, pitch) in CUBE_FACES.items()]
    if kind == "ring12":
        return [View(f"y{yaw:03d}p{pitch:+03d}", look_rotation(math.radians(yaw), math.radians(pitch)))
                for pitch in (-45, 0, 45) for yaw in (0, 90, 180, 270)]
    raise InputError(f"--views {kind}: choose cube or ring12")


def _load(out: Path) -> tuple[pycolmap.Reconstruction, Path]:
    model_dir = out / "sparse" / "0"
    if not (model_dir / "images.bin").is_file():
        raise InputError(f"{out}: no model in sparse/0 (run `edm-sfm reconstruct` first)")
    report = json.loads((out / "report.json").read_text()) if (out / "report.json").is_file() else {}
    if "images_dir" not in report:
        raise InputError(f"{out}: no images folder recorded in report.json")
    return pycolmap.Reconstruction(str(model_dir)), Path(report["images_dir"])


def export(out: str | Path, dest: str | Path, fmt: str = "colmap-pinhole", views: str = "cube", size: int = 800,
           fov_deg: float = 90.0, points: str = "sparse", progress: bool = True) -> dict:
    """Export the reconstruction in ``out`` to ``dest`` as ``fmt`` (see the module docstring); returns a summary."""
    out, dest = Path(out), Path(dest)
    if fmt not in FORMATS:
        raise InputError(f"--format {fmt}: choose from {', '.join(FORMATS)}")
    if not 16 <= size <= 8192:
        raise InputError(f"--size {size}: views of 16 to 8192 pixels")
    if not 30.0 <= fov_deg < 170.0:
        raise InputError(f"--fov {fov_deg}: 30 to 170 degrees")
    if points not in ("sparse", "dense"):
        raise InputError(f"--points {points}: sparse or dense")
    model, images = _load(out)
    dest.mkdir(parents=True, exist_ok=True)
    cloud = dest / "points.ply"
    if points == "dense":
        if not (out / "dense" / "points.ply").is_file():
            raise InputError(f"{out}: no dense cloud (run `edm-sfm dense` first)")
        shutil.copy(out / "dense" / "points.ply", cloud)
    else:
        write_points_ply(model, cloud)
    if fmt == "ply":
        return {"format": fmt, "points": str(cloud)}
    if fmt == "cubemap":
        return _cubemaps(model, images, dest, size, progress)

    rig = view_set(views)
    K = pinhole_intrinsics((size, size), fov_deg)
    mask = _camera_fixed(out)
    exported = pycolmap.Reconstruction()
    cameras = {}
    for k, view in enumerate(rig, start=1):
        camera = pycolmap.Camera(model="PINHOLE", width=size, height=size,
                                 params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=k)
        exported.add_camera(camera)
        cameras[view.name] = camera
    exported.add_rig(_rig(rig, cameras))
    frames = []
    panoramas = sorted((im for im in model.images.values() if im.has_pose), key=lambda im: im.name)
    stems = [Path(p.name).stem for p in panoramas]
    if len(set(stems)) < len(stems):  # a.jpg and a.png: the whole names keep the views apart
        stems = [safe_name(p.name) for p in panoramas]
    (dest / "images").mkdir(exist_ok=True)
    for pano, stem in tqdm(zip(panoramas, stems), total=len(panoramas), desc="export", unit="panorama",
                           disable=not progress):
        rgb = read_rgb(images / pano.name)
        pose = pano.cam_from_world()
        R_pano, t_pano = np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)
        kept = None if mask is None else cv2.resize(mask, (rgb.shape[1], rgb.shape[0]),
                                                    interpolation=cv2.INTER_NEAREST)[..., None].repeat(3, axis=2)
        for view in rig:
            name = f"{stem}__{view.name}.jpg"
            picture, _ = pinhole_view(rgb, view.erp_from_view, (size, size), fov_deg, cv2.INTER_CUBIC)
            write_rgb(dest / "images" / name, picture)
            if kept is not None:
                view_mask, _ = pinhole_view(kept, view.erp_from_view, (size, size), fov_deg, cv2.INTER_NEAREST)
                (dest / "masks").mkdir(exist_ok=True)
                cv2.imwrite(str(dest / "masks" / f"{name}.png"), view_mask[..., 0])
            frames.append({"file_path": f"images/{name}", "pano": pano.image_id, "camera": cameras[view.name],
                           "R": view.erp_from_view.T @ R_pano, "t": view.erp_from_view.T @ t_pano, "name": name,
                           "rig_from_world": (rig[0].erp_from_view.T @ R_pano, rig[0].erp_from_view.T @ t_pano)})
    _add_views(model, exported, frames, K, size)
    write_model(exported, dest)
    summary = {"format": fmt, "views": len(frames), "panoramas": len(panoramas), "points3D": exported.num_points3D(),
               "size": size, "fov_deg": fov_deg}
    if fmt == "nerfstudio":
        write_json(dest / "transforms.json", _transforms(frames, K, size, cloud.name))
    return summary


def _camera_fixed(out: Path) -> np.ndarray | None:
    path = out / "masks" / "camera_fixed.png"
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None


def _add_views(model: pycolmap.Reconstruction, exported: pycolmap.Reconstruction, frames: list[dict],
               K: np.ndarray, size: int) -> None:
    """The views as images of ``exported``, and every 3D point of ``model`` with its observations in the views
    of the panoramas that saw it (where it projects in front of the view and inside it)."""
    ids = sorted(model.points3D)
    xyz = np.array([model.points3D[i].xyz for i in ids]).reshape(-1, 3)
    seen_by: dict[int, list[int]] = {}
    for k, point_id in enumerate(ids):
        for element in model.points3D[point_id].track.elements:
            seen_by.setdefault(int(element.image_id), []).append(k)
    tracks: dict[int, list[tuple[int, int]]] = {}
    group: list[pycolmap.Image] = []
    for image_id, frame in enumerate(frames, start=1):
        candidates = np.array(sorted(set(seen_by.get(frame["pano"], []))), np.int64)
        local = xyz[candidates] @ frame["R"].T + frame["t"] if len(candidates) else np.zeros((0, 3))
        front = local[:, 2] > 1e-9
        uv = local[front, :2] / local[front, 2:] @ K[:2, :2].T + K[:2, 2]
        inside = np.all((uv >= 0) & (uv < size), axis=1)
        points2D = [pycolmap.Point2D(np.asarray(p, np.float64)) for p in uv[inside]]
        for k, point in enumerate(candidates[front][inside]):
            tracks.setdefault(int(point), []).append((image_id, k))
        group.append(pycolmap.Image(name=frame["name"], points2D=points2D, camera_id=frame["camera"].camera_id,
                                    image_id=image_id))
        if image_id == len(frames) or frames[image_id]["pano"] != frame["pano"]:  # a panorama's last view
            _add_frame(exported, group, frame["rig_from_world"])
            group = []
    for point, elements in tracks.items():
        track = pycolmap.Track()
        for image_id, k in elements:
            track.add_element(image_id, k)
        exported.add_point3D(xyz[point], track, model.points3D[ids[point]].color)


def _cubemaps(model: pycolmap.Reconstruction, images: Path, dest: Path, size: int, progress: bool) -> dict:
    """``DEST/cubemaps/<stem>/<face>.jpg`` (90° faces) and ``DEST/cubemaps.json``: per panorama and face the
    pose (cam_from_world: ``rotation`` 3x3, ``translation``) and the intrinsics ``K``."""
    faces, K = view_set("cube"), pinhole_intrinsics((size, size), 90.0)
    record = {"K": K.tolist(), "size": size, "panoramas": {}}
    panoramas = sorted((im for im in model.images.values() if im.has_pose), key=lambda im: im.name)
    for pano in tqdm(panoramas, desc="cubemaps", unit="panorama", disable=not progress):
        rgb, pose = read_rgb(images / pano.name), pano.cam_from_world()
        R_pano, t_pano = np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)
        folder = dest / "cubemaps" / safe_name(pano.name)
        folder.mkdir(parents=True, exist_ok=True)
        entry = {}
        for face in faces:
            picture, _ = pinhole_view(rgb, face.erp_from_view, (size, size), 90.0, cv2.INTER_CUBIC)
            write_rgb(folder / f"{face.name}.jpg", picture)
            entry[face.name] = {"file": f"cubemaps/{folder.name}/{face.name}.jpg",
                                "rotation": (face.erp_from_view.T @ R_pano).tolist(),
                                "translation": (face.erp_from_view.T @ t_pano).tolist()}
        record["panoramas"][pano.name] = entry
    write_json(dest / "cubemaps.json", record)
    return {"format": "cubemap", "views": 6 * len(panoramas), "panoramas": len(panoramas)}


def _rig(views: list[View], cameras: dict[str, pycolmap.Camera]) -> pycolmap.Rig:
    """The rig of a panorama's views: the first view's camera is the reference, each other one turned by
    ``view_from_first`` (no offset: the views share the panorama's centre)."""
    rig = pycolmap.Rig(rig_id=1)
    first = views[0].erp_from_view
    rig.add_ref_sensor(cameras[views[0].name].sensor_id)
    for view in views[1:]:
        rig.add_sensor(cameras[view.name].sensor_id,
                       pycolmap.Rigid3d(pycolmap.Rotation3d(view.erp_from_view.T @ first), np.zeros(3)))
    return rig


def _add_frame(exported: pycolmap.Reconstruction, images: list[pycolmap.Image],
               rig_from_world: tuple[np.ndarray, np.ndarray]) -> None:
    """One panorama as one frame of the rig, holding its views' images."""
    frame = pycolmap.Frame(frame_id=exported.num_frames() + 1, rig_id=1)
    frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(rig_from_world[0]), rig_from_world[1])
    for image in images:
        frame.add_data_id(image.data_id)
    exported.add_frame(frame)
    for image in images:
        image.frame_id = frame.frame_id
        exported.add_image(image)
    exported.register_frame(frame.frame_id)


def _transforms(frames: list[dict], K: np.ndarray, size: int, ply_name: str) -> dict:
    """nerfstudio's transforms.json: camera-to-world in OpenGL axes (x right, y up, z back)."""
    out = []
    for frame in frames:
        c2w = np.eye(4)
        c2w[:3, :3] = frame["R"].T @ OPENGL_FROM_OPENCV
        c2w[:3, 3] = camera_center(frame["R"], frame["t"])
        out.append({"file_path": frame["file_path"], "transform_matrix": c2w.tolist()})
    return {"camera_model": "OPENCV", "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "w": size,
            "h": size, "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "ply_file_path": ply_name, "frames": out}
