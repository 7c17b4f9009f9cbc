"""From fused ERP depth maps to one coloured point cloud and a mesh (open3d)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d

from ..fileio import atomic_path
from ..sphere import bearing_grid


def depth_to_points(
    depth: np.ndarray, rgb: np.ndarray, rotation: np.ndarray, translation: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) and colours (N, 3) uint8 of the valid pixels of an ERP depth map.

    ``depth`` is along the rays (H, W); ``rgb`` the panorama at the same size; (R, t) its cam_from_world.
    """
    height, width = depth.shape
    valid = depth > 0
    rays = bearing_grid(width, height)[valid]
    points_cam = rays * depth[valid][:, None]
    points_world = (points_cam - np.asarray(translation)) @ np.asarray(rotation)  # R^T (X - t), row form
    return points_world, rgb[valid]


def point_cloud(points: np.ndarray, colors: np.ndarray) -> o3d.geometry.PointCloud:
    """An open3d cloud from (N, 3) points and uint8 colours."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    cloud.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64) / 255.0)
    return cloud


def clean_cloud(
    cloud: o3d.geometry.PointCloud, voxel_size: float, camera_centres: np.ndarray, neighbours: int = 20,
    std_ratio: float = 2.0,
) -> o3d.geometry.PointCloud:
    """Voxel down-sampling, statistical outlier removal, and normals turned towards the nearest camera
    (every point was seen from a camera, so its surface faces one)."""
    if voxel_size > 0:
        cloud = cloud.voxel_down_sample(voxel_size)
    if len(cloud.points) > neighbours:
        cloud, _ = cloud.remove_statistical_outlier(nb_neighbors=neighbours, std_ratio=std_ratio)
    if len(cloud.points) >= 3:
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=max(voxel_size, 1e-3) * 4, max_nn=30))
        points, normals = np.asarray(cloud.points), np.asarray(cloud.normals)
        centres = np.asarray(camera_centres, dtype=np.float64).reshape(-1, 3)
        for start in range(0, len(points), 65536):  # chunks bound the (chunk x cameras) distance table
            p = points[start : start + 65536]
            nearest = np.argmin(((p[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
            flip = np.einsum("ij,ij->i", normals[start : start + 65536], centres[nearest] - p) < 0
            normals[start : start + 65536][flip] *= -1
        cloud.normals = o3d.utility.Vector3dVector(normals)
    return cloud


def poisson_mesh(cloud: o3d.geometry.PointCloud, depth: int = 9,
                 density_quantile: float = 0.02) -> o3d.geometry.TriangleMesh:
    """Screened Poisson surface of a cloud with normals; the least supported vertices are trimmed."""
    mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=depth)
    densities = np.asarray(densities)
    if len(densities):
        mesh.remove_vertices_by_mask(densities < np.quantile(densities, density_quantile))
    if mesh.has_vertex_colors():  # Poisson extrapolates colours beyond [0, 1]
        mesh.vertex_colors = o3d.utility.Vector3dVector(np.clip(np.asarray(mesh.vertex_colors), 0.0, 1.0))
    return mesh


def write_cloud(path: str | Path, cloud: o3d.geometry.PointCloud) -> None:
    """Binary PLY, written atomically."""
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=False):
            raise OSError(f"could not write {path}")


def write_mesh(path: str | Path, mesh: o3d.geometry.TriangleMesh) -> None:
    """Binary PLY, written atomically."""
    with atomic_path(path) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False):
            raise OSError(f"could not write {path}")
