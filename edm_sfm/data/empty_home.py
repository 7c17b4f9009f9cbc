"""The ``empty-home`` finish: unfurnished homes as a real estate 360° capture sees them.

Plain white / off-white painted walls and ceilings with baseboards, door casings and open door leaves in the
doorways, closed doors on walls, windows whose exterior is over-exposed (near white), floors of real CC0 photo
textures (carpet, tiles, stone; :mod:`edm_sfm.data.cc0`) or procedural wood planks, sun patches (bright
quadrilaterals on the floor where sunlight falls through a window), ceiling lights, no furniture. The floor
plans are :mod:`edm_sfm.data.layouts`' suites of 3-5 rooms joined by doorways. World frame as
:mod:`edm_sfm.data.mesh` (y down, floor y = 0).
"""

from __future__ import annotations

import numpy as np

from edm_sfm.data import cc0, interiors
from edm_sfm.data import layouts as lay
from edm_sfm.data import textures as tx
from edm_sfm.data.mesh import Mesh, SceneBuilder, box, face_axes

WHITES = ((0.93, 0.93, 0.92), (0.92, 0.91, 0.88), (0.90, 0.89, 0.85), (0.91, 0.91, 0.90), (0.88, 0.87, 0.84))
FLOOR_TEXTURE_M = (1.6, 2.6)  # metres a shipped 512-texel texture covers (real tile / fabric scale)
FLOOR_REPEATS = 4  # periods of a floor photo per floor texture: 6.4-10.4 m, more than a room
WOOD_FLOOR_M = 6.0  # metres a procedural wood floor covers before it repeats
FLOOR_TEXELS_PER_M = 256.0  # procedural floors: a 2048-wide ERP pixel spans ~5 mm at the nadir from 1.5 m


def _texels(size_m: tuple[float, float]) -> tuple[int, int]:
    return tx.texels(size_m, interiors.DATA_TEXELS_PER_M)


def palette(b: SceneBuilder, rng: np.random.Generator, pool: tx.TexturePool, n_rooms: int) -> interiors.Palette:
    """Materials: one white paint for all walls (a slight tint per room), white ceilings, a floor per room,
    white or dark trim, the bright window exterior."""
    wall_base = WHITES[int(rng.integers(len(WHITES)))]

    def paint(name: str, rgb, grain: float, size_m: tuple[float, float] = (3.0, 3.0)) -> int:
        return b.material(name, tx.paint(_texels(size_m), tuple(rgb), rng, grain), size_m)

    # walls and ceilings as large as a room (interiors.WALL_M / PLAIN_M): their faint roller grain never repeats
    walls = [paint("wall_white", tx.jitter_colour(wall_base, rng, 0.02), rng.uniform(0.004, 0.012), interiors.WALL_M)
             for _ in range(n_rooms)]
    ceilings = [paint("ceiling_white", (0.94, 0.94, 0.93), 0.006, interiors.PLAIN_M) for _ in range(n_rooms)]
    floors = [floor(b, rng, pool.split) for _ in range(n_rooms)]
    trim = (0.95, 0.95, 0.94) if rng.random() < 0.7 else tuple(tx.jitter_colour((0.35, 0.25, 0.18), rng, 0.2))
    exterior = tx.random_crop(tx.photo(pool.colour[int(rng.integers(len(pool.colour)))]), _texels((1.2, 1.2)), rng)
    bright = np.clip(0.92 + 0.12 * exterior.astype(np.float32) / 255.0, 0.0, 1.0)  # blown-out daylight
    window = b.material("window_exterior", tx.to_uint8(bright), (1.2, 1.2), emissive=True)
    return interiors.Palette(walls=walls, floor=floors, ceiling=ceilings, frame=paint("trim", trim, 0.004),
                       dark=paint("dark", (0.12, 0.11, 0.10), 0.01),
                       lamp=b.material("lamp", tx.paint((16, 16), (1.0, 0.98, 0.92), rng, 0.0), (0.6, 0.6),
                                       emissive=True),
                       furniture=[], window=window)


def floor(b: SceneBuilder, rng: np.random.Generator, split: str) -> int:
    """A floor material: real carpet (40 %), real tiles / stone (35 %) or procedural wood planks (25 %; no wood
    photo ships). Photos are laid out without repeating over :data:`FLOOR_REPEATS` periods
    (:func:`edm_sfm.data.cc0.aperiodic`): a room never shows the same patch of floor twice."""
    r = rng.random()
    size = float(rng.uniform(*FLOOR_TEXTURE_M))
    kind = "carpet" if r < 0.4 else "tiles"
    if r < 0.75:
        names = cc0.names(kind, split)
        name = names[int(rng.integers(len(names)))]
        photo = cc0.aperiodic(cc0.load(name), cc0.GRIDS[name], rng, FLOOR_REPEATS)
        if kind == "carpet":
            rgb = tx.jitter_colour(((0.62, 0.57, 0.50), (0.55, 0.55, 0.53), (0.50, 0.44, 0.38))[int(rng.integers(3))],
                                   rng, 0.08)
            texture = cc0.carpet(photo, tuple(rgb), float(rng.uniform(0.08, 0.16)))
        else:
            texture = cc0.tiles(photo, rng)
        return b.material(f"floor_{kind}_cc0", texture, (size * FLOOR_REPEATS, size * FLOOR_REPEATS))
    shape = tx.texels((WOOD_FLOOR_M, WOOD_FLOOR_M), FLOOR_TEXELS_PER_M)
    texture = tx.wood(shape, rng, plank_width=int(rng.integers(28, 40)), plank_length=(300, 900),
                      base=tuple(tx.jitter_colour((0.46, 0.36, 0.27), rng, 0.1)))
    return b.material("floor_wood", texture, (WOOD_FLOOR_M, WOOD_FLOOR_M))


def _door_texture(shape: tuple[int, int], rgb, rng: np.random.Generator, panels: int) -> np.ndarray:
    """A painted panel door: ``panels`` recessed panels (1, 2 or 4) drawn as soft dark / light outlines."""
    h, w = shape
    tone = np.ones((h, w), np.float32)
    rows, cols = (1, 1) if panels == 1 else ((2, 1) if panels == 2 else (2, 2))
    mx, my, line = max(2, w // 7), max(2, h // 12), max(1, w // 60)
    cw, ch = (w - (cols + 1) * mx) // cols, (h - (rows + 1) * my) // rows
    for r in range(rows):
        for c in range(cols):
            x0, y0 = mx + c * (cw + mx), my + r * (ch + my)
            tone[y0:y0 + line, x0:x0 + cw] = 0.8  # shadowed top and left edges, lit bottom and right
            tone[y0:y0 + ch, x0:x0 + line] = 0.84
            tone[y0 + ch - line:y0 + ch, x0:x0 + cw] = 1.06
            tone[y0:y0 + ch, x0 + cw - line:x0 + cw] = 1.04
    grain = 1.0 + 0.006 * tx.smooth_noise(shape, rng, (30.0, 30.0), 2)
    return tx.to_uint8((tone * grain)[..., None] * np.asarray(rgb, np.float32))


def _along_box(axis: int, line: float, depth: tuple[float, float], along: tuple[float, float],
               y: tuple[float, float], material: int) -> Mesh:
    """A box against the wall plane at ``line`` on ``axis`` (0: x, 1: z): ``depth`` offsets from the plane,
    ``along`` the wall, ``y`` the vertical range."""
    k_line, k_along = (0, 2) if axis == 0 else (2, 0)
    lo, hi = [0.0, min(y), 0.0], [0.0, max(y), 0.0]
    lo[k_line], hi[k_line] = sorted((line + depth[0], line + depth[1]))
    lo[k_along], hi[k_along] = min(along), max(along)
    return box(lo, hi, material)


def is_exterior(plan: lay.Plan, run: tuple) -> bool:
    """Whether a wall run of ``shell`` faces outside (no space one cell beyond the wall) rather than another room."""
    axis, line, s, e, normal_sign, _ = run
    k = int(round(line / lay.CELL))
    far = k if normal_sign < 0 else k - 1  # the solid cell behind the wall face
    beyond = far - int(np.sign(normal_sign))
    a = plan.labels if axis == 0 else plan.labels.T
    if not 0 <= beyond < a.shape[0]:
        return True
    return bool(np.all(a[beyond, int(round(s / lay.CELL)):int(round(e / lay.CELL))] == lay.SOLID))


def baseboards(b: SceneBuilder, runs: list[tuple], material: int, rng: np.random.Generator) -> None:
    """A skirting board (7-12 cm high, 1.5 cm proud) along every wall run that meets the floor."""
    height = float(rng.uniform(0.07, 0.12))
    for axis, line, s, e, normal_sign, _ in runs:
        b.add(_along_box(axis, line, (0.0, normal_sign * 0.015), (s, e), (-height, 0.0), material))


def closed_door(b: SceneBuilder, run: tuple, start: float, width: float, height: float, casing: int, leaf: int,
                knob: int) -> None:
    """A closed door on a wall run: casing (two jambs and a head), the leaf, a knob."""
    axis, line, _, _, n, _ = run
    c = 0.06
    for along, y in (((start - c, start), (-height, 0.0)), ((start + width, start + width + c), (-height, 0.0)),
                     ((start - c, start + width + c), (-height - c, -height))):
        b.add(_along_box(axis, line, (0.0, n * 0.02), along, y, casing))
    b.add(_along_box(axis, line, (0.0, n * 0.01), (start, start + width), (-height, -0.005), leaf))
    latch = start + width - 0.07
    b.add(_along_box(axis, line, (n * 0.01, n * 0.07), (latch - 0.025, latch + 0.025), (-0.98, -0.93), knob))


def window(b: SceneBuilder, run: tuple, start: float, width: float, sill: float, top: float,
           pal: interiors.Palette) -> None:
    """A window on a wall run: frame, bright exterior pane, a mullion when wide."""
    axis, line, _, _, n, _ = run
    b.add(_along_box(axis, line, (0.0, n * 0.02), (start - 0.06, start + width + 0.06), (-top - 0.06, -sill + 0.06),
                     pal.frame))
    b.add(_along_box(axis, line, (0.0, n * 0.03), (start, start + width), (-top, -sill), pal.window))
    if width > 1.1:
        mid = start + width / 2
        b.add(_along_box(axis, line, (0.0, n * 0.045), (mid - 0.03, mid + 0.03), (-top, -sill), pal.frame))


def sun_patch(b: SceneBuilder, plan: lay.Plan, run: tuple, start: float, width: float, sill: float, top: float,
              floor_material: int, shift: tuple[float, float], rng: np.random.Generator) -> bool:
    """A sunlit parallelogram on the floor: the window's outline cast along a random sun direction, drawn as an
    unshaded, brightened copy of the floor's texture (same world-aligned texture coordinates). Added only where
    it lies wholly on the window's room; returns whether it was."""
    axis, line, _, _, n, label = run
    k_line, k_along = (0, 2) if axis == 0 else (2, 0)
    inward = np.zeros(3)
    inward[k_line] = n
    side = np.zeros(3)
    side[k_along] = 1.0
    corners = []
    for a, y in ((start, -sill), (start + width, -sill), (start + width, -top), (start, -top)):
        p = np.zeros(3)
        p[k_line], p[k_along], p[1] = line, a, y
        corners.append(p)
    corners = np.array(corners)
    for _ in range(4):
        elevation, azimuth = np.radians(rng.uniform(25.0, 60.0)), np.radians(rng.uniform(-40.0, 40.0))
        d = (np.cos(elevation) * (np.cos(azimuth) * inward + np.sin(azimuth) * side)
             + np.array([0, np.sin(elevation), 0]))
        ground = corners - (corners[:, 1:2] / d[1]) * d  # y = 0
        ground[:, 1] = -0.003  # just above the floor
        s, t = np.meshgrid(np.linspace(0.02, 0.98, 7), np.linspace(0.02, 0.98, 7))
        inside = (ground[0] + s.ravel()[:, None] * (ground[1] - ground[0])
                  + t.ravel()[:, None] * (ground[3] - ground[0]))
        cells = np.floor(inside[:, [0, 2]] / lay.CELL).astype(int)
        ok = ((cells >= 0) & (cells < plan.labels.shape)).all(1)
        if ok.all() and np.all(plan.labels[cells[:, 0], cells[:, 1]] == label):
            break
    else:
        return False
    material = b.materials[floor_material]
    gain = rng.uniform(2.0, 3.0)
    lit = tx.to_uint8(np.clip(material.texture.astype(np.float32) / 255.0 * gain, 0.0, 1.0))
    patch = b.material(material.name + "_sun", lit, material.size_m, emissive=True)
    u, v = face_axes(np.array([0.0, -1.0, 0.0]))
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    normal = np.cross(ground[1] - ground[0], ground[2] - ground[0])
    if normal[1] > 0:  # face up (-y)
        tris = tris[:, ::-1]
    uv = np.stack([ground @ u + shift[0], ground @ v + shift[1]], 1)
    b.add(Mesh(ground, tris, uv[tris], np.full(2, patch, np.int32)))
    return True


def door_leaves(b: SceneBuilder, plan: lay.Plan, leaf: int, rng: np.random.Generator) -> np.ndarray:
    """Open door leaves (swung 90° into a room, hinged at a jamb) in doorways at least 0.9 m wide. Returns the
    plan cells they cover (blocked for the camera)."""
    blocked = np.zeros(plan.labels.shape, bool)
    for label in plan.doors:
        if rng.random() > 0.7:
            continue
        i, j = np.nonzero(plan.labels == label)
        lo = np.array([i.min(), j.min()]) * lay.CELL
        hi = (np.array([i.max(), j.max()]) + 1) * lay.CELL
        across = 0 if np.ptp(i) < np.ptp(j) else 1
        a0, a1 = lo[1 - across], hi[1 - across]
        width = a1 - a0
        if width < 0.9:
            continue
        top = plan.heights[label]
        face_lo = rng.random() < 0.5
        span = ((lo[across] - width + 0.04, lo[across] - 0.02) if face_lo
                else (hi[across] + 0.02, hi[across] + width - 0.04))
        hinge = (a0, a0 + 0.04) if rng.random() < 0.5 else (a1 - 0.04, a1)
        x = span if across == 0 else hinge
        z = hinge if across == 0 else span
        ci = slice(int(np.floor(x[0] / lay.CELL)), int(np.ceil(x[1] / lay.CELL)))
        cj = slice(int(np.floor(z[0] / lay.CELL)), int(np.ceil(z[1] / lay.CELL)))
        if ci.start < 0 or cj.start < 0 or np.any(plan.labels[ci, cj] == lay.SOLID) or plan.labels[ci, cj].size == 0:
            continue
        b.add(box((x[0], -(top - 0.01), z[0]), (x[1], -0.005, z[1]), leaf))
        blocked[ci, cj] = True
    return blocked


def build(b: SceneBuilder, plan: lay.Plan, pool: tx.TexturePool, rng: np.random.Generator) -> np.ndarray:
    """Fill ``b`` with the empty home of ``plan``. Returns the plan cells blocked for the camera."""
    n_rooms = len(set(plan.room_of))
    pal = palette(b, rng, pool, n_rooms)
    shifts = [tuple(rng.uniform(0, 3, 2)) for _ in plan.heights]
    runs = interiors.shell(b, plan, pal, rng, shifts)
    interiors.door_frames(b, plan, pal)
    baseboards(b, runs, pal.frame if rng.random() < 0.6 else pal.dark, rng)
    door_rgb = WHITES[int(rng.integers(len(WHITES)))] if rng.random() < 0.75 else (0.45, 0.32, 0.22)
    leaf = b.material("door_leaf", _door_texture(_texels((0.9, 2.1)), door_rgb, rng, int(rng.choice([1, 2, 4]))),
                      (0.9, 2.1))
    knob = b.material("door_knob", tx.paint((16, 16), (0.55, 0.52, 0.45), rng, 0.0), (0.1, 0.1))
    windows_in = [0] * len(plan.heights)
    for run in runs:
        axis, line, s, e, n, label = run
        room = plan.room_of[label]
        height = plan.heights[label]
        if is_exterior(plan, run):
            if e - s < 1.3 or windows_in[label] >= 2 or rng.random() > 0.7:
                continue
            width = float(rng.uniform(0.7, min(2.2, e - s - 0.5)))
            start = float(rng.uniform(s + 0.25, e - 0.25 - width))
            sill, top = float(rng.uniform(0.5, 1.0)), float(min(height - 0.25, rng.uniform(1.9, 2.3)))
            window(b, run, start, width, sill, top, pal)
            windows_in[label] += 1
            pos = [0.0, -(sill + top) / 2, 0.0]
            pos[0 if axis == 0 else 2] = line + n * 0.6
            pos[2 if axis == 0 else 0] = start + width / 2
            b.light(pos, intensity=tuple(tx.jitter_colour((0.45, 0.47, 0.5), rng, 0.1)), falloff_m=2.5)
            if rng.random() < 0.6:
                sun_patch(b, plan, run, start, width, sill, top, pal.floor[room], shifts[label], rng)
        elif e - s >= 1.3 and rng.random() < 0.35:
            width = float(rng.uniform(0.75, 0.9))
            start = float(rng.uniform(s + 0.15, e - 0.15 - width))
            closed_door(b, run, start, width, float(min(height - 0.2, rng.uniform(2.0, 2.1))), pal.frame, leaf, knob)
    blocked = door_leaves(b, plan, leaf, rng)
    interiors.lamps(b, plan, pal, rng)
    return blocked
