"""Dense-mapping benchmark on the bundled synthetic sample (true mesh, depth and poses known).

``edm-sfm bench dense [--weights W] [--json]``: reconstruct the sample with ``reconstruct``'s defaults, run
``dense`` with EDM on that model, align the model to the truth by a Sim(3) of the camera centres, then
measure against the true mesh: accuracy (distance of points to the surface: median and 90th
percentile), completeness (fraction of surface samples within 5 cm of a point), per-panorama depth
AbsRel against the rendered depth, points per minute — for the dense cloud and for the sparse points.
With ``--json`` the last line is one JSON object (``completeness``, ``accuracy_median_m``,
``points``, ...). ``--matcher oracle`` replaces EDM by the true correspondences (from the rendered depth and
poses) at the same resolution: the ceiling of the dense stage itself, whatever the matcher. ``--scene DIR``
measures on a scene written by ``edm-sfm data synth`` instead (e.g. one with ``--finish textureless``), on
its true poses (no SfM, so no sparse comparison): the dense stage alone on other rooms.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from ..colmap.mapping import points_arrays, registered_poses
from ..data.correspondence import gt_warp
from ..data.render import first_surface
from ..data.sample import make_sample
from ..errors import InputError
from ..geometry.poses import camera_center
from ..geometry.similarity import align_sim3, apply_sim3
from ..images import read_rgb

COMPLETENESS_RADIUS_M = 0.05


def surface_metrics(points: np.ndarray, mesh_path: Path, samples: int = 200_000,
                    centres: np.ndarray | None = None) -> dict:
    """Accuracy of ``points`` (N, 3, true frame) against a mesh and the completeness of the mesh.

    With camera ``centres`` (true frame) also ``completeness_visible``: the completeness of the part of the
    surface that at least one camera sees (under furniture or behind it nothing can be reconstructed), and
    ``visible_fraction``, that part's share of the surface."""
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    distance = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy() if len(points) else []
    surface = mesh.sample_points_uniformly(samples)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    gap = np.asarray(surface.compute_point_cloud_distance(cloud)) if len(points) else np.full(samples, np.inf)
    out = {
        "points": int(len(points)),
        "accuracy_median_m": float(np.median(distance)) if len(points) else float("nan"),
        "accuracy_p90_m": float(np.quantile(distance, 0.9)) if len(points) else float("nan"),
        "completeness": float(np.mean(gap < COMPLETENESS_RADIUS_M)),
    }
    if centres is not None:
        samples = np.asarray(surface.points)
        visible = np.any([first_surface(scene, c, samples) for c in centres], axis=0)
        out["visible_fraction"] = float(visible.mean())
        out["completeness_visible"] = float(np.mean(gap[visible] < COMPLETENESS_RADIUS_M)) if visible.any() else 0.0
    return out


def depth_absrel(depth_dir: Path, truth_dir: Path, scale: float) -> float:
    """Median over panoramas of the mean |d - d_gt| / d_gt on pixels with both depths (model depth x scale)."""
    values = []
    for path in sorted(depth_dir.glob("*.npy")):
        if path.name.endswith(".confidence.npy"):
            continue
        ours = np.load(path) * scale
        image = path.name.removesuffix(".npy")  # the dense outputs are named by the whole image name
        truth = np.load(truth_dir / f"{Path(image).stem}.npy")  # the data engine's by its stem
        truth = cv2.resize(truth, (ours.shape[1], ours.shape[0]), interpolation=cv2.INTER_NEAREST)
        both = (ours > 0) & (truth > 0)
        if both.any():
            values.append(float(np.mean(np.abs(ours[both] - truth[both]) / truth[both])))
    return float(np.median(values)) if values else float("nan")


class GroundTruthMatcher:
    """The dense-matcher protocol answered with the sample's true correspondences at ``width`` (an oracle).

    Images are recognised by their pixels (the pipeline hands over arrays read with :func:`read_rgb` at the
    same width), so the pipeline runs unchanged."""

    def __init__(self, sample: dict, width: int) -> None:
        height, folder = width // 2, Path(sample["out_dir"])
        self.names, self.depth, self.poses = {}, {}, sample["poses"]
        for name in sample["names"]:
            self.names[self._key(read_rgb(folder / "images" / name, width))] = name
            depth = np.load(folder / "depth" / f"{Path(name).stem}.npy")
            self.depth[name] = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)

    @staticmethod
    def _key(rgb: np.ndarray) -> str:
        return hashlib.sha1(np.ascontiguousarray(rgb).tobytes()).hexdigest()

    def dense(self, rgb_a: np.ndarray, rgb_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.names[self._key(rgb_a)], self.names[self._key(rgb_b)]
        flow, certain = gt_warp(self.depth[a], self.depth[b], self.poses[a], self.poses[b])
        return flow, certain.astype(np.float32)


def _dense_matcher(matcher: str, sample: dict, width: int, weights: Path | None):
    """The oracle of ``sample`` or the EDM matcher in its dense mode."""
    if matcher == "oracle":
        return GroundTruthMatcher(sample, width)
    from ..matching import load_matcher

    return load_matcher("edm", sample="dense", **({"weights": weights} if weights else {}))


def _scene_sample(scene: Path) -> dict:
    """A data-engine scene folder in the shape :func:`make_sample` returns (images, depth, poses, mesh)."""
    from ..data.pose_files import load_poses

    if not (scene / "scene.ply").exists() or not (scene / "sparse").is_dir():
        raise InputError(f"{scene}: not a scene written by `edm-sfm data synth` (needs scene.ply and sparse/)")
    poses = load_poses(scene)
    return {"out_dir": scene, "names": sorted(poses), "poses": poses}


def run_scene_bench(scene: Path, work: Path, weights: Path | None, progress: bool = False, matcher: str = "edm",
                    options=None) -> dict:
    """The dense stage on a data-engine scene with its true poses; metrics as :func:`run_dense_bench`'s
    (without the sparse comparison)."""
    import open3d as o3d

    from ..dense.pipeline import DenseOptions, dense_reconstruct

    sample = _scene_sample(Path(scene))
    dense_options = options or DenseOptions()
    out = work / f"scene-{matcher}"
    shutil.rmtree(out, ignore_errors=True)
    (out / "sparse" / "0").mkdir(parents=True)
    pycolmap.Reconstruction(str(Path(scene) / "sparse")).write(str(out / "sparse" / "0"))
    dense_matcher = _dense_matcher(matcher, sample, dense_options.width, weights)
    dense = dense_reconstruct(out, Path(scene) / "images", dense_matcher, dense_options, progress=progress)
    points = np.asarray(o3d.io.read_point_cloud(str(out / "dense" / "points.ply")).points)
    centres = np.array([camera_center(*sample["poses"][n]) for n in sample["names"]])
    return {
        **surface_metrics(points, Path(scene) / "scene.ply", centres=centres),
        "depth_absrel": depth_absrel(out / "dense" / "depth", Path(scene) / "depth", 1.0),
        "points_per_minute": dense["points_per_minute"],
        "dense_seconds": sum(dense["timings_s"].values()),
        "matcher": matcher,
        "scene": str(scene),
        "epipolar_radius": dense_options.epipolar_radius,
    }


def run_dense_bench(work: Path, weights: Path | None, progress: bool = False, matcher: str = "edm",
                    options=None) -> dict:
    """Sample -> SIFT reconstruction -> dense (EDM, or the true matches with ``matcher="oracle"``; ``options``
    a :class:`~edm_sfm.dense.pipeline.DenseOptions`, default its defaults) -> metrics for the dense and the
    sparse points."""
    import open3d as o3d

    from ..dense.pipeline import DenseOptions, dense_reconstruct
    from ..sfm.pipeline import ReconstructOptions, reconstruct

    sample = make_sample(work / "sample")
    out = work / "reconstruction"
    reconstruct(sample["out_dir"] / "images", out, progress=progress)
    model = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    poses = registered_poses(model)
    names = sorted(poses)
    estimated = np.array([camera_center(*poses[n]) for n in names])
    truth = np.array([camera_center(*sample["poses"][n]) for n in names])
    scale, rotation, translation = align_sim3(estimated, truth)

    dense_options = options or DenseOptions()
    dense_matcher = _dense_matcher(matcher, sample, dense_options.width, weights)
    if matcher == "oracle":
        out = work / "oracle"  # the same SIFT model, its own dense folder
        (out / "sparse" / "0").mkdir(parents=True, exist_ok=True)
        model.write(str(out / "sparse" / "0"))
    shutil.rmtree(out / "dense", ignore_errors=True)  # a measurement starts afresh (dense outputs resume)
    dense = dense_reconstruct(out, sample["out_dir"] / "images", dense_matcher, dense_options, progress=progress)
    cloud = o3d.io.read_point_cloud(str(out / "dense" / "points.ply"))
    dense_points = apply_sim3(np.asarray(cloud.points), scale, rotation, translation)
    sparse_points = apply_sim3(points_arrays(model)[0], scale, rotation, translation)
    return {
        **surface_metrics(dense_points, sample["out_dir"] / "scene.ply", centres=truth),
        "depth_absrel": depth_absrel(out / "dense" / "depth", sample["out_dir"] / "depth", scale),
        "points_per_minute": dense["points_per_minute"],
        "dense_seconds": sum(dense["timings_s"].values()),
        "sparse": {**surface_metrics(sparse_points, sample["out_dir"] / "scene.ply", centres=truth),
                   "matcher": f"{ReconstructOptions().matcher} + {ReconstructOptions().mapper}"},
        "matcher": matcher,
        "epipolar_radius": dense_options.epipolar_radius,
    }


def format_table(result: dict) -> str:
    rows = [(f"dense ({result.get('matcher', 'edm')})", result)]
    if "sparse" in result:
        rows.append((f"sparse ({result['sparse'].get('matcher', 'reconstruct defaults')})", result["sparse"]))
    lines = [f"{'points':<24} {'count':>9} {'acc. median':>12} {'acc. p90':>10} {'complete @5cm':>14} "
             f"{'of visible':>11}"]
    for label, r in rows:
        lines.append(f"{label:<24} {r['points']:>9} {r['accuracy_median_m']:>11.4f}m {r['accuracy_p90_m']:>9.4f}m "
                     f"{r['completeness']:>14.3f} {r.get('completeness_visible', float('nan')):>11.3f}")
    lines.append(f"depth AbsRel {result['depth_absrel']:.4f} | {result['points_per_minute']:.0f} points per minute | "
                 f"{result.get('visible_fraction', float('nan')):.3f} of the true surface is seen by a camera")
    return "\n".join(lines)
