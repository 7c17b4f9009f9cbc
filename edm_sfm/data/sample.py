"""The bundled sample: a furnished 6 x 5 x 2.7 m room (:func:`sample_scene`), a walk through it
(:func:`sample_trajectory`) and its rendered folder (:func:`make_sample`; :func:`~edm_sfm.data.pose_files.load_poses`
reads its true poses back)."""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import cv2
import numpy as np

from edm_sfm import sphere
from edm_sfm.data import textures as tx
from edm_sfm.data.mesh import Scene, SceneBuilder, box, cylinder, room
from edm_sfm.data.pose_files import poses_document, write_gt_model
from edm_sfm.data.render import render_erp
from edm_sfm.fileio import atomic_path, write_bytes, write_json
from edm_sfm.geometry.poses import pose_from_center

SAMPLE_VERSION = 1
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
