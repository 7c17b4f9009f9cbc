"""The true poses of a rendered scene folder as files: ``poses.json`` (the bundled sample, rotation pairs of real
panoramas) and a COLMAP model (the sample's ``sparse_gt/``, ``data synth``'s ``sparse/``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from edm_sfm.data.mesh import WORLD_FRAME
from edm_sfm.errors import InputError
from edm_sfm.fileio import atomic_dir

SCENE_EXTENT = "diagonal of the axis-aligned bounding box of the room, metres"


def poses_document(names: list[str], poses: list[tuple[np.ndarray, np.ndarray]], width: int, height: int,
                   scene_extent: float, seed: int) -> dict:
    """The content of ``poses.json``."""
    return {
        "world_frame": WORLD_FRAME,
        "scene_extent": scene_extent,
        "scene_extent_definition": SCENE_EXTENT,
        "seed": seed,
        "images": {name: {"cam_from_world": {"rotation": R.tolist(), "translation": t.tolist()},
                          "width": width, "height": height}
                   for name, (R, t) in zip(names, poses)},
    }


def load_poses(scene_dir: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The true poses of a scene folder, {image name: (R (3, 3), t (3,))} cam_from_world: its ``poses.json`` (the
    sample, rotation scenes) or its ``sparse/`` COLMAP model (``data synth`` scenes); InputError if it has
    neither."""
    if (Path(scene_dir) / "poses.json").exists():
        return read_poses_json(scene_dir)
    if (Path(scene_dir) / "sparse").is_dir():
        return read_model_poses(Path(scene_dir) / "sparse")
    raise InputError(f"{scene_dir}: no poses.json or sparse/ model with the true poses")


def read_poses_json(out_dir: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``poses.json`` of a sample folder -> {image name: (R (3, 3), t (3,))}, cam_from_world."""
    doc = json.loads((Path(out_dir) / "poses.json").read_text())
    return {name: (np.array(e["cam_from_world"]["rotation"], np.float64),
                   np.array(e["cam_from_world"]["translation"], np.float64))
            for name, e in doc["images"].items()}


def read_model_poses(model_dir: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{image name: (R, t)} cam_from_world of the registered images of a COLMAP model folder."""
    import pycolmap

    out = {}
    for image in pycolmap.Reconstruction(str(model_dir)).images.values():
        if image.has_pose:
            m = image.cam_from_world().matrix()
            out[image.name] = (np.array(m[:, :3]), np.array(m[:, 3]))
    return out


def write_gt_model(path: str | Path, names: list[str], poses: list[tuple[np.ndarray, np.ndarray]],
                   width: int, height: int, staging: str | Path | None = None) -> None:
    """A COLMAP model (one EQUIRECTANGULAR camera, trivial rigs and frames, images; no points) of the true
    cam_from_world poses, written atomically into the folder ``path`` (see :func:`edm_sfm.fileio.atomic_dir`)."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(
        pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.EQUIRECTANGULAR, 0, width, height))
    for image_id, (name, (R, t)) in enumerate(zip(names, poses), start=1):
        image = pycolmap.Image(name=name, camera_id=1, image_id=image_id)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
    with atomic_dir(path, staging) as tmp:
        rec.write(str(tmp))
