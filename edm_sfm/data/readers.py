"""Readers of published 360° datasets into the data engine's scene-folder layout (:mod:`edm_sfm.data.generate`).

Each ``convert_*`` function reads one dataset in its released layout and writes scene folders (``images/``,
``depth/<stem>.npy`` metres along the ray, ``sparse/`` COLMAP model, ``pairs.txt``) that
:class:`~edm_sfm.data.dataset.PairDataset` reads. The ``read_*`` functions return views without writing.

Expected layouts (exactly these files; anything else is ignored):

* **Stanford2D3D** (``area_N/pano/``): ``rgb/<stem>_rgb.png``, ``depth/<stem>_depth.png`` (uint16, 1/512 m per
  unit, 65535 = missing) and ``pose/<stem>_pose.json`` whose ``"camera_rt_matrix"`` is the 3x4 [R|t]
  camera_from_world; ``<stem>`` is ``camera_<id>_<room>_frame_equirectangular_domain``. The pano frame is taken
  as ours (:data:`STANFORD_FROM_OURS` converts; identity unless verified otherwise on the real data).
* **Matterport3D as prepared for 360° matching** (skyboxes stitched to ERP): ``<scan>/color/<pano>.png``
  (ERP RGB made from ``matterport_skybox_images/<pano>_skybox{0..5}_sami.jpg``, see :func:`skybox_to_erp`),
  ``<scan>/depth/<pano>.png`` (ERP depth, uint16, 1/4000 m per unit as Matterport's depth PNGs, 0 = missing,
  distance along the ray) and ``<scan>/pose/<pano>.txt`` (4x4 world_from_camera, row-major, in the
  camera frame of :mod:`edm_sfm.sphere`).
* **Replica 360** (``replica360/``): ``NAME-rgb.png`` and ``NAME-depth.dpt`` (Sintel layout: ``PIEH``, int32 W,
  int32 H, float32 row-major). The depth is the distance along the ray (checked: the floor of room_0 fits a
  plane with a 4.8 cm median residual read this way, 1.55 m as z-depth). One view per scene: semi-real pairs are
  made by :func:`shifted_view` (the depth-lifted panorama re-rendered from a shifted camera with a z-buffer).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from edm_sfm import sphere
from edm_sfm.data.generate import pair_overlaps, write_pairs
from edm_sfm.errors import InputError
from edm_sfm.geometry.poses import camera_center, pose_from_center

STANFORD_DEPTH_SCALE = 512.0  # units per metre
STANFORD_MISSING = 65535
MATTERPORT_DEPTH_SCALE = 4000.0  # units per metre
STANFORD_FROM_OURS = np.eye(3)  # camera-axis change between the Stanford2D3D pano frame and ours


@dataclass
class View:
    """One panorama: ``name``, RGB uint8 (H, W, 3), depth float32 (H, W) metres along the ray (0 = none) and
    its cam_from_world pose (R, t)."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    pose: tuple[np.ndarray, np.ndarray]


def _read_rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(f"cannot read image {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _read_u16_depth(path: Path, units_per_m: float, missing: int | None = None) -> np.ndarray:
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16:
        raise InputError(f"{path}: expected a 16-bit depth PNG")
    depth = raw.astype(np.float32) / np.float32(units_per_m)
    if missing is not None:
        depth[raw == missing] = 0.0
    return depth


def read_dpt(path: str | os.PathLike) -> np.ndarray:
    """A Sintel ``.dpt`` depth file -> float32 (H, W)."""
    data = Path(path).read_bytes()
    if data[:4] != b"PIEH":
        raise InputError(f"{path}: not a .dpt file (tag {data[:4]!r})")
    width, height = np.frombuffer(data[4:12], np.int32)
    if len(data) < 12 + 4 * width * height:
        raise InputError(f"{path}: truncated ({len(data)} bytes for {width}x{height})")
    return np.frombuffer(data[12:], np.float32, count=int(width * height)).reshape(height, width).copy()


def write_dpt(path: str | os.PathLike, depth: np.ndarray) -> None:
    """Write float32 (H, W) as a Sintel ``.dpt`` file."""
    depth = np.ascontiguousarray(depth, np.float32)
    Path(path).write_bytes(b"PIEH" + np.array(depth.shape[::-1], np.int32).tobytes() + depth.tobytes())


# --- Stanford2D3D ---------------------------------------------------------------------------


def read_stanford(area_dir: str | os.PathLike) -> list[View]:
    """The panoramas of one Stanford2D3D area (``area_N``; see the module docstring for the files)."""
    pano = Path(area_dir) / "pano"
    if not (pano / "rgb").is_dir():
        raise InputError(f"{area_dir}: no pano/rgb folder (a Stanford2D3D area holds pano/rgb, pano/depth, pano/pose)")
    views = []
    for rgb_path in sorted((pano / "rgb").glob("*_rgb.png")):
        stem = rgb_path.name[: -len("_rgb.png")]
        depth_path, pose_path = pano / "depth" / f"{stem}_depth.png", pano / "pose" / f"{stem}_pose.json"
        if not (depth_path.exists() and pose_path.exists()):
            raise InputError(f"{rgb_path}: missing {depth_path.name} or {pose_path.name}")
        rt = np.array(json.loads(pose_path.read_text())["camera_rt_matrix"], np.float64)
        R, t = STANFORD_FROM_OURS.T @ rt[:3, :3], STANFORD_FROM_OURS.T @ rt[:3, 3]
        views.append(View(f"{stem}.png", _read_rgb(rgb_path),
                          _read_u16_depth(depth_path, STANFORD_DEPTH_SCALE, STANFORD_MISSING), (R, t)))
    return views


# --- Matterport3D ---------------------------------------------------------------------------


def read_matterport(scan_dir: str | os.PathLike) -> list[View]:
    """The panoramas of one prepared Matterport3D scan (``color/``, ``depth/``, ``pose/``)."""
    scan = Path(scan_dir)
    if not (scan / "color").is_dir():
        raise InputError(f"{scan}: no color folder (a prepared Matterport3D scan holds color/, depth/, pose/)")
    views = []
    for rgb_path in sorted((scan / "color").glob("*.png")):
        pano = rgb_path.stem
        depth_path, pose_path = scan / "depth" / f"{pano}.png", scan / "pose" / f"{pano}.txt"
        if not (depth_path.exists() and pose_path.exists()):
            raise InputError(f"{rgb_path}: missing depth/{pano}.png or pose/{pano}.txt")
        world_from_cam = np.loadtxt(pose_path).reshape(4, 4)
        views.append(View(f"{pano}.png", _read_rgb(rgb_path), _read_u16_depth(depth_path, MATTERPORT_DEPTH_SCALE),
                          pose_from_center(world_from_cam[:3, :3].T, world_from_cam[:3, 3])))
    return views


# Skybox faces: index -> (yaw, pitch) of the face centre in our camera frame (y down); 0 = up, 5 = down, 1-4 the
# sides in turn. Matterport's own side order / orientation is not verified here: check on real data.
SKYBOX_FACES = {0: (0.0, -np.pi / 2), 1: (0.0, 0.0), 2: (np.pi / 2, 0.0), 3: (np.pi, 0.0), 4: (-np.pi / 2, 0.0),
                5: (0.0, np.pi / 2)}


def skybox_to_erp(faces: Sequence[np.ndarray], width: int = 1024, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Six square 90° cube faces (index order of :data:`SKYBOX_FACES`) -> one ERP image (width x width/2)."""
    height = width // 2
    bearings = sphere.bearing_grid(width, height)
    size = faces[0].shape[0]
    K = sphere.pinhole_intrinsics((size, size), 90.0)
    out = np.zeros((height, width) + faces[0].shape[2:], faces[0].dtype)
    best = np.full((height, width), -np.inf)
    for index, (yaw, pitch) in SKYBOX_FACES.items():
        erp_from_view = sphere.look_rotation(yaw, pitch)
        rays = bearings @ erp_from_view  # row form of erp_from_view.T @ b: the view frame
        z = rays[..., 2]
        take = (z > best) & (z > 0)  # the face whose axis is closest to the ray
        uv = (rays / np.maximum(z, 1e-9)[..., None]) @ K.T
        sample = cv2.remap(faces[index], (uv[..., 0] - 0.5).astype(np.float32), (uv[..., 1] - 0.5).astype(np.float32),
                           interpolation, borderMode=cv2.BORDER_REPLICATE)
        out[take] = sample[take]
        best = np.where(take, z, best)
    return out


# --- Replica 360: semi-real pairs ---------------------------------------------------------


def read_replica(root: str | os.PathLike) -> list[View]:
    """The Replica 360 views (``NAME-rgb.png`` + ``NAME-depth.dpt``), each at the world origin."""
    root = Path(root)
    views = []
    for rgb_path in sorted(root.glob("*-rgb.png")):
        name = rgb_path.name[: -len("-rgb.png")]
        depth = read_dpt(root / f"{name}-depth.dpt")
        rgb = _read_rgb(rgb_path)
        if depth.shape != rgb.shape[:2]:
            raise InputError(f"{name}: depth {depth.shape} and image {rgb.shape[:2]} differ in size")
        views.append(View(f"{name}.png", rgb, depth, (np.eye(3), np.zeros(3))))
    if not views:
        raise InputError(f"{root}: no NAME-rgb.png / NAME-depth.dpt files")
    return views


def shifted_view(view: View, centre_shift: Sequence[float], yaw: float = 0.0, name: str | None = None,
                 upsample: int = 2) -> View:
    """Re-render ``view`` from a camera moved by ``centre_shift`` metres (in ``view``'s camera frame) and turned
    by ``yaw`` radians: every pixel is lifted with its depth and splatted into the new panorama with a z-buffer
    (nearest pixel, the source upsampled ``upsample`` x to close cracks). Pixels that nothing lands on get
    depth 0 and black; the new depth is the distance of the nearest splatted point."""
    height, width = view.depth.shape
    rgb = cv2.resize(view.rgb, (width * upsample, height * upsample), interpolation=cv2.INTER_LINEAR)
    depth = cv2.resize(view.depth, (width * upsample, height * upsample), interpolation=cv2.INTER_NEAREST)
    R0, t0 = view.pose
    points_cam = sphere.bearing_grid(width * upsample, height * upsample) * depth[..., None]
    world = (points_cam - t0) @ R0  # row form of R0.T (X - t0)
    R_new_from_old = sphere.rotation_about_y(yaw)
    R = R_new_from_old @ R0
    centre = camera_center(R0, t0) + R0.T @ np.asarray(centre_shift, np.float64)
    _, t = pose_from_center(R, centre)
    cam = world @ R.T + t
    valid = (depth > 0).ravel()
    cam = cam.reshape(-1, 3)[valid]
    colours = rgb.reshape(-1, 3)[valid]
    ranges = np.linalg.norm(cam, axis=1)
    uv = sphere.bearing_to_pixel(cam, width, height)
    col = np.floor(uv[:, 0]).astype(np.int64) % width
    row = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, height - 1)
    flat = row * width + col
    order = np.lexsort((ranges, flat))  # by pixel, nearest first
    first = np.ones(len(order), bool)
    first[1:] = flat[order][1:] != flat[order][:-1]
    keep = order[first]
    new_depth = np.zeros(height * width, np.float32)
    new_rgb = np.zeros((height * width, 3), np.uint8)
    new_depth[flat[keep]] = ranges[keep]
    new_rgb[flat[keep]] = colours[keep]
    return View(name or f"{Path(view.name).stem}_shift.png", new_rgb.reshape(height, width, 3),
                new_depth.reshape(height, width), (R, t))


def replica_pairs(view: View, shifts: Iterable[Sequence[float]], yaws: Iterable[float] | None = None) -> list[View]:
    """``view`` followed by one :func:`shifted_view` per shift (``<stem>_s<k>.png``)."""
    shifts = list(shifts)
    yaws = list(yaws) if yaws is not None else [0.0] * len(shifts)
    stem = Path(view.name).stem
    return [view] + [shifted_view(view, s, y, f"{stem}_s{k}.png") for k, (s, y) in enumerate(zip(shifts, yaws))]


# --- writing scene folders -----------------------------------------------------------------


def write_scene(out_dir: str | os.PathLike, views: Sequence[View]) -> Path:
    """Write views as one scene folder (images, depth, sparse, pairs.txt); all views must share one size."""
    from edm_sfm.data.pose_files import write_gt_model

    out = Path(out_dir)
    sizes = {v.depth.shape for v in views}
    if len(sizes) != 1:
        raise InputError(f"{out}: views of several sizes {sorted(sizes)}")
    height, width = sizes.pop()
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    for v in views:
        cv2.imwrite(str(out / "images" / v.name), cv2.cvtColor(v.rgb, cv2.COLOR_RGB2BGR))
        np.save(out / "depth" / (Path(v.name).stem + ".npy"), v.depth.astype(np.float32))
    write_gt_model(out / "sparse", [v.name for v in views], [v.pose for v in views], width, height)
    write_pairs(out / "pairs.txt", pair_overlaps({v.name: v.depth for v in views}, {v.name: v.pose for v in views}))
    return out


REPLICA_SHIFTS = ((0.3, 0.0, 0.0), (0.0, 0.0, 0.5), (-0.4, 0.05, 0.3))  # metres, camera frame; plus a yaw each
REPLICA_YAWS = (0.8, -1.5, 2.6)


def convert_stanford(area_dir: str | os.PathLike, out_dir: str | os.PathLike) -> Path:
    """One Stanford2D3D area -> one scene folder."""
    return write_scene(out_dir, read_stanford(area_dir))


def convert_matterport(scan_dir: str | os.PathLike, out_dir: str | os.PathLike) -> Path:
    """One prepared Matterport3D scan -> one scene folder."""
    return write_scene(out_dir, read_matterport(scan_dir))


def convert_replica(root: str | os.PathLike, out_dir: str | os.PathLike,
                    shifts: Sequence[Sequence[float]] = REPLICA_SHIFTS,
                    yaws: Sequence[float] = REPLICA_YAWS) -> list[Path]:
    """Every Replica 360 view -> a scene folder ``out_dir/NAME`` of semi-real pairs (the view and its shifted
    re-renderings). Research use only: never ship the output."""
    return [write_scene(Path(out_dir) / Path(v.name).stem, replica_pairs(v, shifts, yaws)) for v in read_replica(root)]
