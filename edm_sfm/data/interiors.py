"""Interiors on a floor plan (:mod:`edm_sfm.data.layouts`): the rooms' surfaces (floors, ceilings, walls and door
lintels, textures continuing across abutting pieces), door frames, windows, furniture-like boxes and cylinders,
ceiling lamps; the materials of the "mixed" and "textureless" finishes. World frame as :mod:`edm_sfm.data.mesh`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edm_sfm.data import textures as tx
from edm_sfm.data.layouts import CELL, SOLID, Plan, n_cells
from edm_sfm.data.mesh import Mesh, Scene, SceneBuilder, box, cylinder, face_axes, rectangle

DATA_TEXELS_PER_M = 110.0  # texture resolution of generated scenes (a 640-wide ERP pixel spans ~1 cm at 1 m)
# plain paint and carpet are made this large, so that no room shows them twice: repeated every 3 m (as they
# were) they gave panoramas one period apart a second, false match that fitted perfectly (gtsam placed two
# groups of three panoramas of the textureless and mixed test tours exactly 3.0 m off)
PLAIN_M = (12.0, 12.0)
# Walls: world-aligned along the wall, one material per room, so every wall of a room would show the same band of
# it; each wall plane of a room gets its own band instead (a 3 m brick patch on all four walls gave bench verify's
# rendered rooms their wrong accepted poses: 90° and 180° turns). A band is taller than any wall (ceilings are at
# most 3.25 m), and a room's material holds WALL_BANDS of them (a space with more wall planes reuses them from the
# first) and is as long as PLAIN_M.
WALL_BAND_M = 3.3
WALL_BANDS = 8
WALL_M = (PLAIN_M[0], WALL_BAND_M * WALL_BANDS)


def _runs(keys: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs [start, end) of equal, non-negative keys in a 1-D integer array."""
    out, start = [], 0
    for k in range(1, len(keys) + 1):
        if k == len(keys) or keys[k] != keys[start]:
            if keys[start] >= 0:
                out.append((start, k))
            start = k
    return out


def _greedy_rects(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover a boolean grid with few axis-aligned rectangles (i0, j0, i1, j1), greedily."""
    mask = mask.copy()
    out = []
    for i in range(mask.shape[0]):
        j = 0
        while j < mask.shape[1]:
            if not mask[i, j]:
                j += 1
                continue
            j1 = j
            while j1 < mask.shape[1] and mask[i, j1]:
                j1 += 1
            i1 = i + 1
            while i1 < mask.shape[0] and mask[i1, j:j1].all():
                i1 += 1
            mask[i:i1, j:j1] = False
            out.append((i, j, i1, j1))
            j = j1
    return out


def _world_rect(centre, normal, size, material: int, shift=(0.0, 0.0)) -> Mesh:
    """A :func:`~edm_sfm.data.mesh.rectangle` whose texture coordinates are world-aligned (so abutting
    pieces of one surface continue the texture), shifted by ``shift`` metres."""
    u, v = face_axes(np.asarray(normal, np.float64))
    corner = np.asarray(centre, np.float64) - 0.5 * size[0] * u - 0.5 * size[1] * v
    return rectangle(centre, normal, size, material, offset=(corner @ u + shift[0], corner @ v + shift[1]))


@dataclass
class Palette:
    """Material ids of a scene: per room ``walls``, ``floor``, ``ceiling``; shared ``frame``, ``dark``, ``lamp``."""

    walls: list[int]
    floor: list[int]
    ceiling: list[int]
    frame: int
    dark: int
    lamp: int
    furniture: list[int]
    window: int


def _palette(b: SceneBuilder, rng: np.random.Generator, pool: tx.TexturePool, n_rooms: int,
             finish: str = "mixed") -> Palette:
    texels = lambda size: tx.texels(size, DATA_TEXELS_PER_M)  # noqa: E731

    def mat(name, make, size_m, **kw) -> int:
        return b.material(name, make(texels(size_m), rng, **kw), size_m)

    def paint(shape, rng_, rgb, grain=0.015):
        return tx.paint(shape, rgb, rng_, grain)

    def paint_colour() -> tuple[float, float, float]:
        base = [(0.9, 0.89, 0.85), (0.86, 0.84, 0.78), (0.78, 0.82, 0.84), (0.85, 0.8, 0.72), (0.7, 0.74, 0.68),
                (0.93, 0.93, 0.93)][int(rng.integers(6))]
        return tuple(tx.jitter_colour(base, rng, 0.05))

    def wall() -> int:
        r = rng.random()
        if r < 0.5 or finish == "textureless":  # plain paint: the textureless case real tours are full of
            return mat("wall_paint", paint, WALL_M, rgb=paint_colour(), grain=rng.uniform(0.005, 0.03))
        if r < 0.7:
            return mat("wall_pictures", tx.collage, WALL_M, names=pool.colour + pool.grey,
                       background=paint_colour(), max_cell=int(rng.integers(120, 260)))
        if r < 0.82:
            return mat("wall_bricks", tx.bricks, WALL_M, names=pool.detail,
                       base=tuple(tx.jitter_colour((0.6, 0.32, 0.24), rng, 0.2)))
        if r < 0.92:
            return mat("wall_plaster", tx.tinted, WALL_M, rgb=paint_colour(), strength=rng.uniform(0.05, 0.2),
                       names=pool.detail)
        return mat("wall_mural", tx.photo_tiles, WALL_M, tile=int(rng.integers(60, 140)),
                   names=pool.colour + pool.grey)

    def floor() -> int:
        r = rng.random()
        if finish == "textureless":
            r = 0.65 + 0.35 * r  # carpet or paint
        if r < 0.4:
            return mat("floor_wood", tx.wood, (4.0, 4.0), plank_width=int(rng.integers(14, 30)),
                       base=tuple(tx.jitter_colour((0.55, 0.38, 0.22), rng, 0.25)))
        if r < 0.65:
            return mat("floor_tiles", tx.tiles, (3.0, 3.0), tile=int(rng.integers(25, 70)), names=pool.detail)
        if r < 0.9:
            return mat("floor_carpet", tx.carpet, PLAIN_M,
                       rgb=tuple(tx.jitter_colour((0.45, 0.40, 0.36), rng, 0.3)))
        return mat("floor_paint", paint, PLAIN_M, rgb=tuple(tx.jitter_colour((0.5, 0.5, 0.5), rng, 0.2)))

    def ceiling() -> int:
        if rng.random() < 0.7 or finish == "textureless":
            return mat("ceiling_paint", paint, PLAIN_M, rgb=(0.93, 0.93, 0.91), grain=0.01)
        return mat("ceiling_panels", tx.ceiling_panels, (3.0, 3.0), panel=int(rng.integers(50, 80)))

    furniture = [mat("wood", tx.wood, (2.0, 2.0), plank_width=int(rng.integers(20, 50)),
                     base=tuple(tx.jitter_colour((0.42, 0.27, 0.16), rng, 0.3))),
                 mat("fabric", tx.tiles, (1.5, 1.5), tile=int(rng.integers(8, 20)), grout=1, stone=0.5,
                     names=pool.detail, palette=(tuple(tx.jitter_colour((0.3, 0.35, 0.5), rng, 0.4)),) * 2),
                 mat("books", tx.photo_tiles, (1.5, 1.5), tile=24, names=pool.colour + pool.grey),
                 mat("white_paint", paint, (1.0, 1.0), rgb=(0.9, 0.9, 0.88)),
                 mat("print", tx.tinted, (1.0, 1.0), rgb=tuple(tx.jitter_colour((0.6, 0.5, 0.35), rng, 0.3)),
                     strength=0.4, names=pool.grey)]
    window = b.material("window", tx.random_crop(tx.photo(pool.colour[int(rng.integers(len(pool.colour)))]),
                                                 texels((1.2, 1.2)), rng), (1.2, 1.2), emissive=True)
    return Palette(walls=[wall() for _ in range(n_rooms)], floor=[floor() for _ in range(n_rooms)],
                   ceiling=[ceiling() for _ in range(n_rooms)],
                   frame=mat("frame", paint, (1.0, 1.0), rgb=tuple(tx.jitter_colour((0.85, 0.83, 0.8), rng, 0.15))),
                   dark=mat("dark", paint, (1.0, 1.0), rgb=(0.12, 0.11, 0.10)),
                   lamp=b.material("lamp", tx.paint((16, 16), (1.0, 0.98, 0.92), rng, 0.0), (0.6, 0.6), emissive=True),
                   furniture=furniture, window=window)


def shell(b: SceneBuilder, plan: Plan, pal: Palette, rng: np.random.Generator,
           shifts: list[tuple[float, float]] | None = None) -> list[tuple]:
    """Floors, ceilings and walls of a plan (``shifts``: per space, the texture offset of its surfaces; default
    random; each wall plane of a space also gets its own band of the wall material, :data:`WALL_BANDS`). Returns
    the wall runs that meet the floor, (axis, line, start, end, normal sign, label): windows may go on them."""
    lab, heights = plan.labels, plan.heights
    shifts = [tuple(rng.uniform(0, 3, 2)) for _ in heights] if shifts is None else shifts
    for label in range(len(heights)):
        room = plan.room_of[label]
        floor, ceiling = pal.floor[room], pal.ceiling[room]
        if label in plan.doors:
            floor = ceiling = pal.frame
        for i0, j0, i1, j1 in _greedy_rects(lab == label):
            cx, cz = (i0 + i1) * CELL / 2, (j0 + j1) * CELL / 2
            size = ((i1 - i0) * CELL, (j1 - j0) * CELL)
            b.add(_world_rect((cx, 0.0, cz), (0, -1, 0), size, floor, shifts[label]))
            b.add(_world_rect((cx, -heights[label], cz), (0, 1, 0), size, ceiling, shifts[label]))
    exterior = []
    bands: dict[int, dict] = {}  # space -> {(axis, line, normal sign): its band, in order of appearance}
    h = np.array(heights + [0.0])  # index -1 (solid) -> 0
    for axis in (0, 1):
        a = lab if axis == 0 else lab.T
        left, right = a[:-1], a[1:]  # the face between cell k and k + 1 along ``axis``
        for k in range(left.shape[0]):
            for side, (near, far, sign) in enumerate(((left[k], right[k], 1.0), (right[k], left[k], -1.0))):
                # a face seen from ``near`` (normal -sign along the axis) where ``far`` is solid or lower
                y_top = h[near]
                y_bottom = np.where(far == SOLID, 0.0, h[far])
                show = (near != SOLID) & (y_top > y_bottom + 1e-6)
                key = np.where(show, near * 4096 + far + 1, -1)
                for s, e in _runs(key):
                    label = int(near[s])
                    line = (k + 1) * CELL
                    along = ((s + e) / 2) * CELL
                    lo, hi = float(y_bottom[s]), float(y_top[s])
                    centre = [0.0, -(lo + hi) / 2, 0.0]
                    centre[0 if axis == 0 else 2], centre[2 if axis == 0 else 0] = line, along
                    normal = [0.0, 0.0, 0.0]
                    normal[0 if axis == 0 else 2] = -sign
                    material = pal.frame if label in plan.doors else pal.walls[plan.room_of[label]]
                    planes = bands.setdefault(label, {})
                    band = planes.setdefault((axis, k, sign), len(planes))
                    shift = (shifts[label][0], shifts[label][1] + WALL_BAND_M * (band % WALL_BANDS))
                    b.add(_world_rect(centre, normal, ((e - s) * CELL, hi - lo), material, shift))
                    if far[s] == SOLID and label not in plan.doors:
                        exterior.append((axis, line, s * CELL, e * CELL, -sign, label))
    return exterior


def door_frames(b: SceneBuilder, plan: Plan, pal: Palette, width: float = 0.06, proud: float = 0.02) -> None:
    """A frame (two jambs and a head, ``width`` wide, ``proud`` metres out of the wall) on both faces of every
    doorway."""
    for label in plan.doors:
        i, j = np.nonzero(plan.labels == label)
        lo = np.array([i.min(), j.min()]) * CELL
        hi = (np.array([i.max(), j.max()]) + 1) * CELL
        across = 0 if np.ptp(i) < np.ptp(j) else 1  # the wall's thickness runs along x (0) or z (1)
        k_across, k_along = 2 * across, 2 - 2 * across  # their indices in (x, y, z)
        a0, a1, top = lo[1 - across], hi[1 - across], plan.heights[label]
        pieces = ((a0 - width, a0, -top, 0.0), (a1, a1 + width, -top, 0.0),  # jambs
                  (a0 - width, a1 + width, -top - width, -top))  # head
        for face in (lo[across] - proud, hi[across]):
            for p0, p1, y0, y1 in pieces:
                bmin, bmax = [0.0, y0, 0.0], [0.0, y1, 0.0]
                bmin[k_across], bmax[k_across] = face, face + proud
                bmin[k_along], bmax[k_along] = p0, p1
                b.add(box(bmin, bmax, pal.frame))


def _windows(b: SceneBuilder, exterior: list[tuple], pal: Palette, rng: np.random.Generator,
             heights: list[float]) -> None:
    """Windows (an emissive outdoor photo in a frame, with a daylight point light) on some exterior walls."""
    for axis, line, s, e, normal_sign, label in exterior:
        if e - s < 1.6 or rng.random() > 0.35:
            continue
        width = rng.uniform(0.8, min(2.0, e - s - 0.6))
        start = rng.uniform(s + 0.3, e - 0.3 - width)
        y0, y1 = -rng.uniform(0.8, 1.0), -min(heights[label] - 0.2, rng.uniform(1.9, 2.3))
        inward = normal_sign * 0.015
        for (a0, a1, b0, b1, depth, material) in (
                (start - 0.05, start + width + 0.05, y1 - 0.05, y0 + 0.05, inward, pal.frame),
                (start, start + width, y1, y0, 2 * inward, pal.window)):
            lo, hi = [0.0, b0, 0.0], [0.0, b1, 0.0]
            k_line, k_along = (0, 2) if axis == 0 else (2, 0)
            lo[k_line], hi[k_line] = sorted((line, line + depth))
            lo[k_along], hi[k_along] = a0, a1
            b.add(box(lo, hi, material))
        pos = [0.0, (y0 + y1) / 2, 0.0]
        pos[0 if axis == 0 else 2] = line + normal_sign * 0.6
        pos[2 if axis == 0 else 0] = start + width / 2
        b.light(pos, intensity=tuple(tx.jitter_colour((0.35, 0.38, 0.42), rng, 0.1)), falloff_m=2.0)


def _furnish(b: SceneBuilder, plan: Plan, pal: Palette, rng: np.random.Generator) -> np.ndarray:
    """Furniture-like boxes and cylinders in every room (not in front of doorways). Returns the blocked cells."""
    lab = plan.labels
    blocked = np.zeros(lab.shape, bool)
    from scipy.ndimage import distance_transform_edt

    near_door = distance_transform_edt(~np.isin(lab, plan.doors)) * CELL < 1.0
    for room in sorted(set(plan.room_of)):
        cells = lab == room
        for _ in range(int(rng.integers(2, 6))):
            kind = rng.choice(["cabinet", "table", "sofa", "cylinder", "crate"], p=[0.3, 0.2, 0.2, 0.15, 0.15])
            w, d = {"cabinet": (rng.uniform(0.6, 2.0), rng.uniform(0.35, 0.6)),
                    "table": (rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0)),
                    "sofa": (rng.uniform(1.4, 2.2), rng.uniform(0.7, 0.95)),
                    "cylinder": (rng.uniform(0.25, 0.6),) * 2,
                    "crate": (rng.uniform(0.3, 0.7),) * 2}[kind]
            if rng.random() < 0.5:
                w, d = d, w
            ni, nj = n_cells(w), n_cells(d)
            for _ in range(20):
                ii, jj = np.nonzero(cells)
                k = int(rng.integers(len(ii)))
                i0, j0 = int(ii[k]), int(jj[k])
                if kind in ("cabinet", "sofa"):  # snap against the nearest wall along x
                    row = cells[:, j0]
                    i0 = int(np.argmax(row)) if rng.random() < 0.5 else int(len(row) - np.argmax(row[::-1]) - ni)
                fp = (slice(i0, i0 + ni), slice(j0, j0 + nj))
                if i0 < 0 or i0 + ni > lab.shape[0] or j0 + nj > lab.shape[1]:
                    continue
                if not cells[fp].all() or blocked[fp].any() or near_door[fp].any():
                    continue
                blocked[fp] = True
                _furniture(b, kind, (i0 * CELL, j0 * CELL, (i0 + ni) * CELL, (j0 + nj) * CELL), pal, rng,
                           plan.heights[room])
                break
    return blocked


def _furniture(b: SceneBuilder, kind: str, footprint: tuple, pal: Palette, rng: np.random.Generator,
               ceiling: float) -> None:
    x0, z0, x1, z1 = footprint
    material = pal.furniture[int(rng.integers(len(pal.furniture)))]
    if kind == "cabinet":
        b.add(box((x0, -min(ceiling - 0.2, rng.uniform(0.8, 2.2)), z0), (x1, 0.0, z1), material, rng=rng))
    elif kind == "table":
        top = rng.uniform(0.7, 0.8)
        b.add(box((x0, -top, z0), (x1, -top + 0.04, z1), material, rng=rng))
        for lx, lz in ((x0, z0), (x1 - 0.05, z0), (x0, z1 - 0.05), (x1 - 0.05, z1 - 0.05)):
            b.add(box((lx, -top + 0.04, lz), (lx + 0.05, 0.0, lz + 0.05), pal.dark))
    elif kind == "sofa":
        seat = rng.uniform(0.4, 0.5)
        b.add(box((x0, -seat, z0), (x1, 0.0, z1), material, rng=rng))
        b.add(box((x0, -seat - 0.4, z0), (x1, -seat, z0 + min(0.25, (z1 - z0) / 3)), material, rng=rng))
    elif kind == "cylinder":
        radius = min(x1 - x0, z1 - z0) / 2
        height = rng.uniform(0.4, 1.2) if rng.random() < 0.8 else ceiling  # a bin, a stool ... or a pillar
        b.add(cylinder(((x0 + x1) / 2, 0.0, (z0 + z1) / 2), radius, height, material, segments=24))
    else:
        b.add(box((x0, -rng.uniform(0.3, 0.7), z0), (x1, 0.0, z1), material, rng=rng))


def lamps(b: SceneBuilder, plan: Plan, pal: Palette, rng: np.random.Generator) -> None:
    """1-3 emissive ceiling panels per room, each with a point light below it."""
    for room in sorted(set(plan.room_of)):
        ii, jj = np.nonzero(plan.labels == room)
        height = plan.heights[room]
        for _ in range(int(rng.integers(1, 4))):
            k = int(rng.integers(len(ii)))
            x, z = (ii[k] + 0.5) * CELL, (jj[k] + 0.5) * CELL
            half = rng.uniform(0.15, 0.35)
            b.add(box((x - half, -height, z - half), (x + half, -height + 0.03, z + half), pal.lamp))
            warm = tx.jitter_colour((0.6, 0.57, 0.5), rng, 0.1) * rng.uniform(0.7, 1.2)
            b.light((x, -height + 0.25, z), intensity=tuple(warm), falloff_m=rng.uniform(2.0, 3.5))


def furnished_scene(plan: Plan, pool: tx.TexturePool, rng: np.random.Generator, finish: str
                    ) -> tuple[Scene, np.ndarray]:
    """A furnished interior on ``plan`` (``finish`` "mixed" or "textureless": every room's walls and ceilings
    plain, furniture, frames and windows keep their textures) and the plan cells its furniture blocks."""
    b = SceneBuilder()
    pal = _palette(b, rng, pool, len(set(plan.room_of)), finish)
    exterior = shell(b, plan, pal, rng)
    door_frames(b, plan, pal)
    _windows(b, exterior, pal, rng, plan.heights)
    blocked = _furnish(b, plan, pal, rng)
    lamps(b, plan, pal, rng)
    return b.build(ambient=float(rng.uniform(0.3, 0.45))), blocked
