"""The ``ply``, ``so3`` and ``chordal`` parts of ``edm-sfm bench library`` (:mod:`edm_sfm.bench.library`), and the
former hand-written code of the parts that the library calls replaced, kept here as the benchmark's reference."""

from __future__ import annotations

import math
import tempfile
import time
import timeit
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pycolmap
from scipy.spatial.transform import Rotation

from ..colmap.mapping import points_arrays, write_ply, write_points_ply
from ..geometry import kabsch, rotation_angle_deg, rotation_from_axis_angle
from ..sphere import unit

# --- former hand-written code (reference) ---------------------------------------------------------


def rodrigues_numpy(rotvec: np.ndarray) -> np.ndarray:
    """The former ``rotation_from_axis_angle``: Rodrigues' formula in numpy, (..., 3) -> (..., 3, 3)."""
    w = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    small = theta < 1e-8
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(theta) / np.where(small, 1.0, theta))
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(theta)) / np.where(small, 1.0, theta) ** 2)
    return np.eye(3) + a * K + b * (K @ K)


def chordal_lstsq(graph) -> dict[int, np.ndarray]:
    """The former ``chordal_rotations``: dense least squares on ``R_j = R_ij R_i`` over the 3x3 matrices (the
    first node fixed), each block projected onto SO(3)."""
    index = {image_id: k for k, image_id in enumerate(sorted(graph.nodes()))}
    n, first = len(index), min(index)
    rows = []
    for (i, j), edge in graph.edges.items():
        block = np.zeros((3, 3 * n))
        block[:, 3 * index[j]:3 * index[j] + 3] = np.eye(3)
        block[:, 3 * index[i]:3 * index[i] + 3] -= edge.rotation
        rows.append(block)
    a = np.vstack(rows)
    free = np.ones(3 * n, bool)
    free[3 * index[first]:3 * index[first] + 3] = False
    x = np.zeros((3 * n, 3))
    x[~free] = np.eye(3)
    x[free] = np.linalg.lstsq(a[:, free], -a[:, ~free], rcond=None)[0]
    out = {}
    for image_id, k in index.items():
        u, _, vt = np.linalg.svd(x[3 * k:3 * k + 3])
        out[image_id] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return out


def write_points_ply_python(reconstruction: pycolmap.Reconstruction, path: Path) -> Path:
    """The former ``write_points_ply``: the points gathered in Python, then :func:`write_ply`."""
    return write_ply(path, *points_arrays(reconstruction))


# --- ply -----------------------------------------------------------------------------------------


def _sorted_cloud(xyz: np.ndarray, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and colours in the lexicographic order of the float32 coordinates (writers keep different orders)."""
    key = np.asarray(xyz, np.float32)
    order = np.lexsort(key.T[::-1])
    return np.asarray(xyz, np.float64)[order], np.asarray(rgb)[order]


def _read_back(path: Path, xyz: np.ndarray, rgb: np.ndarray) -> dict:
    """What open3d reads from ``path`` against the points written: count, max coordinate error, colours equal."""
    import open3d as o3d

    cloud = o3d.io.read_point_cloud(str(path))
    got_xyz = np.asarray(cloud.points)
    got_rgb = np.round(np.asarray(cloud.colors) * 255.0).astype(np.uint8).reshape(-1, 3)
    same = len(got_xyz) == len(xyz)
    if same and len(xyz):
        (a, ca), (b, cb) = _sorted_cloud(got_xyz, got_rgb), _sorted_cloud(xyz, rgb)
        return {"points_read": len(got_xyz), "max_xyz_error": float(np.abs(a - b).max()),
                "colours_equal": bool(np.array_equal(ca, cb))}
    return {"points_read": len(got_xyz), "max_xyz_error": float("nan"), "colours_equal": same}


def _best_of(fn: Callable[[], object], repeats: int = 3) -> float:
    best = math.inf
    for _ in range(repeats):
        started = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - started)
    return best


def ply_rows(sizes: Sequence[int] = (100_000, 1_000_000)) -> list[dict]:
    """Per size: seconds (best of 3), file size and open3d's reading of each writer's file — from arrays (ours
    :func:`write_ply`, open3d's ``write_point_cloud``) and from a ``pycolmap.Reconstruction`` (ours
    :func:`write_points_ply`, the former Python gathering, pycolmap's ``export_PLY``)."""
    import open3d as o3d

    rows = []
    for n in sizes:
        rng = np.random.default_rng(n)
        xyz = rng.normal(0.0, 5.0, (n, 3))
        rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
        model = pycolmap.Reconstruction()
        for p, c in zip(xyz, rgb):
            model.add_point3D(p, pycolmap.Track(), c)

        def open3d_write(path: Path) -> None:
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
            cloud.colors = o3d.utility.Vector3dVector(rgb / 255.0)
            o3d.io.write_point_cloud(str(path), cloud)

        writers = {"write_ply (arrays)": lambda p: write_ply(p, xyz, rgb),
                   "open3d write_point_cloud (arrays)": open3d_write,
                   "write_points_ply (model)": lambda p: write_points_ply(model, p),
                   "former write_points_ply (model)": lambda p: write_points_ply_python(model, p),
                   "pycolmap export_PLY (model)": lambda p: model.export_PLY(str(p))}
        with tempfile.TemporaryDirectory(prefix="edm_sfm_bench_ply_") as tmp:
            for k, (name, write) in enumerate(writers.items()):
                path = Path(tmp) / f"{k}.ply"
                seconds = _best_of(lambda: write(path))
                rows.append({"points": n, "writer": name, "seconds": seconds, "bytes": path.stat().st_size,
                             **_read_back(path, xyz, rgb)})
    return rows


# --- so3 -----------------------------------------------------------------------------------------


def _per_call_us(fn: Callable[[], object], number: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=3)) / number * 1e6


def _rotvecs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random rotation vectors with angles over (0, pi), some tiny and some near pi."""
    angles = np.concatenate([rng.uniform(0, math.pi, n - 4), [1e-12, 1e-7, math.pi - 1e-9, math.pi]])
    return unit(rng.normal(size=(n, 3))) * angles[:, None]


def so3_rows(number: int = 5000) -> list[dict]:
    """Microseconds per call (best of 3 x ``number``) and the largest entry difference between the two, on the sizes
    the code calls them with: Rodrigues on one 3-vector (localisation's and verification's loops) and on 11
    (:func:`edm_sfm.geometry.two_view.refine_pose`: a Jacobian's 10 steps and the step); Kabsch on 128 minimal
    samples of 2 (a RANSAC batch) and on 2000 inliers (local optimisation, the rotation polish)."""
    rng = np.random.default_rng(0)
    rows = []
    for label, shape in (("rodrigues 1 x 3", None), ("rodrigues 11 x 3", 11)):
        vecs = _rotvecs(rng, 1000)
        one = vecs[0] if shape is None else vecs[:shape]
        diff = float(np.abs(rodrigues_numpy(vecs) - Rotation.from_rotvec(vecs).as_matrix()).max())
        rows += [{"operation": label, "code": "former numpy Rodrigues", "us_per_call":
                  _per_call_us(lambda: rodrigues_numpy(one), number), "max_difference": diff},
                 {"operation": label, "code": "scipy Rotation.from_rotvec", "us_per_call":
                  _per_call_us(lambda: Rotation.from_rotvec(one).as_matrix(), number), "max_difference": diff},
                 {"operation": label, "code": "rotation_from_axis_angle (now)", "us_per_call":
                  _per_call_us(lambda: rotation_from_axis_angle(one), number),
                  "max_difference": float(np.abs(rotation_from_axis_angle(vecs) - rodrigues_numpy(vecs)).max())}]
    truth = Rotation.from_rotvec(unit(rng.normal(size=3)) * 1.1).as_matrix()
    for label, batch, count in (("kabsch 128 x 2", 128, 2), ("kabsch 1 x 2000", None, 2000)):
        a = unit(rng.normal(size=(batch or 1, count, 3)))
        b = unit(a @ truth.T + rng.normal(0.0, 1e-3, a.shape))
        if batch is None:
            a, b = a[0], b[0]

            def library():
                return Rotation.align_vectors(b, a)[0].as_matrix()
        else:
            def library():
                return np.stack([Rotation.align_vectors(y, x)[0].as_matrix() for x, y in zip(a, b)])
        ours, theirs = kabsch(a, b), library()
        diff = float(np.abs(ours - theirs).max())
        repeat = max(number // (50 if batch else 10), 5)
        rows += [{"operation": label, "code": "kabsch (numpy, batched)", "us_per_call":
                  _per_call_us(lambda: kabsch(a, b), repeat), "max_difference": diff},
                 {"operation": label, "code": "scipy align_vectors" + (" (loop)" if batch else ""), "us_per_call":
                  _per_call_us(library, max(repeat // 20, 3) if batch else repeat), "max_difference": diff}]
    return rows


# --- chordal -------------------------------------------------------------------------------------


def synthetic_view_graph(n: int, noise_deg: float, outlier_ratio: float, seed: int):
    """A ring of ``n`` random rotations (each node linked to its 3 next), ``n`` random chords, edge noise
    ``noise_deg`` (angle of a Gaussian rotation vector per axis) and a share of edges turned by a random large
    rotation. Returns (ViewGraph, true cam_from_world rotations, outlier edges)."""
    from ..sfm.view_graph import Edge, ViewGraph

    rng = np.random.default_rng(seed)
    truth = list(rotation_from_axis_angle(rng.normal(0.0, 1.0, (n, 3))))
    pairs = {tuple(sorted((i, (i + d) % n))) for i in range(n) for d in (1, 2, 3)}
    pairs |= {tuple(sorted(int(k) for k in rng.choice(n, 2, replace=False))) for _ in range(n)}
    graph = ViewGraph(names={i: f"v{i}" for i in range(n)}, sizes={}, keypoints={})
    outliers = []
    for i, j in sorted(pairs):
        rotation = rotation_from_axis_angle(rng.normal(0.0, math.radians(noise_deg), 3)) @ truth[j] @ truth[i].T
        if rng.random() < outlier_ratio:
            rotation = rotation_from_axis_angle(unit(rng.normal(size=3)) * rng.uniform(0.5, math.pi)) @ rotation
            outliers.append((i, j))
        graph.edges[(i, j)] = Edge(i, j, rotation, np.zeros(3), np.zeros((0, 2), np.uint32))
    return graph, truth, outliers


def aligned_errors_deg(estimated: dict[int, np.ndarray], truth: Sequence[np.ndarray]) -> np.ndarray:
    """Rotation errors after the best common gauge (``estimated_i ~ truth_i G``, G the chordal mean)."""
    ids = sorted(estimated)
    u, _, vt = np.linalg.svd(sum(truth[i].T @ estimated[i] for i in ids))
    gauge = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return np.array([rotation_angle_deg(estimated[i], truth[i] @ gauge) for i in ids])


def chordal_rows(nodes: Sequence[int] = (30, 100, 200), noises_deg: Sequence[float] = (1.0, 3.0),
                 outlier_ratios: Sequence[float] = (0.0, 0.1), seeds: Sequence[int] = (0, 1, 2)) -> list[dict]:
    """Per (nodes, noise, outlier ratio, initialiser): medians over the seeds of the initialisation's median error,
    the median and largest error after :func:`edm_sfm.sfm.rotations.refine_rotations` from it, and its seconds."""
    from ..sfm.rotations import chordal_rotations, refine_rotations

    inits = {"former dense lstsq": chordal_lstsq, "chordal_rotations (gtsam InitializePose3)": chordal_rotations}
    rows = []
    for n in nodes:
        for noise in noises_deg:
            for ratio in outlier_ratios:
                found: dict[str, list] = {k: [] for k in inits}
                for seed in seeds:
                    graph, truth, _ = synthetic_view_graph(n, noise, ratio, seed)
                    for name, init in inits.items():
                        started = time.perf_counter()
                        start = init(graph)
                        seconds = time.perf_counter() - started
                        refined = aligned_errors_deg(refine_rotations(graph, start), truth)
                        found[name].append((float(np.median(aligned_errors_deg(start, truth))),
                                            float(np.median(refined)), float(refined.max()), seconds))
                for name, values in found.items():
                    init_err, med, worst, seconds = (float(np.median(v)) for v in zip(*values))
                    rows.append({"nodes": n, "edges": len(graph.edges), "noise_deg": noise, "outlier_ratio": ratio,
                                 "initialiser": name, "init_median_deg": init_err, "refined_median_deg": med,
                                 "refined_max_deg": worst, "init_seconds": seconds})
    return rows
