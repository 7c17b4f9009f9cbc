"""Deterministic synthetic indoor ERP scenes: textured triangle meshes, a ray-cast ERP renderer, the bundled sample.

World frame (the same handedness as the camera frame of :mod:`edm_sfm.sphere`): x right / east, **y down (gravity along
+y)**, z forward / north, metres. The floor is the plane y = 0, so a camera 1.5 m above the floor has
y = -1.5 and the ceiling of a 2.7 m room is y = -2.7. A level camera with ``cam_from_world`` rotation I
therefore sees the floor at the bottom of its ERP image. Poses are ``cam_from_world``:
``X_cam = R @ X_world + t``; the camera centre is ``-R.T @ t``.

Pieces (reused by the larger data engine):

* :class:`Mesh` - triangles with per-triangle material ids and per-corner texture coordinates in metres;
  builders :func:`rectangle`, :func:`box`, :func:`room`, :func:`cylinder`, and :meth:`Mesh.concat`.
* :class:`Scene` - a mesh, its :class:`~edm_sfm.data.textures.Material` list, point lights and ambient light.
* :func:`render_view` / :func:`render_erp` - RGB (anti-aliased, mip-mapped texture lookup, Lambert + shadows +
  soft ambient occlusion), depth (distance along the ray) and normals with ``open3d.t.geometry.RaycastingScene``.
* :func:`sample_scene`, :func:`sample_trajectory`, :func:`make_sample`, :func:`load_poses` - the bundled sample.
"""

from __future__ import annotations

import functools
import json
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from edm_sfm import sphere
from edm_sfm.data import textures as tx
from edm_sfm.data.pose_files import write_gt_model
from edm_sfm.data.textures import Material
from edm_sfm.fileio import atomic_path, write_bytes, write_json
from edm_sfm.geometry.poses import camera_center, pose_from_center

WORLD_FRAME = "x right, y down (gravity +y), z forward; metres; floor y = 0, ceiling y = -height"
SCENE_EXTENT = "diagonal of the axis-aligned bounding box of the room, metres"
SAMPLE_VERSION = 1
BOX_FACES = ("-x", "+x", "-y", "+y", "-z", "+z")  # "-y" is the top of a box (y is down), "+y" its bottom
_AXES = {"-x": (0, -1.0), "+x": (0, 1.0), "-y": (1, -1.0), "+y": (1, 1.0), "-z": (2, -1.0), "+z": (2, 1.0)}


# --- geometry ------------------------------------------------------------------------------


@dataclass
class Mesh:
    """Triangles with materials and texture coordinates.

    ``uvs[k, c]`` are the metric (metres) texture coordinates of corner c of triangle k; a material maps them
    to texels through its ``size_m``. Triangle winding is counter-clockwise seen from the visible side:
    ``normal = (v1 - v0) x (v2 - v0)`` points towards the viewer.
    """

    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int64
    uvs: np.ndarray  # (T, 3, 2) float64, metres
    material_ids: np.ndarray  # (T,) int32

    @staticmethod
    def concat(parts: Sequence["Mesh"]) -> "Mesh":
        """One mesh from several (vertex indices re-based)."""
        offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        return Mesh(
            vertices=np.concatenate([p.vertices for p in parts]),
            triangles=np.concatenate([p.triangles + o for p, o in zip(parts, offsets)]),
            uvs=np.concatenate([p.uvs for p in parts]),
            material_ids=np.concatenate([p.material_ids for p in parts]).astype(np.int32),
        )

    def normals(self) -> np.ndarray:
        """Unit triangle normals (T, 3) on the visible side."""
        v = self.vertices[self.triangles]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return sphere.unit(n)


def face_axes(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Texture axes (u, v) of a plane with unit ``normal``, with ``u x v = normal``.

    On vertical faces v points down (+y), so textures stand upright; on horizontal ones v is +-z.
    """
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    up_ref = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([0.0, 0.0, 1.0 if n[1] < 0 else -1.0])
    v = up_ref - (up_ref @ n) * n
    v /= np.linalg.norm(v)
    return np.cross(v, n), v


def uv_transform(uv: np.ndarray, offset: Sequence[float] = (0.0, 0.0), quarter_turns: int = 0,
                 flip: bool = False) -> np.ndarray:
    """Flip (mirror u), rotate by ``quarter_turns`` x 90° and shift metric texture coordinates (..., 2)."""
    uv = np.array(uv, np.float64)
    if flip:
        uv[..., 0] = -uv[..., 0]
    for _ in range(quarter_turns % 4):
        uv = np.stack([-uv[..., 1], uv[..., 0]], axis=-1)
    return uv + np.asarray(offset, np.float64)


def random_uv(rng: np.random.Generator, span: Sequence[float] = (4.0, 4.0)) -> dict:
    """Random ``uv_transform`` arguments: so faces that share a material do not show the same texels."""
    return {"offset": (rng.uniform(0, span[0]), rng.uniform(0, span[1])),
            "quarter_turns": int(rng.integers(4)), "flip": bool(rng.random() < 0.5)}


def rectangle(centre: Sequence[float], normal: Sequence[float], size: tuple[float, float], material: int,
              **uv_args) -> Mesh:
    """A rectangle ``size = (along u, along v)`` metres (see :func:`face_axes`) facing ``normal``.

    ``uv_args`` go to :func:`uv_transform` (offset, quarter_turns, flip).
    """
    u, v = face_axes(np.asarray(normal, np.float64))
    su, sv = size
    corner = np.asarray(centre, np.float64) - 0.5 * su * u - 0.5 * sv * v
    ab = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
    vertices = corner + ab[:, :1] * su * u + ab[:, 1:] * sv * v
    uv = uv_transform(ab * (su, sv), **uv_args)
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    return Mesh(vertices, triangles, uv[triangles], np.full(2, material, np.int32))


def box(lo: Sequence[float], hi: Sequence[float], materials: int | Sequence[int], inward: bool = False,
        rng: np.random.Generator | None = None) -> Mesh:
    """An axis-aligned box from corner ``lo`` to ``hi``: six rectangles facing out (or in, for a room).

    ``materials``: one id or six in :data:`BOX_FACES` order. With ``rng`` each face gets a random texture
    offset / quarter turn / mirror (:func:`random_uv`).
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    ids = [materials] * 6 if isinstance(materials, (int, np.integer)) else list(materials)
    centre, size = 0.5 * (lo + hi), hi - lo
    faces = []
    for name, material in zip(BOX_FACES, ids):
        axis, sign = _AXES[name]
        normal = np.zeros(3)
        normal[axis] = -sign if inward else sign
        c = centre.copy()
        c[axis] = hi[axis] if sign > 0 else lo[axis]
        u, v = face_axes(normal)
        extent = (float(np.abs(u) @ size), float(np.abs(v) @ size))
        faces.append(rectangle(c, normal, extent, int(material), **(random_uv(rng) if rng is not None else {})))
    return Mesh.concat(faces)


def room(width: float, depth: float, height: float, floor: int, ceiling: int,
         walls: int | Sequence[int]) -> Mesh:
    """An empty room, faces pointing inwards: x in [-width/2, width/2], z in [-depth/2, depth/2],
    floor y = 0, ceiling y = -height. ``walls``: one id or four for the walls at -x, +x, -z, +z."""
    w = [walls] * 4 if isinstance(walls, (int, np.integer)) else list(walls)
    ids = (w[0], w[1], ceiling, floor, w[2], w[3])
    return box((-width / 2, -height, -depth / 2), (width / 2, 0.0, depth / 2), ids, inward=True)


def cylinder(base: Sequence[float], radius: float, height: float, material: int, segments: int = 32,
             caps: bool = True) -> Mesh:
    """A vertical cylinder standing on ``base`` (the centre of its bottom disc; it extends to y - height).

    The side's texture coordinates are (arc length, distance below the top); caps use planar (x, z).
    """
    base = np.asarray(base, np.float64)
    angles = np.linspace(0.0, 2 * math.pi, segments + 1)
    ring = np.stack([radius * np.sin(angles), np.zeros_like(angles), radius * np.cos(angles)], axis=1)
    top, bottom = base + ring - (0.0, height, 0.0), base + ring
    vertices = np.concatenate([top, bottom])
    arc = angles * radius
    uv = np.concatenate([np.stack([arc, np.zeros_like(arc)], 1), np.stack([arc, np.full_like(arc, height)], 1)])
    n = segments + 1
    tris = []
    for k in range(segments):  # counter-clockwise seen from outside: normal points outwards
        a, b, c, d = k, k + 1, n + k + 1, n + k
        tris += [[a, b, c], [a, c, d]]
    tris = np.array(tris)
    parts = [Mesh(vertices, tris, uv[tris], np.full(len(tris), material, np.int32))]
    if caps:
        for y_off, down in ((-height, False), (0.0, True)):
            centre = base + (0.0, y_off, 0.0)
            verts = np.concatenate([centre[None], centre + ring[:-1]])
            fan = np.array([[0, 1 + (k + 1) % segments, 1 + k] for k in range(segments)])
            if down:
                fan = fan[:, [0, 2, 1]]
            cap_uv = verts[:, [0, 2]]
            parts.append(Mesh(verts, fan, cap_uv[fan], np.full(segments, material, np.int32)))
    return Mesh.concat(parts)


# --- scene ---------------------------------------------------------------------------------


@dataclass
class PointLight:
    """An isotropic light; irradiance ``intensity * cos / (1 + (d / falloff_m)^2)``, RGB ``intensity``."""

    position: np.ndarray
    intensity: tuple[float, float, float] = (0.6, 0.58, 0.52)
    falloff_m: float = 2.5


@dataclass
class Scene:
    """A textured mesh, its materials, lights and ambient light (view-independent Lambert shading)."""

    mesh: Mesh
    materials: list[Material]
    lights: list[PointLight] = field(default_factory=list)
    ambient: float = 0.42
    _raycaster: object = field(default=None, init=False, repr=False, compare=False)
    _normals: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)
    _uv_frames: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.mesh.vertices.min(0), self.mesh.vertices.max(0)

    def extent(self) -> float:
        """Diagonal of the mesh's axis-aligned bounding box (metres)."""
        lo, hi = self.bounds()
        return float(np.linalg.norm(hi - lo))

    def normals(self) -> np.ndarray:
        """Unit triangle normals (T, 3) float32 (cached)."""
        if self._normals is None:
            self._normals = self.mesh.normals().astype(np.float32)
        return self._normals

    def uv_frames(self) -> np.ndarray:
        """Per triangle (T, 3, 2) float32: uv of corner 0 and the uv edges 0->1, 0->2 (cached)."""
        if self._uv_frames is None:
            uv = self.mesh.uvs
            self._uv_frames = np.stack([uv[:, 0], uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]], 1).astype(np.float32)
        return self._uv_frames

    def raycaster(self):
        """The open3d ``RaycastingScene`` of the mesh (built once)."""
        if self._raycaster is None:
            import open3d as o3d

            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.core.Tensor(self.mesh.vertices.astype(np.float32)),
                             o3d.core.Tensor(self.mesh.triangles.astype(np.uint32)))
            self._raycaster = rc
        return self._raycaster

    def to_open3d(self):
        """A legacy ``open3d.geometry.TriangleMesh`` with per-vertex mean material colours."""
        import open3d as o3d

        colours = np.array([m.mean_colour() for m in self.materials])
        vertex_colour = np.zeros((len(self.mesh.vertices), 3))
        vertex_colour[self.mesh.triangles.ravel()] = np.repeat(colours[self.mesh.material_ids], 3, axis=0)
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.mesh.vertices),
                                         o3d.utility.Vector3iVector(self.mesh.triangles.astype(np.int32)))
        mesh.vertex_colors = o3d.utility.Vector3dVector(vertex_colour)
        mesh.compute_triangle_normals()
        return mesh

    def write_ply(self, path: str | os.PathLike, staging: str | os.PathLike | None = None) -> None:
        """:meth:`to_open3d` as a binary PLY, written atomically (see :func:`edm_sfm.fileio.atomic_path`)."""
        import open3d as o3d

        with atomic_path(path, staging) as tmp:  # open3d picks the format from the suffix, which tmp keeps
            if not o3d.io.write_triangle_mesh(str(tmp), self.to_open3d(), write_ascii=False):
                raise RuntimeError(f"could not write {path}")


class SceneBuilder:
    """Collects materials and mesh parts: ``m = b.material(...)`` then ``b.add(box(..., m))``."""

    def __init__(self) -> None:
        self.materials: list[Material] = []
        self.parts: list[Mesh] = []
        self.lights: list[PointLight] = []

    def material(self, name: str, texture: np.ndarray, size_m: tuple[float, float], emissive: bool = False) -> int:
        self.materials.append(Material(name, texture, size_m, emissive))
        return len(self.materials) - 1

    def add(self, mesh: Mesh) -> None:
        self.parts.append(mesh)

    def light(self, position: Sequence[float], **kwargs) -> None:
        self.lights.append(PointLight(np.asarray(position, np.float64), **kwargs))

    def build(self, ambient: float = 0.42) -> Scene:
        return Scene(Mesh.concat(self.parts), self.materials, self.lights, ambient)


# --- rendering -----------------------------------------------------------------------------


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
            edge |= (material != m2) | (np.einsum("hwc,hwc->hw", normals, n2) < cos_max) | (np.abs(offset - o2) > max_offset)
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
    adds a dark disc of that radius 0.25 m under the camera (a tripod top; in colour and depth). ``threads`` (default: the CPU
    count, at most 8) does not change the result.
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


# --- the bundled sample --------------------------------------------------------------------

ROOM_SIZE = (6.0, 5.0, 2.7)  # width (x), depth (z), height (-y)

# Footprints (x0, z0, x1, z1) of furniture that a walking camera keeps away from.
_OBSTACLES = {
    "sofa": (-1.6, 1.65, 0.4, 2.45),
    "table": (-2.3, -0.7, -1.1, 0.3),
    "shelf": (2.5, 0.2, 2.98, 1.6),
    "crate": (-2.75, -2.25, -2.25, -1.75),
    "bin": (1.38, 1.48, 1.82, 1.92),
}
# A closed walking loop (x, z) through the free floor.
_WAYPOINTS = np.array([(-0.6, -1.7), (0.6, -1.5), (1.6, -0.7), (1.5, 0.5), (0.5, 1.05), (-0.6, 0.9), (-0.8, -0.2)])


def sample_scene(seed: int = 0) -> Scene:
    """The bundled room (6 x 5 x 2.7 m): four differently textured walls, wooden floor, panel ceiling,
    a rug, a sofa, a table, a shelf, a crate, a round bin, a painted door and two ceiling lamps."""
    rng = np.random.default_rng([seed, 1])
    width, depth, height = ROOM_SIZE
    b = SceneBuilder()
    photos = tx.available_photos(tx.COLOUR_PHOTOS)

    def mat(name: str, make, size_m: tuple[float, float], **kwargs) -> int:
        return b.material(name, make(tx.texels(size_m), rng, **kwargs), size_m)

    floor = mat("floor_wood", tx.wood, (width, depth))
    ceiling = mat("ceiling_panels", tx.ceiling_panels, (width, depth))
    walls = [mat("wall_-x_pictures", tx.collage, (depth, height), names=photos),
             mat("wall_+x_bricks", tx.bricks, (depth, height)),
             mat("wall_-z_mural", tx.photo_tiles, (width, height), tile=96),
             mat("wall_+z_pictures", tx.collage, (width, height), background=(0.80, 0.86, 0.84), max_cell=160)]
    b.add(room(width, depth, height, floor, ceiling, walls))

    rug = mat("rug_quilt", tx.collage, (2.2, 1.8), names=photos, gap=0, max_cell=110, min_cell=30,
              background=(0.45, 0.12, 0.1))
    b.add(box((-1.0, -0.012, -1.2), (1.2, 0.0, 0.6), rug))

    fabric = mat("fabric", tx.tiles, (2.0, 2.0), tile=23, grout=1, stone=0.6,
                 palette=((0.25, 0.35, 0.55), (0.30, 0.40, 0.60), (0.22, 0.30, 0.50)))
    x0, z0, x1, z1 = _OBSTACLES["sofa"]
    b.add(box((x0, -0.45, z0), (x1, 0.0, z1), fabric, rng=rng))
    b.add(box((x0, -0.9, z1 - 0.25), (x1, -0.45, z1), fabric, rng=rng))

    table_top = mat("table_wood", tx.wood, (1.5, 1.5), plank_width=60, base=(0.42, 0.25, 0.14))
    dark = b.material("dark_paint", tx.paint((32, 32), (0.12, 0.11, 0.1), rng), (0.3, 0.3))
    x0, z0, x1, z1 = _OBSTACLES["table"]
    b.add(box((x0, -0.78, z0), (x1, -0.74, z1), table_top, rng=rng))
    for lx, lz in ((x0, z0), (x1 - 0.05, z0), (x0, z1 - 0.05), (x1 - 0.05, z1 - 0.05)):
        b.add(box((lx, -0.74, lz), (lx + 0.05, 0.0, lz + 0.05), dark))

    books = mat("shelf_books", tx.photo_tiles, (2.0, 2.0), tile=36, names=photos)
    x0, z0, x1, z1 = _OBSTACLES["shelf"]
    b.add(box((x0, -1.9, z0), (x1, 0.0, z1), books, rng=rng))

    cardboard = mat("cardboard_print", tx.tinted, (1.0, 1.0), rgb=(0.62, 0.47, 0.3), strength=0.5,
                    names=("text", "page"))
    x0, z0, x1, z1 = _OBSTACLES["crate"]
    b.add(box((x0, -0.5, z0), (x1, 0.0, z1), cardboard, rng=rng))

    pot = b.material("bin_bricks", tx.bricks(tx.texels((1.4, 0.5)), rng, base=(0.3, 0.45, 0.35)), (1.4, 0.5))
    b.add(cylinder((1.6, 0.0, 1.7), 0.22, 0.5, pot, segments=40))

    door = b.material("door_paint", tx.paint(tx.texels((0.9, 2.1)), (0.42, 0.5, 0.58), rng), (0.9, 2.1))
    b.add(box((1.5, -2.1, -depth / 2), (2.4, 0.0, -depth / 2 + 0.04), door))
    b.add(box((1.6, -1.05, -depth / 2 + 0.04), (1.75, -1.0, -depth / 2 + 0.08), dark))

    lamp = b.material("lamp", tx.paint((16, 16), (1.0, 0.98, 0.92), rng, 0.0), (0.6, 0.6), emissive=True)
    for lx, lz in ((-1.0, -0.6), (1.2, 0.9)):
        b.add(box((lx - 0.3, -height, lz - 0.3), (lx + 0.3, -height + 0.03, lz + 0.3), lamp))
        b.light((lx, -height + 0.25, lz))
    return b.build()


def _loop_points(waypoints: np.ndarray, samples_per_segment: int = 64) -> np.ndarray:
    """A closed Catmull-Rom curve through ``waypoints`` (N, 2), densely sampled."""
    p = np.asarray(waypoints, np.float64)
    n = len(p)
    s = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[:, None]
    out = []
    for i in range(n):
        p0, p1, p2, p3 = p[i - 1], p[i], p[(i + 1) % n], p[(i + 2) % n]
        out.append(0.5 * (2 * p1 + (p2 - p0) * s + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s**2
                          + (3 * p1 - p0 - 3 * p2 + p3) * s**3))
    return np.concatenate(out)


def sample_trajectory(seed: int = 0, num_views: int = 10) -> list[tuple[np.ndarray, np.ndarray]]:
    """Camera poses ``(R, t)`` (cam_from_world) of a walk along a loop through the sample room.

    Steps of 0.4-0.85 m along the path, heights 1.25-1.65 m above the floor (random walk), yaw changing by
    up to 60° a view, tilt (pitch / roll) at most 3°.
    """
    rng = np.random.default_rng([seed, 2])
    curve = _loop_points(_WAYPOINTS)
    seg = np.linalg.norm(np.diff(np.vstack([curve, curve[:1]]), axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    length = arc[-1]
    start = rng.uniform(0.0, length)
    positions = start + np.concatenate([[0.0], np.cumsum(rng.uniform(0.4, 0.85, num_views - 1))])
    closed = np.vstack([curve, curve[:1]])
    xz = np.stack([np.interp(positions % length, arc, closed[:, k]) for k in range(2)], axis=1)
    heights = np.clip(1.45 + np.cumsum(rng.uniform(-0.1, 0.1, num_views)), 1.25, 1.65)
    yaws = rng.uniform(-math.pi, math.pi) + np.concatenate([[0.0], np.cumsum(rng.uniform(-1.0, 1.0, num_views - 1))])
    poses = []
    for (x, z), h, yaw in zip(xz, heights, yaws):
        tilt, direction = math.radians(rng.uniform(0.0, 3.0)), rng.uniform(0.0, 2 * math.pi)
        world_from_cam = sphere.look_rotation(float(yaw), tilt * math.cos(direction), tilt * math.sin(direction))
        poses.append(pose_from_center(world_from_cam.T, np.array([x, -h, z])))
    return poses


def _encode_jpeg(rgb: np.ndarray, quality: int = 95) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def poses_document(names: list[str], poses: list[tuple[np.ndarray, np.ndarray]], width: int, height: int,
                   scene_extent: float, seed: int) -> dict:
    """The content of ``poses.json``."""
    return {
        "world_frame": WORLD_FRAME,
        "scene_extent": scene_extent,
        "scene_extent_definition": SCENE_EXTENT,
        "seed": seed,
        "images": {name: {"cam_from_world": {"rotation": R.tolist(), "translation": t.tolist()},
                          "width": width, "height": height}
                   for name, (R, t) in zip(names, poses)},
    }


def load_poses(out_dir: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``poses.json`` of a sample folder -> {image name: (R (3, 3), t (3,))}, cam_from_world."""
    doc = json.loads((Path(out_dir) / "poses.json").read_text())
    return {name: (np.array(e["cam_from_world"]["rotation"], np.float64),
                   np.array(e["cam_from_world"]["translation"], np.float64))
            for name, e in doc["images"].items()}


def make_sample(out_dir: str | os.PathLike, seed: int = 0, num_views: int = 10, width: int = 1024,
                height: int = 512, supersample: int = 2, gt_model: bool = True) -> dict:
    """Render the bundled sample into ``out_dir``; files already made with the same settings are kept.

    Writes ``images/pano_NNN.jpg`` (RGB, JPEG quality 95), ``depth/pano_NNN.npy`` (float32, metres along the
    ray), ``poses.json`` (see :func:`poses_document`; ``scene_extent`` = the room's bounding-box diagonal),
    ``scene.ply`` (the mesh), ``sparse_gt/`` (a COLMAP model of the true poses, if ``gt_model``) and
    ``manifest.json`` (the settings; a re-run with equal settings skips existing files, other settings
    re-render everything and remove other views). Every file is written under ``.partial/``, then renamed.
    Returns ``out_dir``, ``names``, ``images`` (paths), ``poses`` ({name: (R, t)}), ``width``, ``height``,
    ``scene_extent``, ``rendered`` (names rendered by this call), ``sparse_gt`` (path or None), ``seconds``.
    """
    started = time.perf_counter()
    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    staging = out / ".partial"  # temporary files, renamed into place when complete
    settings = {"version": SAMPLE_VERSION, "seed": seed, "num_views": num_views, "width": width,
                "height": height, "supersample": supersample}
    manifest_path = out / "manifest.json"
    previous = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    reuse = previous.get("settings") == settings
    if not reuse:
        write_json(manifest_path, {"settings": settings, "complete": False}, indent=1, staging=staging)

    names = [f"pano_{i:03d}.jpg" for i in range(num_views)]
    if not reuse:  # drop views of an earlier run with other settings
        keep = set(names) | {Path(n).stem + ".npy" for n in names}
        for stale in [*(out / "images").glob("pano_*.jpg"), *(out / "depth").glob("pano_*.npy")]:
            if stale.name not in keep:
                stale.unlink()
    poses = sample_trajectory(seed, num_views)
    scene: Scene | None = None

    def get_scene() -> Scene:
        nonlocal scene
        if scene is None:
            scene = sample_scene(seed)
        return scene

    rendered = []
    for name, (R, t) in zip(names, poses):
        image_path, depth_path = out / "images" / name, out / "depth" / (Path(name).stem + ".npy")
        if reuse and image_path.exists() and depth_path.exists():
            continue
        rgb, depth = render_erp(get_scene(), R, t, width, height, supersample)
        with atomic_path(depth_path, staging) as tmp, open(tmp, "wb") as file:
            np.save(file, depth)
        write_bytes(image_path, _encode_jpeg(rgb), staging)
        rendered.append(name)

    width_m, depth_m, height_m = ROOM_SIZE
    extent = float(math.sqrt(width_m**2 + depth_m**2 + height_m**2))
    if not (reuse and (out / "poses.json").exists()):
        write_json(out / "poses.json", poses_document(names, poses, width, height, extent, seed), indent=1,
                   staging=staging)
    if not (reuse and (out / "scene.ply").exists()):
        get_scene().write_ply(out / "scene.ply", staging)
    sparse = out / "sparse_gt" if gt_model else None
    if sparse is not None and not (reuse and (sparse / "images.bin").exists()):
        write_gt_model(sparse, names, poses, width, height, staging)
    if not (reuse and previous.get("complete")):
        write_json(manifest_path, {"settings": settings, "complete": True, "names": names}, indent=1, staging=staging)
    if staging.exists() and not any(staging.iterdir()):
        staging.rmdir()
    return {"out_dir": out, "names": names, "images": [out / "images" / n for n in names],
            "poses": dict(zip(names, poses)), "width": width, "height": height, "scene_extent": extent,
            "rendered": rendered, "sparse_gt": sparse, "seconds": time.perf_counter() - started}
