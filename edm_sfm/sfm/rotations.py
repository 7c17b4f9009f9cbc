"""Global rotation averaging on the view graph: Shonan averaging (or, when outliers keep its relaxation from
certifying a solution, the chordal least-squares initialisation), then a robust (Huber) Rot3 refinement that
drops the edges whose residual stays large.

Rotations are returned as ``cam_from_world`` (R_i with ``x_i = R_i X + t_i``). GTSAM's relative rotation of a
measurement ``(i, j)`` is ``wRi^T wRj = R_i R_j^T`` = the inverse of our edge's ``R_j R_i^T``.
"""

from __future__ import annotations

import logging
import math

import gtsam
import numpy as np

from edm_sfm.geometry import rotation_angle_deg
from edm_sfm.sfm.view_graph import ViewGraph, components, keep_nodes, largest_component

log = logging.getLogger(__name__)


def _index(graph: ViewGraph) -> dict[int, int]:
    return {image_id: k for k, image_id in enumerate(sorted(graph.nodes()))}


def shonan_rotations(graph: ViewGraph, sigma_deg: float = 2.0) -> dict[int, np.ndarray]:
    """Shonan averaging (certifiable, Riemannian staircase p = 3..6) of the edges' rotations."""
    index = _index(graph)
    noise = gtsam.noiseModel.Isotropic.Sigma(3, math.radians(sigma_deg))
    measurements = gtsam.BinaryMeasurementsRot3()
    for (i, j), edge in graph.edges.items():
        measurements.append(gtsam.BinaryMeasurementRot3(index[i], index[j], gtsam.Rot3(edge.rotation.T), noise))
    params = gtsam.ShonanAveragingParameters3(gtsam.LevenbergMarquardtParams.CeresDefaults())
    params.setUseHuber(False)
    shonan = gtsam.ShonanAveraging3(measurements, params)
    values, _ = shonan.run(shonan.initializeRandomly(), 3, 6)
    return {image_id: values.atRot3(k).matrix().T for image_id, k in index.items()}


def chordal_rotations(graph: ViewGraph) -> dict[int, np.ndarray]:
    """Chordal relaxation: least squares on ``R_j = R_ij R_i`` over the 3x3 matrices, each result projected onto
    SO(3), by GTSAM's ``InitializePose3.initializeOrientations`` (the smallest node of each connected component
    fixed to the identity). Linear, so it always answers; outliers bias it, which the robust refinement then
    corrects. (Replaced a dense numpy least squares: exact alike without noise, the same errors after the robust
    refinement, 1.5-6x faster on 30-200 nodes, ``edm-sfm bench library --parts chordal``, 2026-12-17.)"""
    index = _index(graph)
    unit, fixed = gtsam.noiseModel.Unit.Create(6), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
    factors = gtsam.NonlinearFactorGraph()
    for (i, j), edge in graph.edges.items():
        measured = gtsam.Pose3(gtsam.Rot3(edge.rotation.T), np.zeros(3))  # wRi^T wRj, see the module
        factors.add(gtsam.BetweenFactorPose3(index[i], index[j], measured, unit))
    for component in components(graph):
        factors.add(gtsam.PriorFactorPose3(index[min(component)], gtsam.Pose3(), fixed))
    values = gtsam.InitializePose3.initializeOrientations(factors)
    return {image_id: values.atRot3(k).matrix().T for image_id, k in index.items()}


def refine_rotations(graph: ViewGraph, initial: dict[int, np.ndarray], sigma_deg: float = 1.0,
                     huber_k: float = 1.345) -> dict[int, np.ndarray]:
    """Robust least squares (Huber on ``BetweenFactorRot3``) from ``initial``; the first node is fixed."""
    index = _index(graph)
    base = gtsam.noiseModel.Isotropic.Sigma(3, math.radians(sigma_deg))
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), base)
    factors = gtsam.NonlinearFactorGraph()
    for (i, j), edge in graph.edges.items():
        factors.add(gtsam.BetweenFactorRot3(index[i], index[j], gtsam.Rot3(edge.rotation.T), noise))
    first = min(index)
    factors.add(gtsam.PriorFactorRot3(index[first], gtsam.Rot3(initial[first].T),
                                      gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    values = gtsam.Values()
    for image_id, k in index.items():
        values.insert(k, gtsam.Rot3(initial[image_id].T))
    result = gtsam.LevenbergMarquardtOptimizer(factors, values).optimize()
    return {image_id: result.atRot3(k).matrix().T for image_id, k in index.items()}


def edge_residuals_deg(graph: ViewGraph, rotations: dict[int, np.ndarray]) -> dict[tuple[int, int], float]:
    """Angle between each edge's rotation and ``R_j R_i^T`` of the global rotations."""
    return {(i, j): rotation_angle_deg(e.rotation, rotations[j] @ rotations[i].T) for (i, j), e in graph.edges.items()}


def average_rotations(graph: ViewGraph, max_residual_deg: float = 5.0,
                      rounds: int = 3) -> tuple[dict[int, np.ndarray], dict]:
    """Global rotations of the largest component (``graph`` is pruned in place).

    Shonan initialisation, then up to ``rounds`` of robust refinement, each dropping the edges with a
    residual above ``max_residual_deg`` (and the nodes that lose their component). Returns
    ``(rotations cam_from_world, stats)``; empty rotations when no edge is left.
    """
    stats = {"edges_in": len(graph.edges), "removed_rotation_outliers": 0, "initialisation": "shonan"}
    if not graph.edges:
        return {}, {**stats, "median_residual_deg": float("nan"), "edges_out": 0}
    try:
        rotations = shonan_rotations(graph)
    except RuntimeError as error:  # "did not converge for given max_p": the relaxation is not tight
        log.info("Shonan averaging failed (%s); chordal initialisation instead", error)
        rotations, stats["initialisation"] = chordal_rotations(graph), "chordal"
    for _ in range(rounds):
        rotations = refine_rotations(graph, rotations)
        residuals = edge_residuals_deg(graph, rotations)
        bad = [e for e, r in residuals.items() if r > max_residual_deg]
        if not bad:
            break
        graph.remove(bad)
        stats["removed_rotation_outliers"] += len(bad)
        keep_nodes(graph, largest_component(graph))
        rotations = {k: v for k, v in rotations.items() if k in graph.nodes()}
        if not graph.edges:  # every edge disagreed with the averaged rotations: nothing left to refine
            break
    residuals = edge_residuals_deg(graph, rotations)
    stats["median_residual_deg"] = float(np.median(list(residuals.values()))) if residuals else float("nan")
    stats["edges_out"] = len(graph.edges)
    return rotations, stats
