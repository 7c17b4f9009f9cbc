"""The gtsam mapper's result as a ``pycolmap.Reconstruction`` (the database's EQUIRECTANGULAR cameras, trivial rigs
and frames, points with tracks and colours), and the mean angular error of a model's observations."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pycolmap

from edm_sfm import sphere
from edm_sfm.colmap.database import ErpDatabase
from edm_sfm.sfm.tracks import Poses, Tracks


def build_reconstruction(database_path: str | os.PathLike, poses: Poses, tracks: Tracks,
                         image_dir: str | os.PathLike | None = None) -> pycolmap.Reconstruction:
    """A pycolmap model with the database's cameras (EQUIRECTANGULAR) and image ids, every keypoint as a
    point2D, the posed images, and the valid tracks as points3D (coloured from ``image_dir`` if given)."""
    rec = pycolmap.Reconstruction()
    with ErpDatabase(database_path) as db:
        cameras = {int(c.camera_id): c for c in db.db.read_all_cameras()}
        images = {int(im.image_id): im for im in db.db.read_all_images()}
        used_cameras = {int(images[i].camera_id) for i in poses}
        for camera_id in sorted(used_cameras):
            rec.add_camera_with_trivial_rig(cameras[camera_id])
        for i in sorted(poses):
            R, t = poses[i]
            image = pycolmap.Image(name=images[i].name, keypoints=db.keypoints(i).astype(np.float64),
                                   camera_id=images[i].camera_id, image_id=i)
            rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
    used = tracks.used()
    order = np.flatnonzero(used)
    starts = np.searchsorted(tracks.track[order], np.arange(tracks.num_tracks + 1))
    for p in np.flatnonzero(tracks.valid_tracks()):
        obs = order[starts[p]:starts[p + 1]]
        elements = [pycolmap.TrackElement(int(tracks.image[k]), int(tracks.keypoint[k])) for k in obs]
        rec.add_point3D(tracks.points[p], pycolmap.Track(elements), np.zeros(3, np.uint8))
    if image_dir is not None and Path(image_dir).is_dir():
        rec.extract_colors_for_all_images(str(image_dir))
    rec.update_point_3d_errors()
    return rec


def mean_angular_error_deg(reconstruction: pycolmap.Reconstruction) -> float:
    """Mean angle (degrees) between each observation's ray and the direction to its point3D."""
    errors = []
    for image in reconstruction.images.values():
        if not image.has_pose:
            continue
        cam = reconstruction.cameras[image.camera_id]
        pose = image.cam_from_world()
        obs = [(p2.xy, reconstruction.points3D[p2.point3D_id].xyz) for p2 in image.points2D if p2.has_point3D()]
        if not obs:
            continue
        uv = np.array([o[0] for o in obs])
        xyz = np.array([o[1] for o in obs])
        cam_pts = xyz @ np.asarray(pose.rotation.matrix()).T + np.asarray(pose.translation)
        rays = sphere.pixel_to_bearing(uv, cam.width, cam.height)
        errors.append(np.degrees(sphere.angle_between(rays, cam_pts)))
    return float(np.mean(np.concatenate(errors))) if errors else float("nan")
