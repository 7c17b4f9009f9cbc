"""``edm-sfm localize --add``: the localised queries registered into a copy of the map.

Each query joins with its pose and two kinds of observations:

- its 2D-3D inliers, as observations of the map's points;
- new points from the rest of its verified matches (inliers of a verified pair whose map end observes no
  point): one query pixel and the map pixels it was matched with in each verified map panorama make a track,
  triangulated from their rays and kept when every ray agrees within the map's two-view threshold and the rays
  meet at ``min_angle_deg`` or more (the gtsam mapper's own gate). A map pixel that is not yet one of its image's
  keypoints becomes one (the model is rebuilt with the extra keypoints after each image's own, so the old
  indices, ids and tracks stay as they were). A map keypoint goes to one point only: a later query matched
  with it observes that point.

A bundle adjustment then refines the new poses and every point while the map's own poses stay fixed (COLMAP's
bundle adjuster, the old frames constant, a Cauchy loss), and new points whose rays disagree by more than the
threshold after it are dropped. The result is written atomically as a new model, ``MAP/localize/sparse/0``;
the map's own model is not touched.

Measured (2026-12-17; a 30-panorama textureless test tour at 1024x512, SIFT, one panorama left out and added
back): 280 new points; their distance from the query has a median relative error of 1.5 % against the
rendered depth (16 % of them above 5 %), as good as the map's own two-view points (1.7 %, 20 %).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pycolmap
from scipy.spatial import cKDTree

from .. import sphere
from ..colmap.mapping import write_model
from ..errors import InputError
from ..fileio import atomic_dir
from ..geometry.poses import camera_center
from ..geometry.triangulation import triangulate_rays, triangulation_angle_deg


@dataclass
class UpdateOptions:
    snap_px: float = 1.0  # a match's map end is a keypoint when within this distance (full-size pixels)
    min_angle_deg: float = 1.0  # the widest angle between a new point's rays (the gtsam mapper's min_tri_angle_deg)


def _key(pixel) -> tuple[float, float]:
    return round(float(pixel[0]), 1), round(float(pixel[1]), 1)


def _ray(R: np.ndarray, t: np.ndarray, size: tuple[int, int], pixel) -> tuple[np.ndarray, np.ndarray]:
    """(centre, world direction) of a pixel of an ERP camera with pose ``cam_from_world = (R, t)``."""
    bearing = sphere.pixel_to_bearing(np.asarray(pixel, np.float64).reshape(1, 2), *size)[0]
    return camera_center(R, t), R.T @ bearing


def _errors_deg(point: np.ndarray, rays: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    return np.degrees([sphere.angle_between(point - c, d) for c, d in rays])


@dataclass
class _MapImage:
    """A map panorama's pose, size, keypoints (a KD-tree), and the keypoints that will be added to it."""

    image_id: int
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]
    xy: np.ndarray
    observes: np.ndarray  # bool per keypoint: it observes a point of the map
    tree: cKDTree | None
    extra: dict[tuple[float, float], int] = field(default_factory=dict)  # pixel key -> new keypoint index

    def keypoint(self, pixel: np.ndarray, snap_px: float) -> object:
        """A key naming the keypoint at ``pixel``: an existing index, or a new pixel key; None where that keypoint
        observes a map point."""
        if self.tree is not None:
            distance, index = self.tree.query(pixel, distance_upper_bound=snap_px)
            if np.isfinite(distance):
                return None if self.observes[index] else int(index)
        return _key(pixel)

    def index(self, key: object) -> int:
        """The keypoint index of a key, adding the keypoint when it is a new pixel."""
        if isinstance(key, int):
            return key
        return self.extra.setdefault(key, len(self.xy) + len(self.extra))


@dataclass
class _NewPoint:
    xyz: np.ndarray
    elements: list[tuple[str, object]]  # (image name, keypoint key or query point2D index)


def _map_images(model: pycolmap.Reconstruction) -> dict[str, _MapImage]:
    images = {}
    for image in model.images.values():
        if not image.has_pose:
            continue
        camera = model.cameras[image.camera_id]
        xy = np.array([p.xy for p in image.points2D], np.float64).reshape(-1, 2)
        observes = np.array([p.has_point3D() for p in image.points2D], bool)
        pose = image.cam_from_world()
        images[image.name] = _MapImage(int(image.image_id), np.asarray(pose.rotation.matrix()),
                                       np.asarray(pose.translation), (int(camera.width), int(camera.height)), xy,
                                       observes, cKDTree(xy) if len(xy) else None)
    return images


def _query_points(reg: dict, images: dict[str, _MapImage], claimed: dict[tuple[str, object], int],
                  points: list[_NewPoint], options: UpdateOptions) -> list[np.ndarray]:
    """Add ``reg``'s new points to ``points`` (and its observations of earlier queries' new points); returns the
    query's extra keypoints (its point2D indices follow its 2D-3D pixels)."""
    R, t = reg["pose"]
    taken = {_key(p) for p in reg["pixels"]}
    tracks: dict[tuple[float, float], list[tuple[str, object]]] = {}
    for name, query_pixels, map_pixels in reg.get("new_matches", ()):
        if name not in images:
            continue
        for q, m in zip(np.asarray(query_pixels), np.asarray(map_pixels)):
            key = images[name].keypoint(m, options.snap_px)
            elements = tracks.setdefault(_key(q), [])
            if key is not None and _key(q) not in taken and all(n != name for n, _ in elements):
                elements.append((name, key))
    extra = []
    for q, elements in tracks.items():
        if not elements:
            continue
        query_ray = _ray(R, t, reg["size"], q)
        element = (reg["name"], len(reg["pixels"]) + len(extra))
        owner = next((claimed[e] for e in elements if e in claimed), None)
        if owner is not None:  # a keypoint an earlier query's point holds: observe that point (once)
            seen = any(n == reg["name"] for n, _ in points[owner].elements)
            if not seen and _errors_deg(points[owner].xyz, [query_ray]).max() <= reg["max_error_deg"]:
                points[owner].elements.append(element)
                extra.append(np.asarray(q, np.float64))
            continue
        rays = [query_ray] + [_ray(images[n].R, images[n].t, images[n].size,
                                   images[n].xy[k] if isinstance(k, int) else k) for n, k in elements]
        centres = np.array([c for c, _ in rays])
        xyz = triangulate_rays(centres, np.array([d for _, d in rays]))
        if (not np.isfinite(xyz).all() or _errors_deg(xyz, rays).max() > reg["max_error_deg"]
                or triangulation_angle_deg(xyz, centres) < options.min_angle_deg):
            continue
        for e in elements:
            claimed[e] = len(points)
        points.append(_NewPoint(xyz, [element, *elements]))
        extra.append(np.asarray(q, np.float64))
    return extra


def _rebuilt(model: pycolmap.Reconstruction, images: dict[str, _MapImage]) -> pycolmap.Reconstruction:
    """A copy of ``model`` whose registered images hold their extra keypoints after their own (same ids, poses,
    points and tracks): a COLMAP image takes no new keypoints once in a model."""
    if any(rig.num_sensors() > 1 for rig in model.rigs.values()):
        raise InputError("--add: the map has multi-camera rigs; only single-camera panorama frames can be extended")
    rebuilt = pycolmap.Reconstruction()
    for camera in model.cameras.values():
        rebuilt.add_camera_with_trivial_rig(camera)
    for image in model.images.values():
        if not image.has_pose:
            continue
        extra = [np.asarray(k, np.float64) for k in images[image.name].extra]
        points2D = [pycolmap.Point2D(p.xy) for p in image.points2D] + [pycolmap.Point2D(xy) for xy in extra]
        rebuilt.add_image_with_trivial_frame(
            pycolmap.Image(name=image.name, points2D=points2D, camera_id=image.camera_id, image_id=image.image_id),
            image.cam_from_world())
    for point_id, point in model.points3D.items():
        rebuilt.add_point3D_with_id(point_id, point)
    return rebuilt


def _camera(model: pycolmap.Reconstruction, width: int, height: int) -> int:
    """The id of the model's EQUIRECTANGULAR camera of this size, added (with a trivial rig) when missing."""
    for camera in model.cameras.values():
        if camera.model == pycolmap.CameraModelId.EQUIRECTANGULAR and (camera.width, camera.height) == (width, height):
            return int(camera.camera_id)
    camera_id = max(model.cameras, default=0) + 1
    model.add_camera_with_trivial_rig(pycolmap.Camera.create_from_model_id(
        camera_id, pycolmap.CameraModelId.EQUIRECTANGULAR, 0, width, height))
    return camera_id


def _adjust(model: pycolmap.Reconstruction, old_frames: list[int]) -> None:
    """Bundle adjustment of everything but the map's own poses (and the intrinsics)."""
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


def _disagreeing(model: pycolmap.Reconstruction, point_ids: list[int], max_error_deg: float) -> list[int]:
    """The points whose rays disagree by more than ``max_error_deg`` (after the adjustment)."""
    bad = []
    for point_id in point_ids:
        point = model.points3D[point_id]
        rays = []
        for e in point.track.elements:
            image = model.images[e.image_id]
            camera = model.cameras[image.camera_id]
            pose = image.cam_from_world()
            rays.append(_ray(np.asarray(pose.rotation.matrix()), np.asarray(pose.translation),
                             (camera.width, camera.height), image.points2D[e.point2D_idx].xy))
        if _errors_deg(point.xyz, rays).max() > max_error_deg:
            bad.append(point_id)
    return bad


def add_queries(model_dir: Path, registrations: list[dict], out_dir: Path, options: UpdateOptions | None = None
                ) -> dict:
    """Register ``registrations`` (per localised query: ``name``, ``path``, ``size`` (w, h), ``pose`` (R, t),
    ``pixels`` and ``point_ids`` of its 2D-3D inliers, one pixel per point, ``new_matches`` (map panorama name,
    query pixels, map pixels) and ``max_error_deg``) into a copy of the model in ``model_dir``; writes
    ``out_dir/sparse/0``. Returns counts."""
    options = options or UpdateOptions()
    model = pycolmap.Reconstruction(str(model_dir))
    images = _map_images(model)
    registrations = [reg for reg in registrations if reg["name"] not in images]  # not those already in the map
    claimed: dict[tuple[str, object], int] = {}
    points: list[_NewPoint] = []
    extras = [_query_points(reg, images, claimed, points, options) for reg in registrations]
    for point in points:  # map keys -> keypoint indices (new keypoints get theirs)
        point.elements = [(n, images[n].index(k) if n in images else k) for n, k in point.elements]
    updated = _rebuilt(model, images)
    old_frames = [int(f) for f in updated.reg_frame_ids()]
    ids, observations = {name: image.image_id for name, image in images.items()}, 0
    for reg, extra in zip(registrations, extras):
        R, t = reg["pose"]
        image_id = ids[reg["name"]] = max(updated.images, default=0) + 1
        pixels = [np.asarray(p, np.float64) for p in reg["pixels"]] + extra
        image = pycolmap.Image(name=reg["name"], points2D=[pycolmap.Point2D(p) for p in pixels],
                               camera_id=_camera(updated, *reg["size"]), image_id=image_id)
        updated.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
        for k, point_id in enumerate(reg["point_ids"]):
            if int(point_id) in updated.points3D:
                updated.add_observation(int(point_id), pycolmap.TrackElement(image_id, k))
                observations += 1
    new_ids = [int(updated.add_point3D(p.xyz, pycolmap.Track([pycolmap.TrackElement(ids[n], k) for n, k in p.elements]),
                                       np.zeros(3, np.uint8))) for p in points]
    dropped = []
    if registrations:
        _adjust(updated, old_frames)
        dropped = _disagreeing(updated, new_ids, max(reg["max_error_deg"] for reg in registrations))
        for point_id in dropped:
            updated.delete_point3D(point_id)
        for reg in registrations:
            if "path" in reg:  # colours of the new points (black until now) from the query
                updated.extract_colors_for_image(ids[reg["name"]], str(Path(reg["path"]).parent))
    target = out_dir / "sparse"
    with atomic_dir(target) as tmp:
        write_model(updated, tmp)
        for part in (tmp / "sparse").iterdir():
            part.rename(tmp / part.name)
        (tmp / "sparse").rmdir()
    return {"added": len(registrations), "observations": observations, "new_points": len(new_ids) - len(dropped),
            "new_points_dropped": len(dropped), "model": str(target / "0")}
