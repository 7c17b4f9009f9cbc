"""Textured triangle meshes of synthetic indoor scenes: :class:`Mesh` and its builders (:func:`rectangle`,
:func:`box`, :func:`room`, :func:`cylinder`, :meth:`Mesh.concat`), and :class:`Scene` (a mesh, its
:class:`~edm_sfm.data.textures.Material` list, point lights and ambient light), put together by a
:class:`SceneBuilder`.

World frame (the same handedness as the camera frame of :mod:`edm_sfm.sphere`): x right / east, **y down (gravity along
+y)**, z forward / north, metres. The floor is the plane y = 0, so a camera 1.5 m above the floor has
y = -1.5 and the ceiling of a 2.7 m room is y = -2.7. A level camera with ``cam_from_world`` rotation I
therefore sees the floor at the bottom of its ERP image. Poses are ``cam_from_world``:
``X_cam = R @ X_world + t``; the camera centre is ``-R.T @ t``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from edm_sfm import sphere
from edm_sfm.data.textures import Material
from edm_sfm.fileio import atomic_path

WORLD_FRAME = "x right, y down (gravity +y), z forward; metres; floor y = 0, ceiling y = -height"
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
