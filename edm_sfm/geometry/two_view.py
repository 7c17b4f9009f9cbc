"""Relative pose of two 360° cameras from bearing correspondences.

Convention (:mod:`edm_sfm.sphere`): ``X_b = R X_a + t`` (cam_b_from_cam_a), bearings are unit 3-vectors anywhere on
the sphere, the epipolar constraint is ``b_b^T E b_a = 0`` with ``E = [t]x R``.

Pipeline of :func:`relative_pose`: the essential model by pycolmap's 5-point LO-RANSAC on the rays (the
default, ``solver="five-point"``: a clean sample of 5 is found at inlier ratios where one of 8 is not, e.g. 25 %
of the matches of a white-walled pair; its inliers are re-taken with the angular residual below), or by this
module's 8-point essential matrix on the raw bearings (unit vectors are already well conditioned, every entry in
[-1, 1]) inside a vectorised MSAC RANSAC with local optimisation and an angular residual, decomposed by ray
cheirality (depths along the bearings, not z); then robust
Levenberg-Marquardt refinement of (R, t) on the inliers; and a competing rotation-only model (2-point
Kabsch RANSAC) that turns the answer into ``"pure_rotation"`` when it explains nearly as much. The RANSAC loop
is :mod:`edm_sfm.geometry.ransac`'s, the rotation helpers :mod:`edm_sfm.geometry.so3`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pycolmap

from edm_sfm.geometry.ransac import BATCH, iterations_needed, ransac
from edm_sfm.geometry.so3 import rotation_from_axis_angle, skew
from edm_sfm.geometry.triangulation import triangulate_midpoint
from edm_sfm.sphere import angle_between, unit, unit_masked

SOLVERS = ("five-point", "eight-point")  # of the essential model in relative_pose


# --- small helpers ---------------------------------------------------------------------------


def direction_angle_deg(t1: np.ndarray, t2: np.ndarray) -> float:
    """Angle (degrees) between two directions of any positive length (NaN if one is zero)."""
    t1, t2 = np.asarray(t1, dtype=np.float64), np.asarray(t2, dtype=np.float64)
    if np.linalg.norm(t1) == 0 or np.linalg.norm(t2) == 0:
        return float("nan")
    return float(np.degrees(angle_between(t1, t2)))


def essential_from_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """``E = [t]x R`` for ``X_b = R X_a + t``."""
    return skew(translation) @ np.asarray(rotation, dtype=np.float64)


# --- result ----------------------------------------------------------------------------------


@dataclass
class RelativePose:
    """Relative pose ``X_b = R X_a + t`` of a pair; ``t`` is unit for "ok", zero otherwise."""

    rotation: np.ndarray
    translation: np.ndarray
    inliers: np.ndarray
    status: str  # "ok" | "pure_rotation" | "failed"
    info: dict = field(default_factory=dict)  # diagnostics: inlier counts, median parallax, iterations

    def cam_b_from_cam_a(self):
        """The pose as a ``pycolmap.Rigid3d``."""
        import pycolmap

        return pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(self.rotation, dtype=np.float64)),
                                np.asarray(self.translation, dtype=np.float64))

    @property
    def num_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


def _failed(n: int, **info) -> RelativePose:
    return RelativePose(np.eye(3), np.zeros(3), np.zeros(n, dtype=bool), "failed", info)


# --- essential matrix --------------------------------------------------------------------------


def _project_essential(E: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(E)
    return U @ (np.array([1.0, 1.0, 0.0])[:, None] * Vt)


def eight_point(bearings_a: np.ndarray, bearings_b: np.ndarray) -> np.ndarray:
    """Linear 8-point essential matrix from unit bearings (..., n, 3), n >= 8, projected onto the
    essential manifold (singular values 1, 1, 0). Batched over leading axes."""
    A = (bearings_b[..., :, :, None] * bearings_a[..., :, None, :]).reshape(bearings_a.shape[:-1] + (9,))
    if A.shape[-2] == 8:  # minimal samples: the last column of A^T's complete QR spans the null space (4x an SVD)
        q, _ = np.linalg.qr(np.swapaxes(A, -1, -2), mode="complete")
        return _project_essential(q[..., :, -1].reshape(A.shape[:-2] + (3, 3)))
    if A.shape[-2] < 9:  # a zero row keeps the null space and gives a full 9x9 V
        A = np.concatenate([A, np.zeros(A.shape[:-2] + (9 - A.shape[-2], 9))], axis=-2)
    _, _, Vt = np.linalg.svd(A, full_matrices=False)
    return _project_essential(Vt[..., -1, :].reshape(A.shape[:-2] + (3, 3)))


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over axis -2 of (..., 3, N) arrays (faster than a reduction over a length-3 axis)."""
    return a[..., 0, :] * b[..., 0, :] + a[..., 1, :] * b[..., 1, :] + a[..., 2, :] * b[..., 2, :]


def epipolar_sin2(E: np.ndarray, ba: np.ndarray, bb: np.ndarray) -> np.ndarray:
    """Mean of the squared sines of the angles of b_a and b_b from their epipolar planes.
    E (..., 3, 3), bearings (N, 3) -> (..., N)."""
    baT, bbT = ba.T, bb.T
    Eba = E @ baT  # E b_a: normal of b_b's epipolar plane, (..., 3, N)
    Etbb = np.swapaxes(E, -1, -2) @ bbT  # E^T b_b: normal of b_a's epipolar plane
    num2 = np.square(_dot3(Eba, bbT))
    na2 = np.maximum(_dot3(Etbb, Etbb), 1e-24)
    nb2 = np.maximum(_dot3(Eba, Eba), 1e-24)
    return 0.5 * num2 * (1.0 / na2 + 1.0 / nb2)


def epipolar_angular_error(E_or_pose, bearings_a: np.ndarray, bearings_b: np.ndarray) -> np.ndarray:
    """Symmetric angular epipolar error (radians) per correspondence: the RMS of the angles of b_a and b_b
    from their epipolar planes. ``E_or_pose`` is a 3x3 E, a :class:`RelativePose` or an (R, t) pair."""
    if isinstance(E_or_pose, RelativePose):
        E = essential_from_pose(E_or_pose.rotation, E_or_pose.translation)
    elif isinstance(E_or_pose, (tuple, list)):
        E = essential_from_pose(*E_or_pose)
    else:
        E = np.asarray(E_or_pose, dtype=np.float64)
    ba, _ = unit_masked(bearings_a)
    bb, _ = unit_masked(bearings_b)
    return np.arcsin(np.sqrt(np.clip(epipolar_sin2(E, ba, bb), 0.0, 1.0)))


def decompose_essential(E: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The four (R, t) with ``E ~ [t]x R``, |t| = 1."""
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = U[:, 2]
    R1, R2 = U @ W @ Vt, U @ W.T @ Vt
    return [(R1, t), (R1, -t), (R2, t), (R2, -t)]


def _cheiral_count(R, t, ba, bb) -> int:
    _, da, db = triangulate_midpoint(ba, bb, R, t)
    return int(np.count_nonzero((da > 0) & (db > 0)))


def choose_by_cheirality(E: np.ndarray, bearings_a: np.ndarray, bearings_b: np.ndarray):
    """The decomposition of E with the most correspondences in front of both rays (midpoint depths > 0).
    Returns (R, t, counts of the four candidates)."""
    cands = decompose_essential(E)
    counts = [_cheiral_count(R, t, bearings_a, bearings_b) for R, t in cands]
    R, t = cands[int(np.argmax(counts))]
    return R, t, counts


# --- rotation-only model ---------------------------------------------------------------------


def kabsch(bearings_a: np.ndarray, bearings_b: np.ndarray) -> np.ndarray:
    """Least-squares rotation R with ``b_b ~ R b_a`` (batched over leading axes).

    Kept hand-written: batched over a RANSAC step's 128 minimal samples, 40x faster than a loop of scipy's
    ``Rotation.align_vectors`` (which takes one set), and 5x faster on 2000 inliers, to 1e-14 of it
    (``edm-sfm bench library --parts so3``, 2026-12-17)."""
    H = np.swapaxes(bearings_a, -1, -2) @ bearings_b  # sum_i a_i b_i^T
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    S = np.ones(H.shape[:-2] + (3,))
    S[..., 2] = d
    return np.swapaxes(Vt, -1, -2) @ (S[..., :, None] * np.swapaxes(U, -1, -2))


def rotation_sin2(R: np.ndarray, ba: np.ndarray, bb: np.ndarray) -> np.ndarray:
    """Squared sine of the angle between R b_a and b_b (1 when they point more than 90° apart)."""
    rb = R @ ba.T  # (..., 3, N)
    bbT = bb.T
    cos = _dot3(rb, bbT)
    s2 = np.maximum(1.0 - cos * cos, 0.0)  # unit vectors; the exact form below is used near 0
    small = s2 < 1e-4
    if np.any(small):
        cx = rb[..., 1, :] * bbT[2] - rb[..., 2, :] * bbT[1]
        cy = rb[..., 2, :] * bbT[0] - rb[..., 0, :] * bbT[2]
        cz = rb[..., 0, :] * bbT[1] - rb[..., 1, :] * bbT[0]
        s2 = np.where(small, cx * cx + cy * cy + cz * cz, s2)
    return np.where(cos > 0, s2, 1.0)


# --- refinement ------------------------------------------------------------------------------


def _tangent_pair(t: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(t, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(t, e1)], axis=1)  # 3x2


def refine_pose(R0, t0, ba, bb, scale: float, iterations: int = 30):
    """Robust (Cauchy, ``scale`` in sine units) Levenberg-Marquardt on the signed angular epipolar residuals,
    over a rotation increment (3) and t on the unit sphere (2). Returns (R, t)."""
    B = _tangent_pair(t0)

    def pose(x):
        """Parameters (..., 5) -> rotations (..., 3, 3) and unit translations (..., 3)."""
        t = t0 + x[..., 3:] @ B.T
        return rotation_from_axis_angle(x[..., :3]) @ R0, unit(t)

    baT, bbT = ba.T, bb.T

    def residuals(x):
        """Parameters (..., 5) -> residuals (..., 2N): one batched evaluation for all of a Jacobian's steps."""
        R, t = pose(x)
        tx = np.zeros(t.shape + (3,))
        tx[..., 0, 1], tx[..., 0, 2], tx[..., 1, 2] = -t[..., 2], t[..., 1], -t[..., 0]
        E = (tx - np.swapaxes(tx, -1, -2)) @ R  # [t]x R
        nb, na = E @ baT, np.swapaxes(E, -1, -2) @ bbT  # normals of the epipolar planes of b_b and b_a
        num = _dot3(nb, bbT)
        return np.concatenate([num / np.sqrt(np.maximum(_dot3(nb, nb), 1e-24)),
                               num / np.sqrt(np.maximum(_dot3(na, na), 1e-24))], axis=-1)

    def robust(r):
        return float(np.sum(np.log1p(np.square(r / scale))))

    x, lam, h = np.zeros(5), 1e-3, 1e-7
    r = residuals(x)
    cost = robust(r)
    for _ in range(iterations):
        steps = residuals(x + h * np.concatenate([np.eye(5), -np.eye(5)]))  # central differences, (10, 2N)
        J = ((steps[:5] - steps[5:]) / (2 * h)).T
        w = 1.0 / (1.0 + np.square(r / scale))
        H = J.T @ (w[:, None] * J)
        g = J.T @ (w * r)
        improved = False
        for _ in range(8):
            try:
                step = np.linalg.solve(H + lam * np.diag(np.maximum(np.diag(H), 1e-12)), -g)
            except np.linalg.LinAlgError:
                break
            r_new = residuals(x + step)
            cost_new = robust(r_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                x, r, cost, lam, improved = x + step, r_new, cost_new, max(lam * 0.1, 1e-10), True
                break
            lam *= 10.0
        if not improved or np.linalg.norm(step) < 1e-12:
            break
    return pose(x)


# --- the solver ------------------------------------------------------------------------------


def _parallax(R, ba, bb) -> np.ndarray:
    """Rotation-compensated angle (radians) between the rays of each correspondence."""
    return angle_between(ba @ R.T, bb)


def relative_pose(
    bearings_a: np.ndarray,
    bearings_b: np.ndarray,
    max_error_deg: float = 0.5,
    confidence: float = 0.9999,
    max_iterations: int = 10000,
    min_inliers: int = 15,
    seed: int = 0,
    *,
    pure_rotation_ratio: float = 0.9,
    min_parallax_deg: float | None = None,
    chance_factor: float = 3.0,
    refine: bool = True,
    solver: str = "five-point",
) -> RelativePose:
    """Relative pose ``X_b = R X_a + t`` from bearing correspondences (N, 3) of any positive length.

    Kept hand-written (pycolmap's 5-point hypothesis, then this module's refinement and rotation-only model), not
    pycolmap's ``estimate_two_view_geometry`` on ERP cameras: that one called 4 of 14 real pure rotations PLANAR
    with a false baseline (this solver 0 of 14) at twice the rotation error (median 0.019° vs 0.009°), and was 5x
    slower at 60 % outliers; it is 1.3-5x faster at <= 30 %, at the same synthetic accuracy
    (``edm-sfm bench library``, 2026-12-17).

    ``max_error_deg``: inlier threshold on the angular residuals (symmetric epipolar angle; angle between
    R b_a and b_b for the rotation-only model). The result is ``"pure_rotation"`` (t = 0) when the rotation
    model has >= ``pure_rotation_ratio`` x the essential inliers, or when the median parallax of the
    essential inliers is below ``min_parallax_deg`` (default ``max_error_deg``). ``"failed"`` (identity,
    no inliers) when fewer than 8 valid rows, or fewer inliers than ``min_inliers`` and than
    ``chance_factor`` times the number that a random essential matrix would gather by chance.
    Rows with NaN/inf/zero length are never inliers. Deterministic for a given ``seed``.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r} (one of {', '.join(SOLVERS)})")
    ba_all, va = unit_masked(np.asarray(bearings_a, dtype=np.float64).reshape(-1, 3))
    bb_all, vb = unit_masked(np.asarray(bearings_b, dtype=np.float64).reshape(-1, 3))
    if len(ba_all) != len(bb_all):
        raise ValueError(f"bearings_a has {len(ba_all)} rows and bearings_b {len(bb_all)}")
    n_all = len(ba_all)
    valid = va & vb
    idx_valid = np.flatnonzero(valid)
    ba, bb = ba_all[valid], bb_all[valid]
    n = len(ba)
    if n < 8:
        return _failed(n_all, reason="fewer than 8 valid correspondences")

    rng = np.random.default_rng(seed)
    thr = math.radians(max_error_deg)
    thr2 = math.sin(thr) ** 2
    min_parallax = max_error_deg if min_parallax_deg is None else min_parallax_deg
    required = max(min_inliers, 8, int(math.ceil(chance_factor * n * math.sin(thr))))
    info: dict = {"num_valid": n, "required_inliers": required, "solver": solver}

    def full_mask(mask):
        out = np.zeros(n_all, dtype=bool)
        out[idx_valid[mask]] = True
        return out

    # essential model
    if solver == "five-point":
        R, t, mask = five_point_ransac(ba, bb, thr, thr2, confidence, max_iterations, seed)
        ess_ok = R is not None
    else:
        E, mask, iters = ransac(eight_point, epipolar_sin2, ba, bb, 8, thr2, confidence, max_iterations, rng,
                                 min_inlier_ratio=min(required / n, 1.0))
        info["essential_iterations"] = iters
        ess_ok = E is not None
        if ess_ok:
            R, t, _ = choose_by_cheirality(E, ba[mask], bb[mask])
    ess_ok = ess_ok and mask.sum() >= required and not _degenerate_essential(ba[mask], bb[mask])
    if ess_ok:
        for _ in range(5 if refine else 0):
            if mask.sum() < 8:
                break
            R, t = refine_pose(R, t, ba[mask], bb[mask], scale=math.sin(thr))
            new_mask = _final_inliers(R, t, ba, bb, thr2, thr)
            if np.array_equal(new_mask, mask):
                break
            mask = new_mask
        if not refine:
            mask = _final_inliers(R, t, ba, bb, thr2, thr)
        if _cheiral_count(R, -t, ba[mask], bb[mask]) > _cheiral_count(R, t, ba[mask], bb[mask]):
            t = -t  # guard; the refinement stays on the chosen branch
            mask = _final_inliers(R, t, ba, bb, thr2, thr)
        ess_ok = mask.sum() >= required
        info["essential_inliers"] = int(mask.sum())
        info["median_parallax_deg"] = (float(np.degrees(np.median(_parallax(R, ba[mask], bb[mask]))))
                                       if mask.any() else 0.0)

    # rotation-only model: enough iterations to find one that rivals the essential model
    target = (pure_rotation_ratio * mask.sum() if ess_ok else min_inliers) / n
    rot_iters = max(BATCH, int(min(max_iterations, math.ceil(iterations_needed(min(target, 1.0), 2, confidence)))))
    Rr, rmask, _ = ransac(kabsch, rotation_sin2, ba, bb, 2, thr2, confidence, rot_iters, rng)
    rot_count = int(rmask.sum()) if Rr is not None else 0
    info["rotation_inliers"] = rot_count

    if rot_count and _degenerate_rotation(ba[rmask], bb[rmask]):
        rot_count = 0
    pure = rot_count >= max(min_inliers, 2) and (
        not ess_ok
        or rot_count >= pure_rotation_ratio * mask.sum()
        or info["median_parallax_deg"] < min_parallax
    )
    if pure:
        for _ in range(3):  # least-squares polish on the inliers
            R_new = kabsch(ba[rmask], bb[rmask])
            new_mask = rotation_sin2(R_new, ba, bb) < thr2
            if new_mask.sum() < rot_count:
                break
            Rr, rmask, rot_count = R_new, new_mask, int(new_mask.sum())
        return RelativePose(Rr, np.zeros(3), full_mask(rmask), "pure_rotation", info)
    if ess_ok:
        return RelativePose(R, t / np.linalg.norm(t), full_mask(mask), "ok", info)
    return _failed(n_all, reason="too few inliers", **info)


def five_point_ransac(ba: np.ndarray, bb: np.ndarray, thr: float, thr2: float, confidence: float, max_iterations: int,
                      seed: int) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray]:
    """(R, t, inlier mask) from pycolmap's 5-point LO-RANSAC on the rays, or (None, None, empty mask); the
    inliers are then re-taken with this module's angular residual."""
    options = pycolmap.RANSACOptions()
    options.max_error = math.sin(thr)
    options.confidence = confidence
    options.max_num_trials = max_iterations
    options.random_seed = seed
    result = pycolmap.estimate_relative_pose(ba, bb, options)
    if result is None:
        return None, None, np.zeros(len(ba), bool)
    pose = result["cam2_from_cam1"]
    R, t = np.asarray(pose.rotation.matrix()), np.asarray(pose.translation)
    return R, t, _final_inliers(R, t, ba, bb, thr2, thr)


def _degenerate_essential(ba: np.ndarray, bb: np.ndarray) -> bool:
    """True when the 8-point system of these correspondences has rank < 8 (e.g. all bearings equal)."""
    A = (bb[:, :, None] * ba[:, None, :]).reshape(-1, 9)
    ev = np.linalg.eigvalsh(A.T @ A)  # ascending, squared singular values
    return not ev[1] > 1e-12 * ev[-1]


def _degenerate_rotation(ba: np.ndarray, bb: np.ndarray) -> bool:
    """True when the inlier bearings do not span two directions (the rotation is undetermined)."""
    sv = np.linalg.svd(ba.T @ bb, compute_uv=False)
    return not sv[1] > 1e-6 * sv[0]


def _final_inliers(R, t, ba, bb, thr2, thr) -> np.ndarray:
    """Epipolar inliers that are also in front of both rays (or have too little parallax to tell)."""
    E = essential_from_pose(R, t)
    ok = epipolar_sin2(E, ba, bb) < thr2
    _, da, db = triangulate_midpoint(ba, bb, R, t)
    front = ((da > 0) & (db > 0)) | (_parallax(R, ba, bb) < thr)
    return ok & front
