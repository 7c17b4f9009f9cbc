"""``edm-sfm localize --add``: the localised queries registered into a copy of the map.

Each query joins with its pose and its 2D-3D inliers as observations of the map's points; a bundle adjustment
then refines the new poses and every point while the map's own poses stay fixed (COLMAP's bundle adjuster, the
old frames constant, a Cauchy loss). The result is written as a new model, ``MAP/localize/sparse/0``; the
map's own model is not touched. Not yet: new points from a query's matches with map keypoints that observe
none (a COLMAP image takes no new keypoints once in a model: the map images would have to be rebuilt).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pycolmap

from ..colmap.mapping import write_model


def _camera(model: pycolmap.Reconstruction, width: int, height: int) -> int:
    """The id of the model's EQUIRECTANGULAR camera of this size, added (with a trivial rig) when missing."""
    for camera in model.cameras.values():
        if camera.model == pycolmap.CameraModelId.EQUIRECTANGULAR and (camera.width, camera.height) == (width, height):
            return int(camera.camera_id)
    camera_id = max(model.cameras, default=0) + 1
    model.add_camera_with_trivial_rig(pycolmap.Camera.create_from_model_id(
        camera_id, pycolmap.CameraModelId.EQUIRECTANGULAR, 0, width, height))
    return camera_id


def add_queries(model_dir: Path, registrations: list[dict], out_dir: Path) -> dict:
    """Register ``registrations`` (per localised query: ``name``, ``size`` (w, h), ``pose`` (R, t), ``pixels``
    and ``point_ids`` of its 2D-3D inliers, one pixel per point) into a copy of the model in ``model_dir``;
    writes ``out_dir/sparse/0``. Returns counts."""
    model = pycolmap.Reconstruction(str(model_dir))
    old_frames = [int(f) for f in model.reg_frame_ids()]
    by_name = {image.name: image for image in model.images.values()}
    added, observations = [], 0
    for reg in registrations:
        if reg["name"] in by_name:
            continue  # already in the map
        R, t = reg["pose"]
        image_id = max(model.images, default=0) + 1
        points2D = [pycolmap.Point2D(np.asarray(p, np.float64)) for p in reg["pixels"]]
        image = pycolmap.Image(name=reg["name"], points2D=points2D, camera_id=_camera(model, *reg["size"]),
                               image_id=image_id)
        model.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
        for k, point_id in enumerate(reg["point_ids"]):
            if int(point_id) in model.points3D:
                model.add_observation(int(point_id), pycolmap.TrackElement(image_id, k))
                observations += 1
        added.append(image_id)
    if added:
        config = pycolmap.BundleAdjustmentConfig()
        for image in model.images.values():
            if image.has_pose:
                config.add_image(image.image_id)
                config.set_constant_cam_intrinsics(image.camera_id)
        for frame_id in old_frames:
            config.set_constant_rig_from_world_pose(frame_id)
        options = pycolmap.BundleAdjustmentOptions()
        options.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
        pycolmap.create_default_bundle_adjuster(options, config, model).solve()
    tmp = Path(tempfile.mkdtemp(prefix=".sparse-", dir=out_dir))
    write_model(model, tmp)
    target = out_dir / "sparse"
    if target.exists():
        shutil.rmtree(target)
    (tmp / "sparse").rename(target)
    shutil.rmtree(tmp)
    return {"added": len(added), "observations": observations, "model": str(target / "0")}
