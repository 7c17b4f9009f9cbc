"""The true poses of a rendered scene folder (the bundled sample's, ``data synth``'s) as files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edm_sfm.fileio import atomic_dir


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
