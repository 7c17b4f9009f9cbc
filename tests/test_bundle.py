"""Bundle adjustment on bearings: the gauge (first camera and one distance held) and convergence."""

import gtsam
import numpy as np
import pytest

from edm_sfm.sfm.bundle import (HEAVY_TAIL_FRACTION, BundleOptions, bundle_adjust, heavy_tail_fraction,
                              residual_sigmas, scale_gauge)
from edm_sfm.sfm.tracks import Tracks


def _scene(rng, cameras=5, points=300):
    """Cameras on a line 1 m apart, points around them; observations as exact unit bearings."""
    poses = {}
    for i in range(cameras):
        angle = 0.3 * i
        R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
        centre = np.array([float(i), 0.1 * i, 0.0])
        poses[i + 1] = (R, -R @ centre)
    world = rng.uniform([-3, -2, -3], [cameras + 3, 2, 3], (points, 3))
    rows = []
    for i, (R, t) in poses.items():
        x = world @ R.T + t
        rows.append((np.arange(points), np.full(points, i), x / np.linalg.norm(x, axis=1, keepdims=True)))
    track, image, bearing = (np.concatenate(parts) for parts in zip(*rows))
    tracks = Tracks(track=track, image=image, keypoint=track.copy(), bearing=bearing,
                    active=np.ones(len(track), bool), points=world.copy())
    return tracks, poses, world


def test_scale_gauge_jacobian_matches_a_numerical_derivative():
    values = gtsam.Values()
    values.insert(gtsam.symbol("c", 1), gtsam.SphericalCamera(gtsam.Pose3()))
    pose = gtsam.Pose3(gtsam.Rot3.Ypr(0.4, -0.2, 0.1), np.array([2.0, -0.5, 1.0]))
    values.insert(gtsam.symbol("c", 2), gtsam.SphericalCamera(pose))
    factor = scale_gauge(values, 1, 2)
    analytic = factor.linearize(values).jacobian()[0]  # whitened: (1, 6) / sigma
    sigma = 1e-6 * np.linalg.norm([2.0, -0.5, 1.0])
    numeric = np.zeros(6)
    for k in range(6):
        step = np.zeros(6)
        step[k] = 1e-6
        moved = gtsam.Values()
        moved.insert(gtsam.symbol("c", 1), values.atSphericalCamera(gtsam.symbol("c", 1)))
        moved.insert(gtsam.symbol("c", 2), gtsam.SphericalCamera(pose.retract(step)))
        numeric[k] = (factor.unwhitenedError(moved)[0] - factor.unwhitenedError(values)[0]) / 1e-6
    assert np.allclose(analytic[0] * sigma, numeric, atol=1e-5)
    assert factor.unwhitenedError(values)[0] == pytest.approx(0.0, abs=1e-12)


def test_bundle_adjustment_holds_the_gauge_and_recovers_perturbed_poses():
    rng = np.random.default_rng(4)
    tracks, truth, world = _scene(rng)
    start = {}
    for i, (R, t) in truth.items():
        noise = np.zeros(3) if i == 1 else rng.normal(0, 0.02, 3)
        start[i] = (R, t + noise)
    tracks.points += rng.normal(0, 0.02, tracks.points.shape)
    far = max(start, key=lambda i: np.linalg.norm(start[i][0].T @ start[i][1]))
    before = np.linalg.norm(start[far][0].T @ start[far][1])  # camera 1 is at the origin
    options = BundleOptions(sigma_deg=0.05, noise="angular", loss="none")
    poses, stats = bundle_adjust(tracks, start, 1, options)
    centre = {i: -R.T @ t for i, (R, t) in poses.items()}
    assert np.linalg.norm(centre[1]) < 1e-9  # the first camera is held
    assert np.linalg.norm(centre[far]) == pytest.approx(before, rel=1e-6)  # ... and the scale
    scale = before / np.linalg.norm(-truth[far][0].T @ truth[far][1])
    for i, (R, t) in truth.items():
        assert np.allclose(centre[i], scale * (-R.T @ t), atol=1e-6)
    assert stats["final_error"] < 1e-8 * stats["initial_error"]


def _noisy(tracks, rng, sigma, outliers=0.0):
    """Bearings moved by Gaussian angular noise of ``sigma`` radians; a fraction ``outliers`` by 8 sigma more."""
    noise = rng.normal(0, sigma, tracks.bearing.shape)
    wild = rng.random(len(noise)) < outliers
    noise[wild] *= 8
    moved = tracks.bearing + noise
    tracks.bearing = moved / np.linalg.norm(moved, axis=1, keepdims=True)
    return tracks


def test_residual_sigmas_measure_the_noise_and_the_tail_tells_gaussian_from_heavy_tailed():
    sigma = np.radians(0.05)
    options = BundleOptions(sigma_deg=0.05, noise="angular")
    rng = np.random.default_rng(5)
    tracks, poses, _ = _scene(rng)
    norms = residual_sigmas(_noisy(tracks, rng, sigma), poses, options)  # at the true points: the noise itself
    assert np.median(norms) == pytest.approx(np.sqrt(2 * np.log(2)), rel=0.05)  # Rayleigh median, ~0.82 of 3-D
    assert heavy_tail_fraction(norms) < HEAVY_TAIL_FRACTION
    heavy, _, _ = _scene(np.random.default_rng(5))
    norms = residual_sigmas(_noisy(heavy, rng, sigma, outliers=0.05), poses, options)
    assert heavy_tail_fraction(norms) > HEAVY_TAIL_FRACTION
    # pixel noise: the same longitude error weighs more off the equator (east-west sigma shrinks with cos φ)
    angular = residual_sigmas(tracks, poses, options)
    pixel = residual_sigmas(tracks, poses, BundleOptions(sigma_deg=0.05, noise="pixel"))
    assert np.all(pixel >= angular - 1e-9) and np.median(pixel) > np.median(angular)


def test_residual_sigmas_equal_gtsams_whitened_error_under_the_pixel_noise_model():
    from edm_sfm import sphere
    from edm_sfm.sfm.bundle import observation_noise

    rng = np.random.default_rng(6)
    tracks, poses, _ = _scene(rng, cameras=3, points=200)
    _noisy(tracks, rng, np.radians(0.05))
    options = BundleOptions(sigma_deg=0.05, noise="pixel", loss="none")
    ours = residual_sigmas(tracks, poses, options)
    _, lat = sphere.bearing_to_angles(tracks.bearing)
    values = gtsam.Values()
    for i, (R, t) in poses.items():
        values.insert(gtsam.symbol("c", i), gtsam.SphericalCamera(gtsam.Pose3(gtsam.Rot3(R.T), -R.T @ t)))
    for p, point in enumerate(tracks.points):
        values.insert(gtsam.symbol("p", p), point)
    theirs = np.array([np.linalg.norm(gtsam.GeneralSFMFactorSphericalCamera(
        gtsam.Unit3(tracks.bearing[k]), noise, gtsam.symbol("c", int(tracks.image[k])),
        gtsam.symbol("p", int(tracks.track[k]))).whitenedError(values))
        for k, noise in enumerate(observation_noise(tracks.bearing, options))])
    near = np.abs(lat) < np.radians(70)
    assert np.allclose(ours[near], theirs[near], rtol=0.02, atol=1e-3)
