"""How well a map knows its own panoramas' poses: the covariance of every registered image's pose, for the
uncertainty of a pose localised against the map (:mod:`edm_sfm.sfm.localize`).

A query localised from a map's 3D points inherits the map's error near them: if that part of the map sits 1 cm
off, so does the query, however well its own inliers fit (their residuals cannot see it). The map's pose
covariance comes from COLMAP's bundle-adjustment covariance (``pycolmap.estimate_ba_covariance``: the Schur
complement of the reprojection problem over the model's points and poses, with the intrinsics fixed), scaled
by the model's own residual variance (its mean reprojection error is ``sigma * sqrt(pi / 2)`` for Gaussian
pixel noise). A bundle adjustment needs a gauge (here three points held fixed) and its covariances depend on
that choice; the one that matches how a map is compared with the world (the similarity that fits its camera
centres best) is that fit itself: the seven similarity directions are removed from the poses' joint
covariance as a least-squares fit of the centres would remove them, which no longer depends on a gauge of
seven constraints. Three fixed points are nine (their triangle's shape too), so the result still leans a little
on which three COLMAP picks: three other, random triplets changed the centre sigmas by at most 8 % on a
textureless 11-panorama tour map and by < 0.1 % on the bundled sample's (2026-12-17).

Covariances here are in each image's *world* tangent: the rotation vector ``rho`` of world_from_cam
(``R_wc <- exp([rho]x) R_wc``, radians) and the camera centre. COLMAP's bundle-adjustment covariance is in the
tangent of its parameter blocks: Ceres's quaternion manifold, ``q <- [cos|d|, sin|d| d/|d|] q``, a rotation by
``2 d``, and the translation added to. (Checked: only with the factor 2 does the centres' covariance follow a
similarity of the model; ``pycolmap.get_covariance_for_inverse`` leaves it out.)
"""

from __future__ import annotations

import logging

import numpy as np
import pycolmap

from ..geometry import skew

log = logging.getLogger(__name__)


def world_tangent(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """6x6 Jacobian from COLMAP's cam_from_world tangent (quaternion-manifold ``d``, translation) to (``rho``,
    centre): with ``R <- exp(2 [d]x) R`` and ``t <- t + dt``, ``rho = -2 R^T d`` and the centre ``-R^T t``
    moves by ``-2 R^T [t]x d - R^T dt``."""
    J = np.zeros((6, 6))
    J[:3, :3] = -2.0 * rotation.T
    J[3:, :3] = -2.0 * rotation.T @ skew(translation)
    J[3:, 3:] = -rotation.T
    return J


def similarity_gauge(centres: np.ndarray) -> np.ndarray:
    """(6n, 7) directions in which a similarity of the world moves the stacked (world rotation, centre) of
    ``n`` images: a shift (3), a turn about the centres' centroid (3) and a scaling about it (1)."""
    n = len(centres)
    local = centres - centres.mean(axis=0)
    G = np.zeros((n, 6, 7))
    G[:, 3:, :3] = np.eye(3)
    for axis in range(3):
        e = np.eye(3)[axis]
        G[:, :3, 3 + axis] = e
        G[:, 3:, 3 + axis] = np.cross(e, local)
    G[:, 3:, 6] = local
    return G.reshape(6 * n, 7)


def project_out(covariance: np.ndarray, gauge: np.ndarray, fitted: np.ndarray) -> np.ndarray:
    """``P covariance P^T`` with ``P = I - gauge K``, ``K`` the least-squares fit of the ``gauge`` directions to
    the rows ``fitted`` (a boolean mask) alone: what is left of an error after the similarity that best fits
    those components (the centres) is taken off everything."""
    K = np.zeros((gauge.shape[1], len(covariance)))
    K[:, fitted] = np.linalg.pinv(gauge[fitted])
    P = np.eye(len(covariance)) - gauge @ K
    return P @ covariance @ P.T


def pose_covariances(model: pycolmap.Reconstruction) -> dict[str, np.ndarray]:
    """Per registered image name, the 6x6 covariance of (world rotation, camera centre) in the model's units
    (the similarity gauge taken off as above, scaled by the residual variance); empty when the estimate fails
    (e.g. too few points)."""
    ids = sorted(image_id for image_id, image in model.images.items() if image.has_pose)
    if len(ids) < 3 or not model.points3D:
        return {}
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in ids:
        config.add_image(image_id)
    for camera_id in model.cameras:
        config.set_constant_cam_intrinsics(camera_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.THREE_POINTS)  # every pose keeps its six degrees of freedom
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(pycolmap.BundleAdjustmentOptions(), config, model)
    estimate = pycolmap.estimate_ba_covariance(
        pycolmap.BACovarianceOptions(params=pycolmap.BACovarianceOptionsParams.POSES), model, adjuster)
    if estimate is None:
        log.warning("the map's bundle-adjustment covariance could not be estimated")
        return {}
    n = len(ids)
    poses = [model.images[image_id].cam_from_world() for image_id in ids]
    jacobians = [world_tangent(pose.rotation.matrix(), np.asarray(pose.translation)) for pose in poses]
    full = np.zeros((6 * n, 6 * n))
    for a, id_a in enumerate(ids):
        for b in range(a, n):
            block = estimate.get_cam_cov_from_world(id_a) if b == a else \
                estimate.get_cam_cross_cov_from_world(id_a, ids[b])
            if block is None or block.shape != (6, 6):
                log.warning("the map's bundle-adjustment covariance lacks a pose block")
                return {}
            block = jacobians[a] @ block @ jacobians[b].T
            full[6 * a:6 * a + 6, 6 * b:6 * b + 6] = block
            full[6 * b:6 * b + 6, 6 * a:6 * a + 6] = block.T
    centres = np.array([np.asarray(pose.inverse().translation) for pose in poses])
    centre_rows = np.tile(np.r_[np.zeros(3, bool), np.ones(3, bool)], n)
    full = project_out(full, similarity_gauge(centres), centre_rows)
    sigma_px = model.compute_mean_reprojection_error() / np.sqrt(np.pi / 2)
    return {model.images[image_id].name: full[6 * k:6 * k + 6, 6 * k:6 * k + 6] * sigma_px ** 2
            for k, image_id in enumerate(ids)}
