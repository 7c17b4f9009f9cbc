"""Bundle adjustment on bearings: GTSAM ``GeneralSFMFactorSphericalCamera`` (residual on the unit sphere, so
no ERP stretching near the poles and no z > 0 assumption), a robust loss, the first camera fixed.

Noise model: keypoints (SIFT's, or EDM's quantised warp) live on the ERP pixel grid, so by default each
observation's noise is isotropic in ERP *pixels*; on the sphere that is an ellipse, σ north-south = σ and
σ east-west = σ cos(latitude), expressed in the tangent basis GTSAM uses for that bearing (``Unit3.basis``).
This is the maximum-likelihood weighting for pixel noise (what COLMAP's pixel BA assumes), without COLMAP's
stretching of residuals near the poles. ``noise="angular"`` weights every observation alike on the sphere.

Gauge: the first camera's pose is held by a prior and the distance from it to the farthest camera by a range
constraint, so the normal equations are determinate (left to Levenberg-Marquardt's damping, the free scale made
every iteration's first solves fail: 1.5x the time on 100 panoramas). The mapper sets the metric scale afterwards.

Loss: Huber suits Gaussian keypoint noise, Cauchy the heavy-tailed, structured errors of real matches;
:func:`heavy_tail_fraction` of :func:`residual_sigmas` tells them apart (the mapper's choice).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from edm_sfm import sphere
from edm_sfm.geometry.poses import camera_center, pose_from_center
from edm_sfm.sfm.tracks import Poses, Tracks, points_in_cameras


@dataclass
class BundleOptions:
    sigma_deg: float = 0.1  # noise of one observation: north-south (and at the equator), in degrees
    noise: str = "pixel"  # "pixel" (isotropic in ERP pixels) | "angular" (isotropic on the sphere)
    loss: str = "huber"  # "huber" | "cauchy" | "none"
    loss_scale: float = 2.0  # in sigmas
    max_iterations: int = 50
    relative_error_tol: float = 1e-4  # 1e-5: one more LM iteration for the same poses (within 1 % on bench sfm)


MIN_COS_LATITUDE = 0.1  # east-west sigma floor near the poles (beyond ~84° of latitude)


def pixel_noise_covariances(bearings: np.ndarray, sigma: float) -> np.ndarray:
    """(K, 2, 2) covariances, in each bearing's ``Unit3.basis()``, of noise isotropic in ERP pixels with
    ``sigma`` radians per pixel: σ² (cos²φ e eᵀ + n nᵀ) with e, n the east and south unit tangents."""
    x, y, z = bearings.T
    cos_lat = np.sqrt(x * x + z * z)
    safe = np.where(cos_lat > 1e-12, cos_lat, 1.0)
    east = np.stack([z / safe, np.zeros_like(x), -x / safe], axis=1)
    east[cos_lat <= 1e-12] = (1.0, 0.0, 0.0)
    south = np.cross(bearings, east)  # completes (east, south, bearing); y is down, so this is the +φ direction
    c2 = np.maximum(cos_lat, MIN_COS_LATITUDE) ** 2
    cov3 = sigma ** 2 * (c2[:, None, None] * east[:, :, None] * east[:, None, :]
                         + south[:, :, None] * south[:, None, :])
    basis = np.stack([gtsam.Unit3(b).basis() for b in bearings])  # (K, 3, 2)
    return np.einsum("kai,kab,kbj->kij", basis, cov3, basis)


def _robust(options: BundleOptions, base):
    if options.loss == "none":
        return base
    kernels = {"huber": gtsam.noiseModel.mEstimator.Huber, "cauchy": gtsam.noiseModel.mEstimator.Cauchy}
    return gtsam.noiseModel.Robust.Create(kernels[options.loss].Create(options.loss_scale), base)


def observation_noise(bearings: np.ndarray, options: BundleOptions) -> list:
    """One GTSAM noise model per observation (the same object for all with ``noise="angular"``)."""
    sigma = math.radians(options.sigma_deg)
    if options.noise == "angular":
        return [_robust(options, gtsam.noiseModel.Isotropic.Sigma(2, sigma))] * len(bearings)
    if options.noise != "pixel":
        raise ValueError(f"unknown noise model {options.noise!r} (pixel or angular)")
    return [_robust(options, gtsam.noiseModel.Gaussian.Covariance(c))
            for c in pixel_noise_covariances(bearings, sigma)]


def residual_sigmas(tracks: Tracks, poses: Poses, options: BundleOptions,
                    selection: np.ndarray | None = None) -> np.ndarray:
    """Whitened residual norms, in sigmas of ``options``' noise model, of the used observations (of the
    ``selection`` tracks): longitude and latitude differences, the longitude one scaled to the model's east-west
    sigma (pixel noise: σ max(cos φ, 0.1) / cos φ in longitude; angular noise: σ / cos φ)."""
    used = tracks.used() if selection is None else tracks.used() & selection[tracks.track]
    rows = np.flatnonzero(used)
    theta, phi = sphere.bearing_to_angles(tracks.bearing[rows])
    theta_hat, phi_hat = sphere.bearing_to_angles(points_in_cameras(tracks, poses, rows))
    cos_lat = np.cos(phi)
    east_scale = np.maximum(cos_lat, MIN_COS_LATITUDE) if options.noise == "pixel" else np.ones_like(cos_lat)
    east = sphere.wrap_difference(theta_hat - theta, 2 * math.pi) * cos_lat / east_scale
    return np.hypot(east, phi_hat - phi) / math.radians(options.sigma_deg)


HEAVY_TAIL_MULTIPLE = 4.0  # a residual beyond 4x the median ...
HEAVY_TAIL_FRACTION = 0.005  # ... in more than 0.5 % of observations: heavy-tailed


def heavy_tail_fraction(residuals: np.ndarray) -> float:
    """Fraction of residual norms beyond :data:`HEAVY_TAIL_MULTIPLE` times their median: 2^-16 (0.002 %) for 2-D
    Gaussian noise (Rayleigh norms); after the mapper's first BA round at most 0.2 % on bench sfm's scenes and
    5-16 % with SIFT's and EDM's matches on rendered walk-throughs (measured in the notes of issue 5)."""
    if len(residuals) == 0:
        return 0.0
    return float(np.mean(residuals > HEAVY_TAIL_MULTIPLE * np.median(residuals)))


def _camera_key(image_id: int) -> int:
    return gtsam.symbol("c", image_id)


def _point_key(track: int) -> int:
    return gtsam.symbol("p", track)


def _points_first(points: np.ndarray, images: set[int]) -> gtsam.Ordering:
    """Eliminate every point before the cameras (the Schur-complement order of bundle adjustment): about twice
    as fast as COLAMD on 100 panoramas (final BA 41 s -> 22 s, same result)."""
    ordering = gtsam.Ordering()
    for p in points:
        ordering.push_back(_point_key(int(p)))
    for i in sorted(images):
        ordering.push_back(_camera_key(i))
    return ordering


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


def scale_gauge(values: gtsam.Values, fixed: int, other: int) -> gtsam.CustomFactor:
    """A factor that holds the distance between the centres of cameras ``fixed`` and ``other`` at its value in
    ``values`` (the seventh gauge freedom; ``fixed``'s own pose is held by a prior)."""
    origin = values.atSphericalCamera(_camera_key(fixed)).pose().translation()
    key = _camera_key(other)
    length = float(np.linalg.norm(values.atSphericalCamera(key).pose().translation() - origin))

    def error(_factor, v: gtsam.Values, jacobians) -> np.ndarray:
        pose = v.atSphericalCamera(key).pose()
        offset = pose.translation() - origin
        distance = float(np.linalg.norm(offset))
        if jacobians is not None:  # Pose3 tangent (rotation, translation in the camera frame): dt = R dv
            jacobians[0] = np.concatenate([np.zeros(3), offset / distance @ pose.rotation().matrix()])[None, :]
        return np.array([distance - length])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, 1e-6 * length), [key], error)


def bundle_adjust(tracks: Tracks, poses: Poses, fixed: int, options: BundleOptions | None = None,
                  selection: np.ndarray | None = None) -> tuple[Poses, dict]:
    """Refine poses (cam_from_world) and ``tracks.points`` (in place) on the used observations of the
    ``selection`` tracks (bool, T; default all).

    ``fixed`` is the image whose pose is held, and the distance from it to the farthest camera (the gauge).
    Returns the new poses and LM statistics.
    """
    options = options or BundleOptions()
    used = tracks.used()
    if selection is not None:
        used &= selection[tracks.track]
    used = np.flatnonzero(used)
    factors = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    images = set(tracks.image[used].tolist()) | {fixed}
    for i in images:
        R, t = poses[i]
        values.insert(_camera_key(i), gtsam.SphericalCamera(gtsam.Pose3(gtsam.Rot3(R.T), camera_center(R, t))))
    points = np.unique(tracks.track[used])
    for p in points:
        values.insert(_point_key(int(p)), tracks.points[p])
    for k, noise in zip(used, observation_noise(tracks.bearing[used], options)):
        factors.add(gtsam.GeneralSFMFactorSphericalCamera(
            gtsam.Unit3(tracks.bearing[k]), noise, _camera_key(int(tracks.image[k])), _point_key(int(tracks.track[k]))))
    factors.add(gtsam.PriorFactorSphericalCamera(_camera_key(fixed), values.atSphericalCamera(_camera_key(fixed)),
                                                 gtsam.noiseModel.Isotropic.Sigma(6, 1e-8)))
    centre = {i: camera_center(*poses[i]) for i in images}
    distance = {i: float(np.linalg.norm(c - centre[fixed])) for i, c in centre.items()}
    farthest = max(distance, key=distance.get)
    if distance[farthest] > 1e-9:  # else every camera sits on the fixed one: no scale to hold
        factors.add(scale_gauge(values, fixed, farthest))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(options.max_iterations)
    params.setRelativeErrorTol(options.relative_error_tol)
    params.setLinearSolverType("MULTIFRONTAL_CHOLESKY")
    params.setOrdering(_points_first(points, images))
    optimizer = gtsam.LevenbergMarquardtOptimizer(factors, values, params)
    initial_error = factors.error(values)
    result = optimizer.optimize()
    out = dict(poses)
    for i in images:
        pose = result.atSphericalCamera(_camera_key(i)).pose()
        out[i] = pose_from_center(pose.rotation().matrix().T, np.asarray(pose.translation()))
    for p in points:
        tracks.points[p] = result.atPoint3(_point_key(int(p)))
    return out, {"observations": len(used), "points": len(points), "iterations": optimizer.iterations(),
                 "initial_error": float(initial_error), "final_error": float(factors.error(result))}
