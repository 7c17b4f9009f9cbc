"""Bundle adjustment on bearings: GTSAM ``GeneralSFMFactorSphericalCamera`` (residual on the unit sphere, so
no ERP stretching near the poles and no z > 0 assumption), a robust loss, the first camera fixed.

The scale gauge is left to Levenberg-Marquardt's damping; the mapper fixes the scale afterwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from edm_sfm.sfm.tracks import Poses, Tracks


@dataclass
class BundleOptions:
    sigma_deg: float = 0.1  # angular noise of one observation
    loss: str = "huber"  # "huber" | "cauchy" | "none"
    loss_scale: float = 2.0  # in sigmas
    max_iterations: int = 50
    relative_error_tol: float = 1e-5


def _noise(options: BundleOptions):
    base = gtsam.noiseModel.Isotropic.Sigma(2, math.radians(options.sigma_deg))
    if options.loss == "none":
        return base
    kernels = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}
    return gtsam.noiseModel.Robust.Create(kernels[options.loss].Create(options.loss_scale), base)


def _camera_key(image_id: int) -> int:
    return gtsam.symbol("c", image_id)


def _point_key(track: int) -> int:
    return gtsam.symbol("p", track)


def select_tracks(tracks: Tracks, per_image: int = 200) -> np.ndarray:
    """Tracks (bool, T) for bundle adjustment: in every image, the ``per_image`` longest of its valid tracks
    (ties broken by track id), so every image keeps its constraints while long tracks are shared."""
    used = np.flatnonzero(tracks.used())
    length = tracks.lengths()
    image, track = tracks.image[used], tracks.track[used]
    order = np.lexsort((track, -length[track], image))
    image, track = image[order], track[order]
    rank = np.arange(len(image)) - np.searchsorted(image, image)
    selected = np.zeros(tracks.num_tracks, bool)
    selected[track[rank < per_image]] = True
    return selected


def bundle_adjust(tracks: Tracks, poses: Poses, fixed: int, options: BundleOptions | None = None,
                  selection: np.ndarray | None = None) -> tuple[Poses, dict]:
    """Refine poses (cam_from_world) and ``tracks.points`` (in place) on the used observations of the
    ``selection`` tracks (bool, T; default all).

    ``fixed`` is the image whose pose is held (the gauge). Returns the new poses and LM statistics.
    """
    options = options or BundleOptions()
    noise = _noise(options)
    used = tracks.used()
    if selection is not None:
        used &= selection[tracks.track]
    used = np.flatnonzero(used)
    factors = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    images = set(tracks.image[used].tolist()) | {fixed}
    for i in images:
        R, t = poses[i]
        values.insert(_camera_key(i), gtsam.SphericalCamera(gtsam.Pose3(gtsam.Rot3(R.T), -R.T @ t)))
    points = np.unique(tracks.track[used])
    for p in points:
        values.insert(_point_key(int(p)), tracks.points[p])
    for k in used:
        factors.add(gtsam.GeneralSFMFactorSphericalCamera(
            gtsam.Unit3(tracks.bearing[k]), noise, _camera_key(int(tracks.image[k])), _point_key(int(tracks.track[k]))))
    factors.add(gtsam.PriorFactorSphericalCamera(_camera_key(fixed), values.atSphericalCamera(_camera_key(fixed)),
                                                 gtsam.noiseModel.Isotropic.Sigma(6, 1e-8)))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(options.max_iterations)
    params.setRelativeErrorTol(options.relative_error_tol)
    params.setLinearSolverType("MULTIFRONTAL_CHOLESKY")
    optimizer = gtsam.LevenbergMarquardtOptimizer(factors, values, params)
    initial_error = factors.error(values)
    result = optimizer.optimize()
    out = dict(poses)
    for i in images:
        pose = result.atSphericalCamera(_camera_key(i)).pose()
        R = pose.rotation().matrix().T
        out[i] = (R, -R @ np.asarray(pose.translation()))
    for p in points:
        tracks.points[p] = result.atPoint3(_point_key(int(p)))
    return out, {"observations": len(used), "points": len(points), "iterations": optimizer.iterations(),
                 "initial_error": float(initial_error), "final_error": float(factors.error(result))}
