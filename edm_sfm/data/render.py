"""The ray-cast ERP renderer of synthetic scenes (:mod:`edm_sfm.data.mesh`): :func:`render_view` /
:func:`render_erp` give RGB (anti-aliased on geometric edges, mip-mapped texture lookup, Lambert + shadows + soft
ambient occlusion), depth (distance along the ray) and normals, with ``open3d.t.geometry.RaycastingScene``."""

from __future__ import annotations

import functools
import math
import os
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from edm_sfm import sphere
from edm_sfm.data import textures as tx
from edm_sfm.data.mesh import Scene
from edm_sfm.data.textures import Material
from edm_sfm.geometry.poses import camera_center


@functools.lru_cache(maxsize=4)
def _bearings(width: int, height: int) -> np.ndarray:
    grid = sphere.bearing_grid(width, height)
    grid.setflags(write=False)
    return grid


def first_surface(raycaster, centre: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) bool: each world point is the first surface that ``raycaster`` (an open3d ``RaycastingScene``) hits
    on the ray from ``centre`` to it, within 1 cm + 0.1 % of its distance (visibility from a camera centre)."""
    import open3d as o3d

    d = points - centre
    dist = np.linalg.norm(d, axis=1)
    rays = np.concatenate([np.broadcast_to(centre, d.shape), d / dist[:, None]], axis=1).astype(np.float32)
    hit = raycaster.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    return np.abs(hit - dist) < 0.01 + 1e-3 * dist


def cast_rays_world(scene: Scene, cam_from_world_R: np.ndarray, cam_from_world_t: np.ndarray,
                    bearings: np.ndarray) -> dict[str, np.ndarray]:
    """Cast rays along camera-frame unit ``bearings`` (..., 3). Returns world ``origin`` (3,), ``dirs`` (..., 3)
    unit float32, ``t`` (...) float32 hit distance (inf on a miss), ``tri`` (...) triangle id (-1 on a miss) and
    ``bary`` (..., 2) the barycentric coordinates of the hit on vertices 1 and 2 of the triangle."""
    import open3d as o3d

    R = np.asarray(cam_from_world_R, np.float64)
    origin = camera_center(R, np.asarray(cam_from_world_t, np.float64))
    dirs = (bearings @ R).astype(np.float32)  # row form of R.T @ bearing
    rays = np.concatenate([np.broadcast_to(origin.astype(np.float32), dirs.shape), dirs], axis=-1)
    hits = scene.raycaster().cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays.reshape(-1, 6))))
    shape = dirs.shape[:-1]
    tri = hits["primitive_ids"].numpy().astype(np.int64).reshape(shape)
    tri[tri == o3d.t.geometry.RaycastingScene.INVALID_ID] = -1
    return {"origin": origin, "dirs": dirs, "t": hits["t_hit"].numpy().reshape(shape), "tri": tri,
            "bary": hits["primitive_uvs"].numpy().reshape(shape + (2,))}


def cast_erp_rays(scene: Scene, cam_from_world_R: np.ndarray, cam_from_world_t: np.ndarray,
                  width: int, height: int) -> dict[str, np.ndarray]:
    """Cast one ray per ERP pixel centre (:func:`cast_rays_world`; arrays (H, W, ...))."""
    return cast_rays_world(scene, cam_from_world_R, cam_from_world_t, _bearings(width, height))


def _edge_pixels(scene: Scene, hits: dict[str, np.ndarray], max_angle_deg: float = 2.0,
                 max_offset: float = 0.01) -> np.ndarray:
    """(row, col) (E, 2) of pixels whose 4-neighbourhood (wrapping in azimuth) crosses a geometric edge: another
    material, another plane (normal or offset), or a miss."""
    tri = hits["tri"]
    valid = tri >= 0
    safe = np.where(valid, tri, 0)
    normals = np.take(scene.normals(), safe, axis=0)
    points = hits["origin"].astype(np.float32) + hits["t"][..., None] * hits["dirs"]
    offset = np.einsum("hwc,hwc->hw", normals, np.where(valid[..., None], points, 0))
    material = np.where(valid, np.take(scene.mesh.material_ids, safe), -1)
    cos_max = math.cos(math.radians(max_angle_deg))
    edge = np.zeros(tri.shape, bool)
    for axis, shift in ((0, 1), (1, 1), (1, -1)):  # down (no wrap across the poles), right and left (wrap)
        if axis == 0:
            a, b = slice(None, -1), slice(1, None)
            diff = ((material[a] != material[b]) | (np.einsum("hwc,hwc->hw", normals[a], normals[b]) < cos_max)
                    | (np.abs(offset[a] - offset[b]) > max_offset))
            edge[a] |= diff
            edge[b] |= diff
        else:
            m2, n2, o2 = (np.roll(x, shift, axis=1) for x in (material, normals, offset))
            edge |= ((material != m2) | (np.einsum("hwc,hwc->hw", normals, n2) < cos_max)
                     | (np.abs(offset - o2) > max_offset))
    return np.argwhere(edge)


def _bilinear_wrap(texture: np.ndarray, uv_m: np.ndarray, size_m: tuple[float, float]) -> np.ndarray:
    """Bilinear, repeating lookup of metric coordinates (N, 2) -> float32 (N, 3) in [0, 255]."""
    h, w = texture.shape[:2]
    n, cols = len(uv_m), 4096
    rows = -(-n // cols)
    maps = np.zeros((2, rows * cols), np.float32)
    maps[0, :n] = np.mod(uv_m[:, 0] * (1.0 / size_m[0]), 1.0) * w - 0.5
    maps[1, :n] = np.mod(uv_m[:, 1] * (1.0 / size_m[1]), 1.0) * h - 0.5
    maps = maps.reshape(2, rows, cols)
    out = cv2.remap(texture, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return out.reshape(-1, 3)[:n].astype(np.float32)


def sample_material(material: Material, uv_m: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
    """Trilinear (mip-mapped) albedo in [0, 1] (N, 3) at metric coordinates for a pixel footprint (N,) metres."""
    levels = material.pyramid()
    level = np.log2(np.maximum(footprint_m * np.float32(material.texels_per_m), 1e-6))
    np.clip(level, 0.0, len(levels) - 1.0, out=level)
    base = level.astype(np.int64)  # floor, as level >= 0
    frac = (level - base)[:, None]
    out = np.empty((len(uv_m), 3), np.float32)
    for lv in np.unique(base):
        sel = base == lv
        uv = np.compress(sel, uv_m, axis=0)
        colour = _bilinear_wrap(levels[lv], uv, material.size_m)
        if lv + 1 < len(levels):
            colour += np.compress(sel, frac, axis=0) * (_bilinear_wrap(levels[lv + 1], uv, material.size_m) - colour)
        out[sel] = colour
    return out * np.float32(1.0 / 255.0)


def _hit_normals(scene: Scene, tri: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """World normals (N, 3) float32 of hit triangles ``tri`` (N,), flipped to face the rays ``dirs``."""
    normals = np.take(scene.normals(), tri, axis=0)
    cos = np.einsum("ij,ij->i", normals, dirs)
    normals *= np.where(cos > 0, np.float32(-1.0), np.float32(1.0))[:, None]
    return normals


def albedo_hits(scene: Scene, hits: dict[str, np.ndarray], ray_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Mip-mapped albedo (H, W, 3) float32 in [0, 1] of ray hits (black on a miss) and an emissive mask (H, W);
    ``ray_angle`` is the ray spacing (rad), which sets the texture footprint."""
    shape = hits["t"].shape
    tri_all = hits["tri"].ravel()
    t_all, dirs_all, bary_all = hits["t"].ravel(), hits["dirs"].reshape(-1, 3), hits["bary"].reshape(-1, 2)
    hit = np.flatnonzero(tri_all >= 0)
    material_all = np.take(scene.mesh.material_ids, np.take(tri_all, hit))
    order = np.argsort(material_all, kind="stable")
    starts = np.searchsorted(material_all[order], np.arange(len(scene.materials) + 1))
    rgb = np.zeros((tri_all.size, 3), np.float32)
    emissive = np.zeros(tri_all.size, bool)
    for mid, (a, b) in enumerate(zip(starts[:-1], starts[1:])):
        if b == a:
            continue
        material = scene.materials[mid]
        pixels = np.take(hit, order[a:b])  # ascending, so the gathers below stay cache-friendly
        tri = np.take(tri_all, pixels)
        t = np.take(t_all, pixels)
        dirs = np.take(dirs_all, pixels, axis=0)
        bary = np.take(bary_all, pixels, axis=0)
        cos = np.abs(np.einsum("ij,ij->i", np.take(scene.normals(), tri, axis=0), dirs))
        frames = np.take(scene.uv_frames(), tri, axis=0)  # corner 0, edge 0->1, edge 0->2
        uv = frames[:, 0] + bary[:, :1] * frames[:, 1] + bary[:, 1:] * frames[:, 2]
        footprint = t * np.float32(ray_angle) / np.sqrt(np.maximum(cos, np.float32(0.05)))
        rgb[pixels] = sample_material(material, uv, footprint)
        emissive[pixels] = material.emissive
    return rgb.reshape(shape + (3,)), emissive.reshape(shape)


def _tangent_directions(normals: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Hemisphere directions (K, 3) given in a local frame (x, y tangent, z normal) -> world (N, K, 3).

    The tangent frame depends on the normal only, so the result is a function of the surface point
    (view-independent shading)."""
    ref = np.where(np.abs(normals[:, 1:2]) < 0.9, np.float32([[0, 1, 0]]), np.float32([[0, 0, 1]]))
    tx_ = np.cross(ref, normals)
    tx_ /= np.linalg.norm(tx_, axis=1, keepdims=True)
    basis = np.stack([tx_, np.cross(normals, tx_), normals], axis=1).astype(np.float32)  # (N, 3, 3) rows
    return np.matmul(directions[None], basis)


# Four fixed hemisphere directions (local frame, z = normal) for ambient occlusion, 50° from the normal.
_AO_DIRS = np.array([[math.sin(0.87) * math.cos(b), math.sin(0.87) * math.sin(b), math.cos(0.87)]
                     for b in (0.4, 0.4 + math.pi / 2, 0.4 + math.pi, 0.4 + 1.5 * math.pi)], np.float32)


def ambient_occlusion(scene: Scene, points: np.ndarray, normals: np.ndarray, radius: float = 0.6) -> np.ndarray:
    """Soft occlusion (N,) in [0, 1] (0 = open, 1 = fully enclosed): mean of ``1 - hit distance / radius`` over
    fixed hemisphere rays, so corners and the floor under furniture darken smoothly and view-independently."""
    import open3d as o3d

    dirs = _tangent_directions(normals, _AO_DIRS)  # (N, K, 3)
    origins = np.broadcast_to((points + np.float32(1e-3) * normals)[:, None], dirs.shape)
    rays = np.concatenate([origins, dirs], axis=-1).reshape(-1, 6)
    t = scene.raycaster().cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays)))["t_hit"].numpy()
    closeness = np.clip(1.0 - t / np.float32(radius), 0.0, 1.0)  # inf (a miss) -> 0
    return closeness.reshape(dirs.shape[:2]).mean(1)


def irradiance(scene: Scene, points: np.ndarray, normals: np.ndarray, shadows: bool = True) -> np.ndarray:
    """Ambient + Lambert irradiance (N, 3) float32 from the point lights, with ray-cast hard shadows."""
    import open3d as o3d

    out = np.full((len(points), 3), scene.ambient, np.float32)
    rays = np.empty((len(points), 6), np.float32)
    for light in scene.lights:
        to_light = light.position.astype(np.float32) - points
        dist2 = np.einsum("ij,ij->i", to_light, to_light)
        gain = np.einsum("ij,ij->i", normals, to_light)
        np.maximum(gain, 0.0, out=gain)
        gain /= np.sqrt(dist2) * (1.0 + dist2 * np.float32(1.0 / light.falloff_m**2))
        if shadows:
            offset = np.float32(1e-3) * normals
            np.add(points, offset, out=rays[:, :3])
            np.subtract(to_light, offset, out=rays[:, 3:])
            gain[scene.raycaster().test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=0.999).numpy()] = 0.0
        out += gain[:, None] * np.asarray(light.intensity, np.float32)
    return out


def _surface_points(scene: Scene, hits: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat indices of the hit rays, their world points (N, 3) and normals facing the rays (N, 3)."""
    tri_all = hits["tri"].ravel()
    hit = np.flatnonzero(tri_all >= 0)
    dirs = np.take(hits["dirs"].reshape(-1, 3), hit, axis=0)
    normals = _hit_normals(scene, np.take(tri_all, hit), dirs)
    points = hits["origin"].astype(np.float32) + np.take(hits["t"].ravel(), hit)[:, None] * dirs
    return hit, points, normals


def light_hits(scene: Scene, hits: dict[str, np.ndarray], shadows: bool = True, occlusion: float = 0.0) -> np.ndarray:
    """Irradiance (H, W, 3) float32 at ray hits (0 on a miss), darkened by ``occlusion`` x ambient occlusion."""
    hit, points, normals = _surface_points(scene, hits)
    light = irradiance(scene, points, normals, shadows)
    if occlusion > 0:
        light *= (1.0 - np.float32(occlusion) * ambient_occlusion(scene, points, normals))[:, None]
    out = np.zeros((hits["tri"].size, 3), np.float32)
    out[hit] = light
    return out.reshape(hits["t"].shape + (3,))


def occlusion_hits(scene: Scene, hits: dict[str, np.ndarray]) -> np.ndarray:
    """:func:`ambient_occlusion` (H, W) float32 at ray hits (0 on a miss)."""
    hit, points, normals = _surface_points(scene, hits)
    out = np.zeros(hits["tri"].size, np.float32)
    out[hit] = ambient_occlusion(scene, points, normals)
    return out.reshape(hits["t"].shape)


def _map_bands(scene: Scene, fn, hits: dict[str, np.ndarray], threads: int):
    """``fn(hits_band)`` on horizontal bands in a thread pool (numpy and open3d release the GIL), results
    concatenated along rows; the result does not depend on ``threads``. ``fn`` may return a tuple."""
    if threads <= 1:
        return fn(hits)
    rows = hits["t"].shape[0]
    edges = np.linspace(0, rows, 2 * threads + 1).astype(int)

    def band(k: int):
        sl = slice(edges[k], edges[k + 1])
        return fn({key: (v if key == "origin" else v[sl]) for key, v in hits.items()})

    scene.raycaster(), scene.normals(), scene.uv_frames()  # build caches before the threads share them
    with ThreadPoolExecutor(threads) as pool:
        parts = list(pool.map(band, range(len(edges) - 1)))
    if isinstance(parts[0], tuple):
        return tuple(np.concatenate(p) for p in zip(*parts))
    return np.concatenate(parts)


def _lighting(scene: Scene, R: np.ndarray, t: np.ndarray, centre: dict[str, np.ndarray], edges: np.ndarray,
              shadows: bool, occlusion: float, scale: int, threads: int) -> np.ndarray:
    """Irradiance (H, W, 3) at the pixel-centre hits ``centre``: exact, or (``scale`` > 1) direct light upsampled
    from a ``scale`` x coarser ray grid and exact at the ``edges`` pixels, times ambient occlusion upsampled from a
    ``2 scale`` x coarser grid (it varies slowly)."""
    height, width = centre["t"].shape
    if scale <= 1:
        return _map_bands(scene, lambda h: light_hits(scene, h, shadows, occlusion), centre, threads)
    shade = lambda h: light_hits(scene, h, shadows)  # noqa: E731

    def upsampled(fn, k: int) -> np.ndarray:
        coarse = cast_erp_rays(scene, R, t, max(1, width // k), max(1, height // k))
        return cv2.resize(_map_bands(scene, fn, coarse, threads), (width, height), interpolation=cv2.INTER_LINEAR)

    light = upsampled(shade, scale)
    # pixels whose coarse neighbours may lie on another surface: the fine edges, dilated
    exact = np.zeros((height, width), np.uint8)
    exact[edges[:, 0], edges[:, 1]] = 1
    exact = cv2.dilate(exact, np.ones((scale + 1, scale + 1), np.uint8)).astype(bool) & (centre["tri"] >= 0)
    rows, cols = np.nonzero(exact)
    light[rows, cols] = shade({k: (v if k == "origin" else v[rows, cols]) for k, v in centre.items()})
    if occlusion > 0:
        light *= (1.0 - np.float32(occlusion) * upsampled(lambda h: occlusion_hits(scene, h), 2 * scale))[..., None]
    return light


def nadir_blob(hits: dict[str, np.ndarray], radius: float, gap: float = 0.25) -> np.ndarray:
    """Distance along each ray (H, W) to a horizontal disc of ``radius`` metres centred ``gap`` metres under the
    camera (the top of the tripod or monopod it stands on: a blob at the nadir); inf where a ray misses it.
    A pole below the disc would be hidden by it, as the camera sits on its axis."""
    dirs = hits["dirs"]
    down = np.maximum(dirs[..., 1], np.float32(1e-9))
    t = np.float32(gap) / down
    inside = (dirs[..., 1] > 0) & (np.hypot(dirs[..., 0], dirs[..., 2]) * t <= radius)
    return np.where(inside, t, np.inf).astype(np.float32)


def render_view(scene: Scene, cam_from_world_R: np.ndarray, cam_from_world_t: np.ndarray, width: int = 1024,
                height: int = 512, supersample: int = 2, shadows: bool = True, occlusion: float = 0.0,
                tripod_radius: float = 0.0, normals: bool = False, light_scale: int = 1,
                threads: int | None = None) -> dict[str, np.ndarray]:
    """Render an ERP panorama of ``scene`` from the camera ``X_cam = R X_world + t``.

    Albedo is ray-cast at ``supersample`` x the resolution and box-averaged (anti-aliasing; textures are also
    mip-mapped); lighting (point lights, hard shadows, ``occlusion`` x soft ambient occlusion) is computed once
    per pixel centre, or with ``light_scale`` = k > 1 on a k times coarser ray grid, bilinearly upsampled, and
    exactly at pixels on geometric edges (ambient occlusion on a 2k times coarser grid; k = 2 is about twice as
    fast and softens shadows). Depth is the hit distance along the ray through each pixel centre. ``tripod_radius`` > 0
    adds a dark disc of that radius 0.25 m under the camera (a tripod top; in colour and depth). ``threads`` (default:
    the CPU count, at most 8) does not change the result.
    Returns ``rgb`` float32 (H, W, 3) in [0, 1], ``depth`` float32 (H, W) metres (0 on a miss) and, with
    ``normals``, ``normals`` float32 (H, W, 3): unit surface normals in the camera frame facing the camera.
    """
    ss = int(supersample)
    threads = min(8, os.cpu_count() or 1) if threads is None else int(threads)
    R = np.asarray(cam_from_world_R, np.float64)
    for material in scene.materials:
        material.pyramid()
    centre = cast_erp_rays(scene, R, cam_from_world_t, width, height)
    edges = _edge_pixels(scene, centre)
    light = _lighting(scene, R, cam_from_world_t, centre, edges, shadows, occlusion, light_scale, threads)
    albedo, emissive = _map_bands(scene, lambda h: albedo_hits(scene, h, math.pi / height), centre, threads)
    rgb = albedo * np.where(emissive[..., None], np.float32(1.0), light)
    if ss > 1 and len(edges):  # adaptive supersampling: re-cast ss x ss rays in pixels on geometric edges
        offsets = (np.arange(ss) + 0.5) / ss
        sub = np.stack(np.meshgrid(offsets, offsets), -1).reshape(-1, 2)  # (ss*ss, 2) (du, dv)
        uv = edges[:, None, ::-1].astype(np.float64) + sub[None]  # (E, ss*ss, 2) (u, v)
        fine = cast_rays_world(scene, R, cam_from_world_t, sphere.pixel_to_bearing(uv, width, height))
        sub_albedo, sub_emissive = albedo_hits(scene, fine, math.pi / (height * ss))
        pixel_light = light[edges[:, 0], edges[:, 1]][:, None]
        rgb[edges[:, 0], edges[:, 1]] = (sub_albedo * np.where(sub_emissive[..., None], np.float32(1.0),
                                                                pixel_light)).mean(1)
    t = np.where(centre["tri"] >= 0, centre["t"], np.inf).astype(np.float32)
    out: dict[str, np.ndarray] = {}
    if tripod_radius > 0:
        pole = nadir_blob(centre, tripod_radius)
        on_pole = pole < t
        t = np.minimum(t, pole)
        cover = cv2.GaussianBlur(on_pole.astype(np.float32), (3, 3), 0.6)  # a soft silhouette
        rgb = rgb * (1.0 - cover[..., None]) + cover[..., None] * np.float32([0.07, 0.07, 0.08])
    else:
        on_pole = np.zeros(t.shape, bool)
    out["rgb"] = np.clip(rgb, 0.0, 1.0)
    out["depth"] = np.where(np.isfinite(t), t, 0.0).astype(np.float32)
    if normals:
        n = np.zeros(t.shape + (3,), np.float32)
        hit = (centre["tri"] >= 0) & ~on_pole
        n[hit] = _hit_normals(scene, centre["tri"][hit], centre["dirs"][hit])
        n[on_pole] = (0.0, -1.0, 0.0)  # the disc faces up
        out["normals"] = (n @ R.T.astype(np.float32)).astype(np.float32)  # row form of R @ n
    return out


def render_erp(scene: Scene, cam_from_world_R: np.ndarray, cam_from_world_t: np.ndarray, width: int = 1024,
               height: int = 512, supersample: int = 2, shadows: bool = True,
               threads: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render_view` without extras: ``(rgb uint8 (H, W, 3), depth float32 (H, W))``."""
    view = render_view(scene, cam_from_world_R, cam_from_world_t, width, height, supersample, shadows,
                       threads=threads)
    return tx.to_uint8(view["rgb"]), view["depth"]
