"""COLMAP's mappers (pycolmap 4.2) on an ERP database, and model / PLY output.

What the mappers do with the two-view geometries we write (measured on pycolmap 4.2.1, and read in COLMAP's
source):
- both build their correspondence graph from each pair's ``inlier_matches`` (whatever the config) when there
  are at least ``min_num_matches`` of them; pairs with only raw matches are ignored.
- ``incremental``: the *initial pair* is re-estimated from those inliers by COLMAP's own two-view solver
  (5-point on ERP rays, then ``EstimateTwoViewGeometryPose``) and checked against ``init_min_num_inliers``,
  ``init_max_forward_motion`` and ``init_min_tri_angle``; every other image is registered by absolute pose.
  Our ``cam2_from_cam1`` is never read. ``init_max_forward_motion`` is a pinhole heuristic (|t_z| of the unit
  baseline), meaningless on the sphere, so the ERP defaults switch it off (1.0).
- ``global`` (GLOMAP): ``decompose_relative_pose`` only decomposes pairs that have *no* ``cam2_from_cam1``, so
  our poses feed rotation averaging directly (a pair written with a wrong rotation is flagged there; with the
  right one it is not). Positions come from global positioning on point tracks, then bundle adjustment.
- the ``EQUIRECTANGULAR`` model has no focal length, principal point or extra parameter (its params ``[w, h]``
  are fixed), so the refine-intrinsics switches do nothing; the ERP defaults turn them off all the same.
- ``image_path`` must be an existing directory (else ``ValueError``); a missing image only logs a warning and
  leaves its points black. "No model" comes back as an empty dict.
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap

from ..fileio import atomic_path

log = logging.getLogger(__name__)

MAPPERS = ("incremental", "global")


def _set_options(options: Any, overrides: Mapping[str, Any] | None) -> Any:
    """Apply ``{"a.b.c": value}`` overrides to a pycolmap options object (unknown names raise)."""
    for dotted, value in (overrides or {}).items():
        *path, name = dotted.split(".")
        target = options
        for part in path:
            target = getattr(target, part)
        if not hasattr(target, name):
            raise AttributeError(f"{type(target).__name__} has no option {name!r} (from {dotted!r})")
        setattr(target, name, value)
    return options


def incremental_options(overrides: Mapping[str, Any] | None = None) -> pycolmap.IncrementalPipelineOptions:
    """``IncrementalPipelineOptions`` with ERP defaults, then ``overrides`` (dotted names, e.g.
    ``{"mapper.init_min_tri_angle": 8.0}``)."""
    options = pycolmap.IncrementalPipelineOptions()
    defaults = {
        "min_model_size": 3,  # COLMAP's 10 drops small tours
        "ba_refine_focal_length": False,
        "ba_refine_principal_point": False,
        "ba_refine_extra_params": False,
        "mapper.abs_pose_refine_focal_length": False,
        "mapper.abs_pose_refine_extra_params": False,
        "mapper.init_max_forward_motion": 1.0,  # pinhole heuristic: off on the sphere
    }
    return _set_options(_set_options(options, defaults), overrides)


def global_options(overrides: Mapping[str, Any] | None = None) -> pycolmap.GlobalPipelineOptions:
    """``GlobalPipelineOptions`` with ERP defaults, then ``overrides`` (dotted names, e.g.
    ``{"mapper.ba_num_iterations": 5}``)."""
    options = pycolmap.GlobalPipelineOptions()
    defaults = {
        "min_model_size": 3,
        "mapper.bundle_adjustment.refine_focal_length": False,
        "mapper.bundle_adjustment.refine_principal_point": False,
        "mapper.bundle_adjustment.refine_extra_params": False,
        "mapper.global_positioning.use_gpu": False,  # the CPU wheel has no CUDA: avoid a warning per run
        "mapper.bundle_adjustment.ceres.use_gpu": False,
    }
    return _set_options(_set_options(options, defaults), overrides)


def mapper_options(mapper: str = "incremental", overrides: Mapping[str, Any] | None = None) -> Any:
    """The ERP options of ``mapper`` ("incremental" or "global") with ``overrides`` applied."""
    if mapper == "incremental":
        return incremental_options(overrides)
    if mapper == "global":
        return global_options(overrides)
    raise ValueError(f"unknown mapper {mapper!r}; choose one of {MAPPERS}")


def largest_model(models: Mapping[int, pycolmap.Reconstruction]) -> pycolmap.Reconstruction | None:
    """The model with the most registered images (then the most points), or None."""
    if not models:
        return None
    return max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))


def run_mapper(
    database_path: str | os.PathLike,
    image_dir: str | os.PathLike | None,
    output_dir: str | os.PathLike,
    mapper: str = "incremental",
    options: Any = None,
) -> pycolmap.Reconstruction | None:
    """Run COLMAP's ``incremental`` or ``global`` mapper on a database; return its largest model or None.

    ``options``: None (ERP defaults), a dict of dotted overrides of the ERP defaults (see
    :func:`incremental_options`, :func:`global_options`), or a ready pycolmap options object used as is.
    ``image_dir`` is only read for point colours; None (or a missing folder) gives uncoloured points.
    pycolmap writes every model it keeps to ``output_dir/<index>/`` (binary). A mapper error is logged and
    gives None.
    """
    if mapper not in MAPPERS:
        raise ValueError(f"unknown mapper {mapper!r}; choose one of {MAPPERS}")
    database_path = Path(database_path)
    if not database_path.is_file():
        raise FileNotFoundError(f"no database at {database_path}")
    if options is None or isinstance(options, Mapping):
        options = mapper_options(mapper, options)
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="edm_sfm_noimages_") as empty_dir:
        images = Path(image_dir) if image_dir is not None and Path(image_dir).is_dir() else Path(empty_dir)
        if image_dir is not None and images != Path(image_dir):
            log.warning("image folder %s does not exist: the points will have no colours", image_dir)
        run = pycolmap.incremental_mapping if mapper == "incremental" else pycolmap.global_mapping
        try:
            models = run(str(database_path), str(images), str(output_dir), options)
        except Exception as error:  # pycolmap raises ValueError / RuntimeError from failed checks
            log.error("%s mapper failed: %s", mapper, error)
            return None
    model = largest_model(models)
    if model is None:
        log.warning("%s mapper made no model from %s", mapper, database_path)
    return model


def registered_poses(reconstruction: pycolmap.Reconstruction) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Image name -> (R, t) cam_from_world of every registered image."""
    poses = {}
    for image in reconstruction.images.values():
        if image.has_pose:
            pose = image.cam_from_world()
            poses[image.name] = (pose.rotation.matrix(), np.asarray(pose.translation, dtype=np.float64))
    return poses


def camera_centers(reconstruction: pycolmap.Reconstruction) -> dict[str, np.ndarray]:
    """Image name -> camera centre (world) of every registered image."""
    return {
        image.name: np.asarray(image.projection_center(), dtype=np.float64)
        for image in reconstruction.images.values()
        if image.has_pose
    }


# --- output --------------------------------------------------------------------------------


def write_model(reconstruction: pycolmap.Reconstruction, out_dir: str | os.PathLike) -> Path:
    """Write ``out_dir/sparse/0/`` (binary: cameras, images, points3D, rigs, frames) and the same model as text
    in ``out_dir/sparse/0_text/`` (``sparse/0`` stays a clean binary model that every COLMAP tool reads).
    Returns the binary model's folder."""
    sparse = Path(out_dir) / "sparse"
    binary, text = sparse / "0", sparse / "0_text"
    binary.mkdir(parents=True, exist_ok=True)
    text.mkdir(parents=True, exist_ok=True)
    reconstruction.write_binary(str(binary))
    reconstruction.write_text(str(text))
    spaced = sorted(image.name for image in reconstruction.images.values() if any(c.isspace() for c in image.name))
    if spaced:  # images.txt ends each line with the name: a reader splits it at the space
        log.warning("%d image names hold spaces (e.g. %r), which COLMAP's text format cannot hold: read the binary "
                    "model %s, or rename the files", len(spaced), spaced[0], binary)
    return binary


def points_arrays(reconstruction: pycolmap.Reconstruction) -> tuple[np.ndarray, np.ndarray]:
    """float64 (N, 3) xyz and uint8 (N, 3) rgb of all points3D."""
    points = list(reconstruction.points3D.values())
    if not points:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)
    xyz = np.array([p.xyz for p in points], dtype=np.float64)
    rgb = np.array([p.color for p in points], dtype=np.uint8).reshape(-1, 3)
    return xyz, rgb


_PLY_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])


def write_ply(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray | None = None) -> Path:
    """Binary little-endian PLY (float32 x y z, uint8 red green blue), written atomically.

    Kept hand-written: 2-6x faster than open3d's ``write_point_cloud`` on 1e5-1e6 points, whose file holds doubles
    (1.8x the bytes), and pycolmap writes only a ``Reconstruction`` (``edm-sfm bench library --parts ply``,
    2026-12-17)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    rgb = np.zeros((len(xyz), 3), np.uint8) if rgb is None else np.asarray(rgb).reshape(-1, 3)
    if len(rgb) != len(xyz):
        raise ValueError("one colour per point")
    vertex = np.empty(len(xyz), dtype=_PLY_VERTEX)
    for i, name in enumerate("xyz"):
        vertex[name] = xyz[:, i]
    for i, name in enumerate(("red", "green", "blue")):
        vertex[name] = np.clip(rgb[:, i], 0, 255)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(xyz)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    with atomic_path(path) as tmp:
        tmp.write_bytes(header.encode("ascii") + vertex.tobytes())
    return path


def write_points_ply(reconstruction: pycolmap.Reconstruction, path: str | os.PathLike) -> Path:
    """The model's points3D as a coloured binary PLY, :func:`write_ply`'s format, by pycolmap's ``export_PLY``
    (atomic: temp file + ``os.replace``). (Replaced gathering the points in Python for :func:`write_ply`: the same
    file, 20x faster, ``edm-sfm bench library --parts ply``, 2026-12-17.)"""
    path = Path(path)
    with atomic_path(path) as tmp:
        reconstruction.export_PLY(str(tmp))
    return path
