"""Ray triangulation for 360° cameras: no point is ever rejected for having z <= 0.

Rays are (centre, direction) pairs in one common frame; depths are signed distances along the
(unit) ray direction, positive in front of the bearing. Every function is vectorised over points.
"""

from __future__ import annotations

import numpy as np

from edm_sfm.geometry.poses import camera_center
from edm_sfm.sphere import angle_between, unit

_EPS = 1e-12




def triangulate_midpoint(
    bearings_a: np.ndarray, bearings_b: np.ndarray, rotation: np.ndarray, translation: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two-view midpoint triangulation with ``X_b = R X_a + t`` (cam_b_from_cam_a).

    Returns ``(points_a (N, 3) in A's frame, depth_a (N,), depth_b (N,))``: the midpoint of the closest
    points of the two rays and the signed distances along each bearing (positive = in front along the
    ray, whatever the sign of z). (Nearly) parallel rays, and t = 0, give NaN points and depths of 0.
    """
    d_a = unit(bearings_a)
    R = np.asarray(rotation, dtype=np.float64)
    c_b = camera_center(R, np.asarray(translation, dtype=np.float64))  # centre of B in A's frame
    d_b = unit(bearings_b) @ R  # row form of R^T b_b: B's rays in A's frame
    cos_ab = np.einsum("ij,ij->i", d_a, d_b)
    p = -d_a @ c_b  # d_a . (0 - c_b)
    q = -d_b @ c_b  # d_b . (0 - c_b)
    denom = 1.0 - cos_ab * cos_ab
    ok = denom > _EPS
    safe = np.where(ok, denom, 1.0)
    depth_a = np.where(ok, (cos_ab * q - p) / safe, 0.0)
    depth_b = np.where(ok, (q - cos_ab * p) / safe, 0.0)
    points = 0.5 * (depth_a[:, None] * d_a + c_b + depth_b[:, None] * d_b)
    points[~ok] = np.nan
    return points, depth_a, depth_b


def triangulate_rays(centers: np.ndarray, directions: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Least-squares multi-view midpoint: the point closest to M rays (sum of squared distances).

    ``centers`` and ``directions`` are (..., M, 3) (a leading batch of tracks is allowed; centres may be
    (M, 3) shared by the whole batch); ``weights`` (..., M). Returns (..., 3); NaN where the rays are
    (nearly) parallel, i.e. the point is undetermined.
    """
    d = unit(directions)
    c = np.broadcast_to(np.asarray(centers, dtype=np.float64), d.shape)
    w = (np.ones(d.shape[:-1]) if weights is None
         else np.broadcast_to(np.asarray(weights, dtype=np.float64), d.shape[:-1]))
    proj = np.eye(3) - d[..., :, None] * d[..., None, :]  # (..., M, 3, 3)
    A = np.einsum("...m,...mij->...ij", w, proj)
    b = np.einsum("...m,...mij,...mj->...i", w, proj, c)
    smallest = np.linalg.eigvalsh(A)[..., 0]
    bad = ~(smallest > 1e-9 * np.maximum(np.trace(A, axis1=-2, axis2=-1), _EPS))
    A = np.where(bad[..., None, None], np.eye(3), A)
    x = np.linalg.solve(A, b[..., None])[..., 0]
    x[bad] = np.nan
    return x


def _tangent_basis(d: np.ndarray) -> np.ndarray:
    """Two orthonormal tangent vectors (..., 2, 3) perpendicular to unit vectors d (..., 3)."""
    helper = np.zeros_like(d)
    use_x = np.abs(d[..., 0]) < 0.9
    helper[..., 0] = use_x
    helper[..., 1] = ~use_x
    e1 = unit(np.cross(helper, d))
    e2 = np.cross(d, e1)
    return np.stack([e1, e2], axis=-2)


def _angular_residuals(x: np.ndarray, c: np.ndarray, d: np.ndarray, basis: np.ndarray, jacobian: bool):
    """Log-map residuals r (P, M, 2) with |r| = angle(d, x - c), and dr/dx (P, M, 2, 3)."""
    v = x[:, None, :] - c
    rho = np.maximum(np.linalg.norm(v, axis=-1), _EPS)
    u = v / rho[..., None]
    w = np.einsum("pmkj,pmj->pmk", basis, u)
    s = np.linalg.norm(w, axis=-1)
    cs = np.einsum("pmj,pmj->pm", d, u)
    theta = np.arctan2(s, cs)
    small = (s < 1e-4) & (cs > 0)
    s_safe = np.where(small, 1.0, np.maximum(s, 1e-12))
    ratio = np.where(small, 1.0 + s * s / 6.0, theta / s_safe)
    r = ratio[..., None] * w
    if not jacobian:
        return r, None
    k = np.where(small, -2.0 / 3.0, (cs * s - theta) / s_safe**3)
    wP = np.einsum("pmk,pmkj->pmj", w, basis)
    J_u = ratio[..., None, None] * basis + w[..., :, None] * (k[..., None] * wP - d)[..., None, :]
    J_x = (J_u - np.einsum("pmkj,pmj,pmi->pmki", J_u, u, u)) / rho[..., None, None]
    return r, J_x


def triangulate_angular(
    centers: np.ndarray,
    directions: np.ndarray,
    init: np.ndarray | None = None,
    iterations: int = 20,
) -> np.ndarray:
    """Angular-optimal triangulation: minimise the sum of squared angles between each ray direction and
    the direction from its centre to the point (Levenberg-Marquardt, started from the midpoint).

    ``centers``/``directions`` (..., M, 3) as in :func:`triangulate_rays`; ``init`` (..., 3). Returns (..., 3),
    NaN where the start is undetermined (parallel rays).
    """
    d = unit(directions)
    batch = d.shape[:-2]
    m = d.shape[-2]
    d = d.reshape(-1, m, 3)
    c = np.broadcast_to(np.asarray(centers, dtype=np.float64), batch + (m, 3)).reshape(-1, m, 3)
    x = (triangulate_rays(c, d) if init is None
         else np.array(np.broadcast_to(init, batch + (3,)), dtype=np.float64).reshape(-1, 3))
    good = np.all(np.isfinite(x), axis=-1)
    out = np.full_like(x, np.nan)
    if not good.any():
        return out.reshape(batch + (3,))
    x, c, d = x[good], c[good], d[good]
    basis = _tangent_basis(d)
    lam = np.full(len(x), 1e-3)
    r, J = _angular_residuals(x, c, d, basis, True)
    cost = np.einsum("pmk,pmk->p", r, r)
    for _ in range(iterations):
        H = np.einsum("pmki,pmkj->pij", J, J)
        g = np.einsum("pmki,pmk->pi", J, r)
        diag = np.einsum("pii->pi", H)
        Hd = H + (lam[:, None] * np.maximum(diag, 1e-12))[..., None] * np.eye(3)
        try:
            step = np.linalg.solve(Hd, -g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        x_new = x + step
        r_new, J_new = _angular_residuals(x_new, c, d, basis, True)
        cost_new = np.einsum("pmk,pmk->p", r_new, r_new)
        accept = np.isfinite(cost_new) & (cost_new <= cost)
        x = np.where(accept[:, None], x_new, x)
        r = np.where(accept[:, None, None], r_new, r)
        J = np.where(accept[:, None, None, None], J_new, J)
        lam = np.where(accept, lam * 0.1, lam * 10.0).clip(1e-12, 1e12)
        converged = np.linalg.norm(step, axis=-1) <= 1e-12 * (1.0 + np.linalg.norm(x, axis=-1))
        cost = np.where(accept, cost_new, cost)
        if np.all(converged | (lam >= 1e12)):
            break
    out[good] = x
    return out.reshape(batch + (3,))


def triangulation_angle_deg(points: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Largest angle (degrees) at each point between its rays to the M camera centres.

    ``points`` (..., 3); ``centers`` (M, 3) or (..., M, 3). For two views it is the triangulation angle.
    """
    p = np.asarray(points, dtype=np.float64)
    c = np.asarray(centers, dtype=np.float64)
    rays = p[..., None, :] - c  # (..., M, 3)
    m = rays.shape[-2]
    best = np.zeros(rays.shape[:-2])
    for i in range(m):
        for j in range(i + 1, m):
            best = np.maximum(best, angle_between(rays[..., i, :], rays[..., j, :]))
    return np.degrees(best)
