"""Floor plans of the data engine's scenes and walk-through trajectories.

A floor plan is a grid of 0.1 m cells (x east, z north) labelled by space: rooms (a rectangle, an L of two
rectangles, a corridor) and the doorways that join them (their own low-ceiling passages); everything else is
solid. Walls are the vertical faces between a space and solid (or between a high and a low ceiling: door
lintels); :mod:`edm_sfm.data.interiors` builds them and furnishes the rooms. A camera walks through the free
floor (views 0.3-3 m apart, 1.2-1.7 m high, small tilts), crossing the doorways.
World frame as :mod:`edm_sfm.data.mesh`: y down, floor at y = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from edm_sfm import sphere
from edm_sfm.data.mesh import Scene
from edm_sfm.geometry.poses import pose_from_center

CELL = 0.1  # metres per plan cell
SOLID = -1
PLAN_KINDS = ("rect", "L", "corridor", "suite")  # drawn at random; "home" (3-5 rooms) only on request


@dataclass
class Plan:
    """A floor plan: ``labels[i, j]`` is the space of cell (x index i, z index j) or :data:`SOLID`;
    ``heights[label]`` its ceiling height (m); ``room_of[label]`` the room a space belongs to (doorways: the
    first room they join); ``doors`` the doorway labels; cell (0, 0) has its corner at the world origin."""

    labels: np.ndarray
    heights: list[float]
    room_of: list[int]
    doors: list[int] = field(default_factory=list)
    kind: str = "rect"

    def cells(self, label: int) -> np.ndarray:
        return self.labels == label

    def centre(self, label: int) -> np.ndarray:
        """World (x, z) of the centroid of a space."""
        i, j = np.nonzero(self.labels == label)
        return np.array([(i.mean() + 0.5) * CELL, (j.mean() + 0.5) * CELL])


def n_cells(metres: float) -> int:
    """The number of plan cells (at least 1) closest to ``metres``."""
    return max(1, int(round(metres / CELL)))


def make_plan(rng: np.random.Generator, kind: str | None = None) -> Plan:
    """A random floor plan of ``kind`` (default: random among :data:`PLAN_KINDS`)."""
    kind = kind or PLAN_KINDS[int(rng.choice(len(PLAN_KINDS), p=[0.2, 0.2, 0.2, 0.4]))]
    rects: list[tuple[int, int, int, int, int]] = []  # (room, i0, j0, i1, j1), cells [i0, i1) x [j0, j1)
    margin = 2
    if kind == "rect":
        w, d = n_cells(rng.uniform(3.0, 7.5)), n_cells(rng.uniform(3.0, 6.0))
        rects.append((0, margin, margin, margin + w, margin + d))
    elif kind == "L":
        w1, d1 = n_cells(rng.uniform(3.0, 6.0)), n_cells(rng.uniform(2.5, 4.0))
        w2, d2 = n_cells(rng.uniform(2.0, 3.5)), n_cells(rng.uniform(2.5, 4.5))
        rects += [(0, margin, margin, margin + w1, margin + d1),
                  (0, margin, margin + d1, margin + min(w1, w2), margin + d1 + d2)]
    elif kind == "corridor":
        w, d = n_cells(rng.uniform(1.4, 2.2)), n_cells(rng.uniform(6.0, 10.0))
        rects.append((0, margin, margin, margin + w, margin + d))
        if rng.random() < 0.7:  # a side room through a doorway
            j0 = margin + n_cells(rng.uniform(0.5, max(0.6, d * CELL - 4.0)))
            rects.append((1, margin + w + 1, j0, margin + w + 1 + n_cells(rng.uniform(2.5, 4.5)),
                          j0 + n_cells(rng.uniform(2.5, 4.0))))
    elif kind in ("suite", "home"):
        i0, j0 = margin, margin
        for room in range(int(rng.integers(2, 4) if kind == "suite" else rng.integers(3, 6))):
            w, d = n_cells(rng.uniform(2.8, 5.5)), n_cells(rng.uniform(2.8, 5.0))
            rects.append((room, i0, j0, i0 + w, j0 + d))
            if rng.random() < 0.5:  # next room east, sharing a 0.1 m wall, shifted along it
                i0, j0 = i0 + w + 1, j0 + int(rng.integers(-d // 3, d // 3 + 1))
            else:
                i0, j0 = i0 + int(rng.integers(-w // 3, w // 3 + 1)), j0 + d + 1
    else:
        raise ValueError(f"unknown plan kind {kind!r}; choose from {PLAN_KINDS}")

    lo = np.min([[r[1], r[2]] for r in rects], axis=0)
    rects = [(r, i0 - lo[0] + margin, j0 - lo[1] + margin, i1 - lo[0] + margin, j1 - lo[1] + margin)
             for r, i0, j0, i1, j1 in rects]
    size = np.max([[r[3], r[4]] for r in rects], axis=0) + margin
    labels = np.full(tuple(size), SOLID, np.int32)
    n_rooms = max(r[0] for r in rects) + 1
    for room, i0, j0, i1, j1 in rects:
        labels[i0:i1, j0:j1] = room
    height = rng.uniform(2.4, 3.1)
    heights = [height + (rng.uniform(-0.15, 0.15) if k else 0.0) for k in range(n_rooms)]
    plan = Plan(labels, heights, list(range(n_rooms)), kind=kind)
    for room in range(1, n_rooms):
        _add_door(plan, rng, room - 1, room)
    return plan


def _add_door(plan: Plan, rng: np.random.Generator, a: int, b: int) -> None:
    """Carve a doorway (0.8-1.1 m wide, 2.0-2.2 m high) through the one-cell wall between rooms a and b."""
    lab = plan.labels
    between = np.zeros(lab.shape, bool)  # solid cells with room a on one side and b on the other
    for axis in (0, 1):
        prev, nxt = np.roll(lab, 1, axis), np.roll(lab, -1, axis)
        between |= (lab == SOLID) & (((prev == a) & (nxt == b)) | ((prev == b) & (nxt == a)))
    i, j = np.nonzero(between)
    if len(i) == 0:
        return
    along = 1 if np.ptp(i) == 0 else 0  # the wall runs along z (constant i) or along x
    coords = np.sort((i, j)[along])
    width = min(n_cells(rng.uniform(0.8, 1.1)), len(coords))
    slack = len(coords) - width
    start = coords[0] + int(rng.integers(0, slack + 1)) if slack > 0 else coords[0]
    sel = ((i, j)[along] >= start) & ((i, j)[along] < start + width)
    label = len(plan.heights)
    lab[i[sel], j[sel]] = label
    plan.heights.append(min(rng.uniform(2.0, 2.2), min(plan.heights[a], plan.heights[b]) - 0.1))
    plan.room_of.append(a)
    plan.doors.append(label)


def free_mask(plan: Plan, blocked: np.ndarray, clearance: float) -> np.ndarray:
    """The cells of a space, not ``blocked``, at least ``clearance`` metres from solid and blocked cells."""
    from scipy.ndimage import distance_transform_edt

    walkable = (plan.labels != SOLID) & ~blocked
    return walkable & (distance_transform_edt(walkable) * CELL >= clearance)


@dataclass
class GeneratedScene:
    """A scene with its plan and the cells free for a camera (0.35 m from walls and furniture)."""

    scene: Scene
    plan: Plan
    free: np.ndarray
    seed: tuple


def _route(free: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> np.ndarray:
    from skimage.graph import route_through_array

    cost = np.where(free, 1.0, 1e6)
    path, _ = route_through_array(cost, a, b, fully_connected=True, geometric=True)
    return np.array(path, np.float64)


def walk(gen: GeneratedScene, num_views: int, rng: np.random.Generator,
         step_range: tuple[float, float] = (0.3, 3.0), typical_step: tuple[float, float] = (0.5, 2.0),
         height_range: tuple[float, float] = (1.25, 1.65)) -> list[tuple[np.ndarray, np.ndarray]]:
    """Camera poses ``(R, t)`` (cam_from_world) of a walk through the scene's rooms and doorways.

    Waypoints: free cells in every room in plan order, through the doorway centres; views are spaced
    ``step_range`` (default 0.3-3 m; 70 % of steps drawn from ``typical_step``) along the route, at a height
    drawn once from ``height_range`` (+-5 cm a view, within 1.2-1.7 m), with random yaw and tilts mostly under 2°
    (at most 5°).
    """
    plan, free = gen.plan, gen.free
    free_idx = np.argwhere(free)
    if len(free_idx) == 0:
        raise RuntimeError("no free floor for a camera")
    rooms = sorted(set(plan.room_of))
    if rng.random() < 0.5:
        rooms = rooms[::-1]

    def random_cell(label: int) -> tuple[int, int]:
        cand = np.argwhere(free & (plan.labels == label))
        cand = cand if len(cand) else free_idx
        return tuple(int(c) for c in cand[int(rng.integers(len(cand)))])

    way = [random_cell(rooms[0])]
    for prev, room in zip(rooms[:-1], rooms[1:]):
        door = [d for d in plan.doors if _joins(plan, d, prev, room)]
        if door:
            cells = np.argwhere(plan.labels == door[0])
            way.append(tuple(int(c) for c in cells[len(cells) // 2]))
        way.append(random_cell(room))
    while len(way) < 3:
        way.append(random_cell(rooms[-1]))
    walkable = free | np.isin(plan.labels, plan.doors)
    path = np.concatenate([_route(walkable, a, b) for a, b in zip(way[:-1], way[1:])])
    from scipy.ndimage import distance_transform_edt

    _, nearest = distance_transform_edt(~walkable, return_indices=True)  # snap any blocked cell to a free one
    path = np.stack([nearest[0][tuple(path.astype(int).T)], nearest[1][tuple(path.astype(int).T)]], 1)
    xz = (path + 0.5) * CELL
    seg = np.linalg.norm(np.diff(xz, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    length = max(arc[-1], 1e-6)

    positions, s, direction = [], float(rng.uniform(0, min(1.0, length))), 1.0
    for _ in range(num_views):
        positions.append(s)
        for _ in range(20):  # the next position: a step along the route, bouncing at its ends
            step = rng.uniform(*typical_step) if rng.random() < 0.7 else rng.uniform(*step_range)
            n = s + direction * step
            d = direction
            if n > length or n < 0:
                d = -direction
                n = s + d * step
            if 0 <= n <= length:
                p0, p1 = _at(xz, arc, s), _at(xz, arc, n)
                if step_range[0] <= np.linalg.norm(p1 - p0) <= step_range[1]:
                    s, direction = n, d
                    break
        else:  # no step along the route fits (a short route): jump to a route point at a valid distance
            dist = np.linalg.norm(xz - _at(xz, arc, s), axis=1)
            fits = np.flatnonzero((dist >= step_range[0]) & (dist <= step_range[1]))
            if len(fits):
                s = float(arc[fits[int(rng.integers(len(fits)))]])
    base_height = rng.uniform(*height_range)
    poses = []
    for s in positions:
        x, z = _at(xz, arc, s)
        h = float(np.clip(base_height + rng.uniform(-0.05, 0.05), 1.2, 1.7))
        tilt = math.radians(rng.uniform(0.0, 2.0) if rng.random() < 0.85 else rng.uniform(2.0, 5.0))
        azimuth = rng.uniform(0.0, 2 * math.pi)
        world_from_cam = sphere.look_rotation(float(rng.uniform(-math.pi, math.pi)), tilt * math.cos(azimuth),
                                              tilt * math.sin(azimuth))
        poses.append(pose_from_center(world_from_cam.T, np.array([x, -h, z])))
    return poses


def _joins(plan: Plan, door: int, a: int, b: int) -> bool:
    """Whether doorway ``door`` touches rooms a and b."""
    from scipy.ndimage import binary_dilation

    ring = binary_dilation(plan.labels == door, np.ones((3, 3), bool))
    touched = set(np.unique(plan.labels[ring]).tolist())
    return a in touched and b in touched


def _at(xz: np.ndarray, arc: np.ndarray, s: float) -> np.ndarray:
    return np.array([np.interp(s, arc, xz[:, 0]), np.interp(s, arc, xz[:, 1])])
