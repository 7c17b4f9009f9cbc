"""``edm-sfm dense OUT``: per-panorama depth maps from dense warps, fused into a point cloud and a mesh.

For each registered panorama (poses from ``OUT/sparse/0``), its most covisible partners (shared 3-D
points) are matched densely; each pair's warp is refined along its epipolar arcs by photometric
correlation (``epipolar.py``) and triangulated on rays, the pair depths are fused where
at least two pairs agree, and the fused depth is written to ``OUT/dense/depth/<image file name>.npy``
(with ``<image file name>.confidence.npy`` and a colourised ``<image file name>.png``). A panorama whose
depth exists is skipped, so a re-run resumes. Finally all depth maps are streamed into ``OUT/dense/points.ply`` and
``mesh.ply``.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import pycolmap
from tqdm import tqdm

from ..colmap import registered_poses
from ..errors import InputError
from ..fileio import atomic_path, safe_name, write_json
from ..geometry.poses import camera_center, relative_motion
from ..images import read_rgb
from ..viz import write_rgb
from .epipolar import refine_along_epipolar
from .fusion import FusedDepth, fuse_depths
from .triangulate import depth_from_warp

log = logging.getLogger(__name__)


class DenseMatcher(Protocol):
    """A matcher with a dense mode: ``dense(rgb_a, rgb_b) -> (flow (h, w, 2), certainty (h, w))`` at its own
    resolution, ``flow`` being the network-grid coordinate in B of every pixel centre of A (:mod:`edm_sfm.sphere`)."""

    def dense(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class DenseOptions:
    partners: int = 4  # covisible pairs per panorama
    width: int = 640  # depth-map width (the matcher's output is resized to it)
    min_certainty: float = 0.5
    min_angle_deg: float = 1.0
    max_error_deg: float = 0.5
    epipolar_radius: int = 8  # pixels each side searched along the epipolar arc (0: no photometric refinement)
    epipolar_window: int = 7
    relative_tolerance: float = 0.02
    min_support: int = 2
    voxel_size: float = 0.0  # 0: chosen from the scene, 1/300 of the cameras' spread (model units)
    mesh: bool = True
    mesh_depth: int = 9  # Poisson octree depth


Pose = tuple[np.ndarray, np.ndarray]


def covisible_partners(model: pycolmap.Reconstruction, count: int) -> dict[str, list[str]]:
    """For every registered image, the ``count`` images sharing the most 3-D points with it; a model
    without points (poses only) falls back to the nearest camera centres."""
    images = {image_id: image for image_id, image in model.images.items() if image.has_pose}
    shared: dict[str, Counter] = {image.name: Counter() for image in images.values()}
    for point in model.points3D.values():
        seen = sorted({images[e.image_id].name for e in point.track.elements if e.image_id in images})
        for i, a in enumerate(seen):
            for b in seen[i + 1 :]:
                shared[a][b] += 1
                shared[b][a] += 1
    if not model.points3D:
        centres = {image.name: np.asarray(image.projection_center()) for image in images.values()}
        for a, ca in centres.items():
            for b, cb in centres.items():
                if a != b:
                    shared[a][b] = -float(np.linalg.norm(ca - cb))  # nearer = larger
    return {name: [other for other, _ in counter.most_common(count)] for name, counter in shared.items()}


def _resize_warp(flow: np.ndarray, certainty: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """A matcher's warp at the depth-map size (nearest: grid coordinates must not blend across the seam)."""
    if flow.shape[1] == width:
        return flow, certainty
    size = (width, width // 2)
    resized = [cv2.resize(np.ascontiguousarray(flow[..., k]), size, interpolation=cv2.INTER_NEAREST) for k in (0, 1)]
    return np.stack(resized, axis=-1), cv2.resize(certainty, size, interpolation=cv2.INTER_LINEAR)


def colourise(depth: np.ndarray) -> np.ndarray:
    """An RGB picture of a depth map (near = warm), black where unknown."""
    valid = depth > 0
    if not valid.any():
        return np.zeros(depth.shape + (3,), np.uint8)
    lo, hi = np.percentile(depth[valid], [2, 98])
    scaled = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    picture = cv2.applyColorMap((255 * (1 - scaled)).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    return np.where(valid[..., None], picture, 0).astype(np.uint8)


def fuse_panorama(
    matcher: DenseMatcher, name: str, partners: list[str], poses: dict[str, Pose], load, options: DenseOptions
) -> FusedDepth:
    """Dense-match one panorama with its partners, triangulate each pair and fuse."""
    estimates = []
    rgb_a = load(name)
    for other in partners:
        rgb_b = load(other)
        flow, certainty = _resize_warp(*matcher.dense(rgb_a, rgb_b), options.width)
        rotation, translation = relative_motion(poses[name], poses[other])
        if options.epipolar_radius > 0:
            flow = refine_along_epipolar(flow, rgb_a, rgb_b, rotation, translation,
                                         options.epipolar_radius, options.epipolar_window).flow
        estimates.append(depth_from_warp(flow, certainty, rotation, translation, options.min_certainty,
                                         options.min_angle_deg, options.max_error_deg))
    return fuse_depths(estimates, options.relative_tolerance, options.min_support)


def depth_stem(name: str) -> str:
    """The file stem of a panorama's depth outputs: its whole file name (``a.jpg`` and ``a.png`` differ)."""
    return safe_name(name)


def _write_depth(folder: Path, stem: str, fused: FusedDepth) -> None:
    with atomic_path(folder / f"{stem}.confidence.npy") as tmp:
        np.save(tmp, fused.confidence)
    write_rgb(folder / f"{stem}.png", colourise(fused.depth))
    with atomic_path(folder / f"{stem}.npy") as tmp:  # last: its presence marks the panorama done
        np.save(tmp, fused.depth)


def recorded_images(out: str | Path) -> Path:
    """The panoramas' folder that ``reconstruct`` recorded in ``out/report.json``."""
    report = Path(out) / "report.json"
    images = json.loads(report.read_text()).get("images_dir") if report.is_file() else None
    if images is None:
        raise InputError(f"{out}: no images folder recorded in report.json; pass --images DIR")
    return Path(images)


def dense_reconstruct(
    out: str | Path, images: str | Path | None = None, matcher: DenseMatcher | None = None,
    options: DenseOptions | None = None, progress: bool = True,
) -> dict:
    """Depth maps, point cloud and mesh for the model in ``out/sparse/0`` (``edm-sfm dense OUT``); returns (and
    writes) a report. ``images``: default the folder ``reconstruct`` recorded in ``out/report.json``;
    ``matcher``: default the shipped EDM in its dense mode."""
    options = options or DenseOptions()
    out = Path(out)
    model_dir = out / "sparse" / "0"
    if not (model_dir / "images.bin").exists():
        raise InputError(f"{out}: no model in sparse/0 (run `edm-sfm reconstruct` first)")
    images = recorded_images(out) if images is None else Path(images)
    if matcher is None:
        from ..matching import load_matcher

        matcher = load_matcher("edm", sample="dense")
    model = pycolmap.Reconstruction(str(model_dir))
    poses = registered_poses(model)
    missing = [name for name in sorted(poses) if not (images / name).is_file()]
    if missing:
        raise InputError(f"{images}: {len(missing)} of the model's {len(poses)} panoramas are not there (e.g. "
                         f"{missing[0]}); pass the folder they were reconstructed from with --images")
    partners = covisible_partners(model, options.partners)
    depth_dir = out / "dense" / "depth"
    depth_dir.mkdir(parents=True, exist_ok=True)

    def load(name: str) -> np.ndarray:
        return read_rgb(images / name, options.width)

    start = time.perf_counter()
    todo = [n for n in sorted(poses) if not (depth_dir / f"{depth_stem(n)}.npy").exists() and partners[n]]
    for name in tqdm(todo, desc="dense depth", unit="panorama", disable=not progress):
        _write_depth(depth_dir, depth_stem(name), fuse_panorama(matcher, name, partners[name], poses, load, options))
    seconds_depth = time.perf_counter() - start

    from .cloud import clean_cloud, depth_to_points, point_cloud, poisson_mesh, write_cloud, write_mesh  # open3d

    start = time.perf_counter()
    points, colours = [], []
    for name in sorted(poses):
        path = depth_dir / f"{depth_stem(name)}.npy"
        if path.exists():
            xyz, rgb = depth_to_points(np.load(path), load(name), *poses[name])
            points.append(xyz)
            colours.append(rgb)
    if not points:
        raise InputError(f"{out}: no depth maps could be made (too few covisible pairs)")
    xyz, rgb = np.concatenate(points), np.concatenate(colours)
    centres = np.array([camera_center(r, t) for r, t in poses.values()])
    voxel = options.voxel_size or float(np.ptp(centres, axis=0).max()) / 300.0
    cloud = clean_cloud(point_cloud(xyz, rgb), voxel, centres)
    write_cloud(out / "dense" / "points.ply", cloud)
    mesh_triangles = 0
    if options.mesh:
        mesh = poisson_mesh(cloud, options.mesh_depth)
        write_mesh(out / "dense" / "mesh.ply", mesh)
        mesh_triangles = len(mesh.triangles)
    seconds_fusion = time.perf_counter() - start

    report = {
        "panoramas": len(poses),
        "depth_maps_made": len(todo),
        "triangulated_points": int(len(xyz)),
        "points": len(cloud.points),
        "mesh_triangles": mesh_triangles,
        "voxel_size": voxel,
        "timings_s": {"depth": round(seconds_depth, 3), "fusion": round(seconds_fusion, 3)},
        "points_per_minute": float(len(xyz) / max(seconds_depth + seconds_fusion, 1e-9) * 60.0),
    }
    write_json(out / "dense" / "report.json", report)
    return report
