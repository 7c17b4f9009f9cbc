"""Global camera positions from relative translation directions: MFAS outlier rejection (1DSfM) and
GTSAM's ``TranslationRecovery``; then a robust Pose3 pose graph whose edge lengths come from shared tracks.

For an edge ``x_j = R_ij x_i + t_ij`` and global ``cam_from_world`` rotations, ``t_ij = R_j (c_i - c_j)``, so the
world direction from centre i to centre j is ``-R_j^T t_ij``.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from edm_sfm.sfm.view_graph import ViewGraph, largest_component


def world_directions(graph: ViewGraph, rotations: dict[int, np.ndarray]) -> dict[tuple[int, int], np.ndarray]:
    """Unit world direction ``c_j - c_i`` of every edge with a baseline."""
    out = {}
    for (i, j), edge in graph.edges.items():
        if edge.has_baseline and i in rotations and j in rotations:
            d = -rotations[j].T @ edge.translation
            out[(i, j)] = d / np.linalg.norm(d)
    return out


def _measurements(directions: dict[tuple[int, int], np.ndarray], index: dict[int, int], sigma: float):
    noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma)
    ms = gtsam.BinaryMeasurementsUnit3()
    for (i, j), d in directions.items():
        ms.append(gtsam.BinaryMeasurementUnit3(index[i], index[j], gtsam.Unit3(d), noise))
    return ms


def mfas_outliers(directions: dict[tuple[int, int], np.ndarray], index: dict[int, int], num_projections: int = 48,
                  threshold: float = 0.1, seed: int = 0) -> set[tuple[int, int]]:
    """Edges whose direction contradicts the 1-D orderings of MFAS (1DSfM): for random projection axes,
    an edge's outlier weight is accumulated; edges with a mean normalised weight above ``threshold`` go."""
    if not directions:
        return set()
    rng = np.random.default_rng(seed)
    ms = _measurements(directions, index, 0.01)
    reverse = {(index[i], index[j]): (i, j) for i, j in directions}
    votes = dict.fromkeys(directions, 0.0)
    for axis in rng.normal(size=(num_projections, 3)):
        axis /= np.linalg.norm(axis)
        weights = gtsam.MFAS(ms, gtsam.Unit3(axis)).computeOutlierWeights()
        for key, w in weights.items():
            edge = reverse.get(tuple(key))
            if edge is not None and w > 0:
                projection = abs(float(directions[edge] @ axis))
                votes[edge] += 1.0 if projection > 0.1 else 0.0  # ignore near-perpendicular edges
    return {e for e, v in votes.items() if v / num_projections > threshold}


def recover_positions(graph: ViewGraph, rotations: dict[int, np.ndarray], sigma_deg: float = 2.0,
                      mfas: bool = True) -> tuple[dict[int, np.ndarray], dict]:
    """Camera centres (arbitrary scale) of the largest component of the direction edges (pairs with a baseline).

    Edges rejected by MFAS are removed from ``graph`` (their baseline direction is wrong; rotation-only pairs stay).
    """
    directions = world_directions(graph, rotations)
    component = largest_component(ViewGraph({}, {}, {}, {e: graph.edges[e] for e in directions}))
    directions = {e: d for e, d in directions.items() if e[0] in component}
    nodes = sorted(component)
    index = {n: k for k, n in enumerate(nodes)}
    stats = {"direction_edges": len(directions), "mfas_outliers": 0}
    if mfas:
        outliers = mfas_outliers(directions, index)
        graph.remove(outliers)
        for e in outliers:
            directions.pop(e)
        stats["mfas_outliers"] = len(outliers)
    ms = _measurements(directions, index, math.radians(sigma_deg))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(200)
    result = gtsam.TranslationRecovery(params).run(ms, 1.0)
    centres = {n: np.asarray(result.atPoint3(index[n])) for n in nodes if result.exists(index[n])}
    return centres, stats


def pose_graph(graph: ViewGraph, rotations: dict[int, np.ndarray], centres: dict[int, np.ndarray],
               lengths: dict[tuple[int, int], float], sigma_rot_deg: float = 1.0,
               sigma_trans: float = 0.05, robust: str = "huber") -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Robust Pose3 pose graph: each edge with a known length (from shared tracks) becomes a
    ``BetweenFactorPose3`` of ``wTi^-1 wTj``. Returns refined (rotations cam_from_world, centres).

    ``robust``: "huber" (Huber loss, Levenberg-Marquardt) or "gnc" (graduated non-convexity with a truncated
    least-squares loss, ``GncLMOptimizer``: an edge is either used at full weight or not at all, for graphs with
    many wrong edges). ``sigma_trans`` is relative to the edge length. The first node is fixed; every node has a
    weak prior at its initial pose (10 x the median edge length, 0.5 rad), so nodes without a length edge stay put.
    """
    if robust not in ("huber", "gnc"):
        raise ValueError(f"pose graph loss {robust!r}: huber or gnc")
    nodes = sorted(centres)
    index = {n: k for k, n in enumerate(nodes)}
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
    factors = gtsam.NonlinearFactorGraph()
    for (i, j), length in lengths.items():
        if i not in index or j not in index:
            continue
        edge = graph.edges[(i, j)]
        # wTj^-1 wTi = cam_j_from_cam_i = (R_ij, t_ij * length); the factor measures wTi^-1 wTj (its inverse)
        j_from_i = gtsam.Pose3(gtsam.Rot3(edge.rotation), edge.translation * length)
        sig = np.r_[np.full(3, math.radians(sigma_rot_deg)), np.full(3, sigma_trans * length)]
        noise = gtsam.noiseModel.Diagonal.Sigmas(sig)
        if robust == "huber":
            noise = gtsam.noiseModel.Robust.Create(huber, noise)
        factors.add(gtsam.BetweenFactorPose3(index[i], index[j], j_from_i.inverse(), noise))
    values = gtsam.Values()
    for n in nodes:
        values.insert(index[n], gtsam.Pose3(gtsam.Rot3(rotations[n].T), centres[n]))
    num_edges = factors.size()
    factors.add(gtsam.PriorFactorPose3(0, values.atPose3(0), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    weak = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 0.5),
                                                  np.full(3, 10.0 * np.median(list(lengths.values())))])
    for n in nodes[1:]:
        factors.add(gtsam.PriorFactorPose3(index[n], values.atPose3(index[n]), weak))
    if robust == "gnc" and num_edges:
        params = gtsam.GncLMParams()
        params.setLossType(gtsam.GncLossType.TLS)
        params.setKnownInliers(list(range(num_edges, factors.size())))  # the priors
        result = gtsam.GncLMOptimizer(factors, values, params).optimize()
    else:
        result = gtsam.LevenbergMarquardtOptimizer(factors, values).optimize()
    poses = {n: result.atPose3(index[n]) for n in nodes}
    return ({n: p.rotation().matrix().T for n, p in poses.items()},
            {n: np.asarray(p.translation()) for n, p in poses.items()})
