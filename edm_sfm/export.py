"""``edm-sfm export``: a reconstruction of panoramas as the data that Gaussian-splatting and NeRF tools read (most
reject EQUIRECTANGULAR cameras, so the panoramas are rendered into pinhole views).

Every registered panorama is rendered into virtual pinhole views sharing its centre, each posed as
``view_from_world = view_from_pano @ pano_from_world``. The views (``--views``): ``cube`` (the six 90° faces),
``ring12`` (yaws 0, 90, 180, 270 at pitches -45°, 0°, 45°, as COLMAP's ``pycolmap.panorama`` does), ``N`` (N
yaws evenly round the horizon from yaw 0, plus the zenith and nadir views; ``--fov`` at least 360/N so that the
horizon views meet) or ``erp`` (nerfstudio only: the panoramas themselves). The summary's ``coverage`` is the
fraction of the sphere the views see: 1 for cube and ring12 at 90°, and for N a multiple of 4 at 90°; other N leave
slivers between the horizon views' corners and the polar views (N = 6: 99.6 %) that ``--fov 100`` closes. Formats:

- ``colmap-pinhole``: ``DEST/images/<stem>__<view>.jpg`` and ``DEST/sparse/0`` (PINHOLE cameras, one per
  view direction, in one rig: each panorama is a frame of it), the 3D points with their observations in the
  views where they fall; ``DEST/masks/`` with the masks the map was matched with (a detected tripod, the nadir
  cap, the user's masks; COLMAP style, 0 = ignore);
- ``nerfstudio``: the same views and ``DEST/transforms.json`` (camera-to-world in OpenGL axes: x right, y up,
  z back; ``fl_x fl_y cx cy w h``, ``mask_path`` with the masks) and ``ply_file_path``; with ``--views erp``,
  ``camera_model: EQUIRECTANGULAR`` over copies of the panoramas in ``DEST/images/``, with ``fl_x = cx = w/2``,
  ``fl_y = h``, ``cy = h/2``: nerfstudio's equirectangular ray of a pixel is then this package's bearing of it
  in OpenGL axes (its ``cameras.py``: theta = -pi (x - cx) / fx, phi = pi (1/2 + (y - cy) / fy));
- ``cubemap``: ``DEST/cubemaps/<panorama>/<face>.jpg`` (six 90° faces) and ``DEST/cubemaps.json`` (each
  face's pose and intrinsics);
- ``ply``: the coloured points (``--points dense``: the whole dense cloud of ``edm-sfm dense``) as
  ``DEST/points.ply``, and its mesh as ``DEST/mesh.ply`` when ``edm-sfm dense`` made one.

``--points dense`` (colmap-pinhole, nerfstudio): the points are the dense cloud, at most ``max_points`` of it (a
uniform random subset, seed 0; also ``DEST/points.ply``). A dense point has no track: a panorama observes it where
its dense depth map (``OUT/dense/depth``) agrees with the point's distance (within 3 % plus the cloud's voxel size)
at the pixel the point projects to, so neither where something nearer hides it nor where that depth is unknown;
its observations are then its projections into those panoramas' views. Points no panorama observes are left out.
That model is written binary only (``sparse/0_text`` would be 1.6 times its size). The checks of an export:
:mod:`edm_sfm.bench.export` (``edm-sfm bench export``).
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

from .colmap.mapping import write_model, write_ply, write_points_ply
from .errors import InputError
from .fileio import safe_name, write_json
from .geometry.poses import camera_center
from .images import ImageInfo, load_mask, nadir_mask, read_rgb
from .sphere import CUBE_FACES, bearing_to_pixel, look_rotation, pinhole_intrinsics, pinhole_view
from .viz import write_rgb

FORMATS = ("colmap-pinhole", "nerfstudio", "cubemap", "ply")
MAX_DENSE_POINTS = 300_000
DEPTH_AGREEMENT = 0.03  # relative; a dense point and a depth map agree within this plus the cloud's voxel
OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0])


@dataclass
class View:
    """A virtual pinhole camera of a panorama: ``name``, ``erp_from_view`` (3x3)."""

    name: str
    erp_from_view: np.ndarray


@dataclass
class Points:
    """Points to export: ``xyz`` (N, 3), ``rgb`` (N, 3) uint8, ``seen_by``: panorama image id -> indices of the
    points it observes."""

    xyz: np.ndarray
    rgb: np.ndarray
    seen_by: dict[int, np.ndarray]


def view_set(kind: str, fov_deg: float = 90.0) -> list[View]:
    """``cube`` (6 faces), ``ring12`` (yaws 0, 90, 180, 270 at pitches -45, 0, 45 degrees) or a number N (N yaws
    on the horizon, then ``up`` and ``down``; ``fov_deg`` must be at least 360 / N)."""
    if kind == "cube":
        return [View(name, look_rotation(yaw, pitch)) for name, (yaw, pitch) in CUBE_FACES.items()]
    if kind == "ring12":
        return [View(f"y{yaw:03d}p{pitch:+03d}", look_rotation(math.radians(yaw), math.radians(pitch)))
                for pitch in (-45, 0, 45) for yaw in (0, 90, 180, 270)]
    if kind.isdigit():
        n = int(kind)
        if not 3 <= n <= 36:
            raise InputError(f"--views {kind}: 3 to 36 horizon views")
        if fov_deg < 360.0 / n - 1e-9:
            raise InputError(f"--views {n} needs --fov {360.0 / n:.4g} or more (the horizon views must meet)")
        ring = [View(f"y{round(360 * k / n):03d}", look_rotation(2.0 * math.pi * k / n)) for k in range(n)]
        return ring + [View("up", look_rotation(0.0, -math.pi / 2)), View("down", look_rotation(0.0, math.pi / 2))]
    raise InputError(f"--views {kind}: choose cube, ring12, a number of horizon views (e.g. 8) or erp")


def coverage(views: list[View], fov_deg: float, samples: int = 20000) -> float:
    """The fraction of the sphere that at least one of the square views (``fov_deg`` wide) sees."""
    k = np.arange(samples) + 0.5
    z = 1.0 - 2.0 * k / samples
    angle = math.pi * (1.0 + math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    bearings = np.stack([r * np.cos(angle), r * np.sin(angle), z], axis=1)
    half = math.tan(math.radians(fov_deg) / 2.0)
    seen = np.zeros(samples, bool)
    for view in views:
        local = bearings @ view.erp_from_view  # erp_from_view.T @ b, row form
        seen |= (local[:, 2] > 0) & (np.abs(local[:, :2]) <= half * local[:, 2:]).all(axis=1)
    return float(seen.mean())


def _load(out: Path) -> tuple[pycolmap.Reconstruction, Path]:
    model_dir = out / "sparse" / "0"
    if not (model_dir / "images.bin").is_file():
        raise InputError(f"{out}: no model in sparse/0 (run `edm-sfm reconstruct` first)")
    report = json.loads((out / "report.json").read_text()) if (out / "report.json").is_file() else {}
    if "images_dir" not in report:
        raise InputError(f"{out}: no images folder recorded in report.json")
    return pycolmap.Reconstruction(str(model_dir)), Path(report["images_dir"])


def export(out: str | Path, dest: str | Path, fmt: str = "colmap-pinhole", views: str = "cube", size: int = 800,
           fov_deg: float = 90.0, points: str = "sparse", progress: bool = True,
           max_points: int = MAX_DENSE_POINTS) -> dict:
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
    if max_points < 1:
        raise InputError(f"--max-points {max_points}: at least 1")
    if views == "erp" and fmt != "nerfstudio":
        raise InputError("--views erp: only with --format nerfstudio (the panoramas as EQUIRECTANGULAR cameras)")
    rig = view_set(views, fov_deg) if fmt in ("colmap-pinhole", "nerfstudio") and views != "erp" else []
    model, images = _load(out)
    dense_cloud = out / "dense" / "points.ply"
    if points == "dense" and not dense_cloud.is_file():
        raise InputError(f"{out}: no dense cloud (run `edm-sfm dense` first)")
    dest.mkdir(parents=True, exist_ok=True)
    cloud = dest / "points.ply"
    if points == "sparse":
        write_points_ply(model, cloud)
    elif fmt in ("ply", "cubemap"):
        shutil.copy(dense_cloud, cloud)
    if fmt == "ply":
        mesh = out / "dense" / "mesh.ply"
        if mesh.is_file():
            shutil.copy(mesh, dest / "mesh.ply")
        return {"format": fmt, "points": str(cloud), "mesh": str(dest / "mesh.ply") if mesh.is_file() else None}
    if fmt == "cubemap":
        return _cubemaps(model, images, dest, size, progress)
    if points == "sparse":
        chosen, total = _sparse_points(model), model.num_points3D()
    else:
        xyz, rgb, total = _dense_subset(dense_cloud, max_points)
        write_ply(cloud, xyz, rgb)
        chosen = Points(xyz, rgb, {} if views == "erp" else _dense_visibility(model, out, xyz))
    masks = _Masks(out)
    if views == "erp":
        return {**_equirect(model, images, dest, masks, cloud.name, progress), "points_source": total}

    K = pinhole_intrinsics((size, size), fov_deg)
    exported = pycolmap.Reconstruction()
    cameras = {}
    for k, view in enumerate(rig, start=1):
        camera = pycolmap.Camera(model="PINHOLE", width=size, height=size,
                                 params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=k)
        exported.add_camera(camera)
        cameras[view.name] = camera
    exported.add_rig(_rig(rig, cameras))
    frames = []
    panoramas = _panoramas(model)
    stems = [Path(p.name).stem for p in panoramas]
    if len(set(stems)) < len(stems):  # a.jpg and a.png: the whole names keep the views apart
        stems = [safe_name(p.name) for p in panoramas]
    (dest / "images").mkdir(exist_ok=True)
    for pano, stem in tqdm(zip(panoramas, stems), total=len(panoramas), desc="export", unit="panorama",
                           disable=not progress):
        rgb = read_rgb(images / pano.name)
        pose = pano.cam_from_world()
        R_pano, t_pano = np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)
        kept = masks.keep(pano.name, rgb.shape[1], rgb.shape[0])
        kept = None if kept is None else kept[..., None].repeat(3, axis=2)
        for view in rig:
            name = f"{stem}__{view.name}.jpg"
            picture, _ = pinhole_view(rgb, view.erp_from_view, (size, size), fov_deg, cv2.INTER_CUBIC)
            write_rgb(dest / "images" / name, picture)
            frame = {"file_path": f"images/{name}", "pano": pano.image_id, "camera": cameras[view.name],
                     "R": view.erp_from_view.T @ R_pano, "t": view.erp_from_view.T @ t_pano, "name": name,
                     "rig_from_world": (rig[0].erp_from_view.T @ R_pano, rig[0].erp_from_view.T @ t_pano)}
            if kept is not None:
                view_mask, _ = pinhole_view(kept, view.erp_from_view, (size, size), fov_deg, cv2.INTER_NEAREST)
                (dest / "masks").mkdir(exist_ok=True)
                cv2.imwrite(str(dest / "masks" / f"{name}.png"), view_mask[..., 0])
                frame["mask_path"] = f"masks/{name}.png"
            frames.append(frame)
    _add_views(exported, frames, K, size, chosen)
    if points == "sparse":
        write_model(exported, dest)  # sparse/0 and its text copy sparse/0_text
    else:  # no text copy: for 300k dense points it is 1.6 times the binary model (150 MB on the sample)
        shutil.rmtree(dest / "sparse" / "0_text", ignore_errors=True)  # nor one left by an earlier export
        (dest / "sparse" / "0").mkdir(parents=True, exist_ok=True)
        exported.write_binary(str(dest / "sparse" / "0"))
    summary = {"format": fmt, "views": len(frames), "panoramas": len(panoramas), "points3D": exported.num_points3D(),
               "points_source": total, "size": size, "fov_deg": fov_deg, "coverage": coverage(rig, fov_deg)}
    if fmt == "nerfstudio":
        write_json(dest / "transforms.json", _transforms(frames, K, size, cloud.name))
    return summary


def _panoramas(model: pycolmap.Reconstruction) -> list[pycolmap.Image]:
    return sorted((im for im in model.images.values() if im.has_pose), key=lambda im: im.name)


class _Masks:
    """The keep-masks the map was matched with, per panorama (uint8, 255 = use, 0 = ignore, COLMAP style): the
    user's mask folder, the nadir cap and the detected camera-fixed content (``OUT/masks/camera_fixed.png``),
    combined as ``reconstruct`` combines them; None for a panorama without any."""

    def __init__(self, out: Path):
        report = out / "report.json"
        options = json.loads(report.read_text()).get("options", {}) if report.is_file() else {}
        self.mask_dir, self.nadir_deg = options.get("mask_dir"), options.get("mask_nadir")
        path = out / "masks" / "camera_fixed.png"
        self.fixed = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None

    def keep(self, name: str, width: int, height: int) -> np.ndarray | None:
        mask = None
        if self.mask_dir and Path(self.mask_dir).is_dir():
            mask = load_mask(self.mask_dir, ImageInfo(name, Path(self.mask_dir) / name, width, height))
        if self.nadir_deg:
            nadir = nadir_mask(width, height, self.nadir_deg)
            mask = nadir if mask is None else mask & nadir
        if self.fixed is not None:
            fixed = cv2.resize(self.fixed, (width, height), interpolation=cv2.INTER_NEAREST) > 0
            mask = fixed if mask is None else mask & fixed
        return None if mask is None else mask.astype(np.uint8) * 255


def _sparse_points(model: pycolmap.Reconstruction) -> Points:
    """The model's points3D, each observed by the panoramas of its track."""
    ids = sorted(model.points3D)
    xyz = np.array([model.points3D[i].xyz for i in ids], np.float64).reshape(-1, 3)
    rgb = np.array([model.points3D[i].color for i in ids], np.uint8).reshape(-1, 3)
    seen_by: dict[int, list[int]] = {}
    for k, point_id in enumerate(ids):
        for element in model.points3D[point_id].track.elements:
            seen_by.setdefault(int(element.image_id), []).append(k)
    return Points(xyz, rgb, {i: np.unique(np.array(v, np.int64)) for i, v in seen_by.items()})


def _dense_subset(path: Path, max_points: int) -> tuple[np.ndarray, np.ndarray, int]:
    """At most ``max_points`` of the cloud in ``path`` (uniform, seed 0): xyz, uint8 rgb, and the cloud's size."""
    import open3d as o3d

    cloud = o3d.io.read_point_cloud(str(path))
    xyz = np.asarray(cloud.points, np.float64)
    rgb = (np.asarray(cloud.colors) * 255.0).round().astype(np.uint8) if cloud.has_colors() else \
        np.full(xyz.shape, 128, np.uint8)
    if len(xyz) > max_points:
        keep = np.sort(np.random.default_rng(0).choice(len(xyz), max_points, replace=False))
        return xyz[keep], rgb[keep], len(xyz)
    return xyz, rgb, len(xyz)


def _dense_visibility(model: pycolmap.Reconstruction, out: Path, xyz: np.ndarray) -> dict[int, np.ndarray]:
    """Panorama image id -> the points of ``xyz`` whose distance its dense depth map agrees with (the module
    docstring)."""
    from .dense.pipeline import depth_stem

    report = out / "dense" / "report.json"
    voxel = float(json.loads(report.read_text()).get("voxel_size", 0.0)) if report.is_file() else 0.0
    seen_by = {}
    for pano in _panoramas(model):
        path = out / "dense" / "depth" / f"{depth_stem(pano.name)}.npy"
        if not path.is_file():
            continue
        depth = np.load(path)
        height, width = depth.shape
        pose = pano.cam_from_world()
        local = xyz @ np.asarray(pose.rotation.matrix()).T + np.asarray(pose.translation)
        distance = np.linalg.norm(local, axis=1)
        uv = bearing_to_pixel(local / np.maximum(distance, 1e-12)[:, None], width, height)
        column = np.floor(uv[:, 0]).astype(np.int64) % width  # u = W is the seam, column 0
        row = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, height - 1)
        known = depth[row, column].astype(np.float64)
        agree = (known > 0) & (np.abs(distance - known) <= DEPTH_AGREEMENT * known + voxel)
        seen_by[pano.image_id] = np.flatnonzero(agree)
    if not seen_by:
        raise InputError(f"{out}: no depth maps in dense/depth to place the dense points (run `edm-sfm dense`)")
    return seen_by


def _add_views(exported: pycolmap.Reconstruction, frames: list[dict], K: np.ndarray, size: int,
               points: Points) -> None:
    """The views as images of ``exported``, and every point with its observations in the views of the
    panoramas that observe it (where it projects in front of the view and inside it)."""
    observed: list[np.ndarray] = []
    group: list[pycolmap.Image] = []
    for image_id, frame in enumerate(frames, start=1):
        candidates = points.seen_by.get(frame["pano"], np.zeros(0, np.int64))
        local = points.xyz[candidates] @ frame["R"].T + frame["t"]
        front = local[:, 2] > 1e-9
        uv = local[front, :2] / local[front, 2:] @ K[:2, :2].T + K[:2, 2]
        inside = np.all((uv >= 0) & (uv < size), axis=1)
        kept = candidates[front][inside]
        observed.append(np.stack([kept, np.full(len(kept), image_id), np.arange(len(kept))], axis=1))
        group.append(pycolmap.Image(name=frame["name"], keypoints=np.ascontiguousarray(uv[inside], np.float64),
                                    camera_id=frame["camera"].camera_id, image_id=image_id))
        if image_id == len(frames) or frames[image_id]["pano"] != frame["pano"]:  # a panorama's last view
            _add_frame(exported, group, frame["rig_from_world"])
            group = []
    table = np.concatenate(observed) if observed else np.zeros((0, 3), np.int64)
    table = table[np.argsort(table[:, 0], kind="stable")]
    starts = np.flatnonzero(np.diff(table[:, 0], prepend=-1))
    for rows in np.split(table, starts[1:]):
        if len(rows):
            track = pycolmap.Track([pycolmap.TrackElement(int(i), int(k)) for _, i, k in rows])
            exported.add_point3D(points.xyz[rows[0, 0]], track, points.rgb[rows[0, 0]])


def _cubemaps(model: pycolmap.Reconstruction, images: Path, dest: Path, size: int, progress: bool) -> dict:
    """``DEST/cubemaps/<stem>/<face>.jpg`` (90° faces) and ``DEST/cubemaps.json``: per panorama and face the
    pose (cam_from_world: ``rotation`` 3x3, ``translation``) and the intrinsics ``K``."""
    faces, K = view_set("cube"), pinhole_intrinsics((size, size), 90.0)
    record = {"K": K.tolist(), "size": size, "panoramas": {}}
    panoramas = _panoramas(model)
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


def camera_to_world_opengl(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """nerfstudio's 4x4 ``transform_matrix`` of a cam_from_world (R, t): camera-to-world, OpenGL camera axes."""
    c2w = np.eye(4)
    c2w[:3, :3] = np.asarray(R).T @ OPENGL_FROM_OPENCV
    c2w[:3, 3] = camera_center(R, t)
    return c2w


def _transforms(frames: list[dict], K: np.ndarray, size: int, ply_name: str) -> dict:
    """nerfstudio's transforms.json over the pinhole views."""
    out = []
    for frame in frames:
        entry = {"file_path": frame["file_path"],
                 "transform_matrix": camera_to_world_opengl(frame["R"], frame["t"]).tolist()}
        if "mask_path" in frame:
            entry["mask_path"] = frame["mask_path"]
        out.append(entry)
    return {"camera_model": "OPENCV", "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "w": size,
            "h": size, "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "ply_file_path": ply_name, "frames": out}


def _equirect(model: pycolmap.Reconstruction, images: Path, dest: Path, masks: _Masks, ply_name: str,
              progress: bool) -> dict:
    """transforms.json with ``camera_model: EQUIRECTANGULAR`` over copies of the panoramas (and their masks)."""
    frames = []
    panoramas = _panoramas(model)
    for pano in tqdm(panoramas, desc="export", unit="panorama", disable=not progress):
        target = dest / "images" / pano.name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(images / pano.name, target)
        height, width = read_rgb(target).shape[:2]
        pose = pano.cam_from_world()
        entry = {"file_path": f"images/{pano.name}",
                 "transform_matrix": camera_to_world_opengl(pose.rotation.matrix(), pose.translation).tolist(),
                 "fl_x": width / 2.0, "fl_y": float(height), "cx": width / 2.0, "cy": height / 2.0,
                 "w": width, "h": height}
        if (mask := masks.keep(pano.name, width, height)) is not None:
            path = dest / "masks" / f"{pano.name}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), mask)
            entry["mask_path"] = f"masks/{pano.name}.png"
        frames.append(entry)
    document: dict = {"camera_model": "EQUIRECTANGULAR"}
    for key in ("fl_x", "fl_y", "cx", "cy", "w", "h"):  # shared intrinsics at the top, as nerfstudio writes them
        if len({f[key] for f in frames}) == 1:
            document[key] = frames[0][key]
            for f in frames:
                del f[key]
    document.update({"ply_file_path": ply_name, "frames": frames})
    write_json(dest / "transforms.json", document)
    return {"format": "nerfstudio", "views": len(frames), "panoramas": len(panoramas), "camera_model":
            "EQUIRECTANGULAR", "coverage": 1.0}
