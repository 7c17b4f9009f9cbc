"""Rotation pairs from real panoramas: exact ground truth with real camera appearance.

A panorama and copies of it seen by the same camera turned (any yaw, pitch and roll up to ``max_tilt_deg``),
each with its own exposure, white balance, noise and JPEG (:func:`edm_sfm.data.generate.photometric`), or with
``capture=True`` seen through a 360° camera (:mod:`edm_sfm.data.capture`: a tripod fixed at every view's nadir,
vignetting, the lens seam, then exposure, white balance, noise, blur and JPEG). There is no parallax, so the pairs
test matching under real appearance and large rotations, not structure; the two-view benchmark scores them by
the rotation error alone. ``edm-sfm data rotations SRC OUT``.

Each scene also has ``depth/<view>.npy``: 1 wherever the view sees the panorama and 0 under the tripod. Under a
pure rotation every depth gives the same, exact correspondences, so the unit sphere is as true as any, and the
training set reader (:class:`edm_sfm.data.dataset.PairDataset`) reads these scenes like rendered ones.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from ..images import read_rgb, scan_folder
from ..sphere import look_rotation, rotate_erp
from . import capture
from .generate import photometric, write_pairs
from .pose_files import poses_document


def random_rotation(rng: np.random.Generator, max_tilt_deg: float) -> np.ndarray:
    """A rotation with any yaw and pitch and roll uniform within ``max_tilt_deg``."""
    tilt = math.radians(max_tilt_deg)
    return look_rotation(rng.uniform(-math.pi, math.pi), rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt))


def write_rotation_scene(rgb: np.ndarray, out: Path, copies: int = 3, max_tilt_deg: float = 30.0,
                         seed: int = 0, capture_effects: bool = False) -> Path:
    """Scene folder ``out`` (images/, depth/, poses.json, pairs.txt) of ``rgb`` and ``copies`` turned copies;
    ``capture_effects``: every view through one 360° camera rig (tripod, vignetting, seam; see the module)."""
    rng = np.random.default_rng(seed)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(exist_ok=True)
    height, width = rgb.shape[:2]
    rig = capture.make_rig(width, height, np.random.default_rng([seed, 2])) if capture_effects else None
    names, poses = [], []
    for k in range(copies + 1):
        rotation = np.eye(3) if k == 0 else random_rotation(rng, max_tilt_deg)
        view = rotate_erp(rgb, rotation, cv2.INTER_CUBIC).astype(np.float32) / 255.0  # cam_from_world = rotation
        depth = np.ones((height, width), np.float32)
        if rig is None:
            image = photometric(view, rng)
        else:
            image = capture.apply(view, rig, rng)
            depth[rig.tripod_alpha > 0.01] = 0.0  # the tripod turns with the camera: it is not the scene
        name = f"view_{k}.png"
        cv2.imwrite(str(out / "images" / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        np.save(out / "depth" / f"view_{k}.npy", depth)
        names.append(name)
        poses.append((rotation, np.zeros(3)))
    doc = poses_document(names, poses, width, height, scene_extent=0.0, seed=seed)
    (out / "poses.json").write_text(json.dumps(doc, indent=1))
    write_pairs(out / "pairs.txt", [(names[0], b, 1.0) for b in names[1:]])
    return out


def convert_rotations(src: str | Path, out: str | Path, copies: int = 3, max_tilt_deg: float = 30.0,
                      max_width: int | None = 1024, capture_effects: bool = False, seed: int = 0) -> list[Path]:
    """One rotation scene per panorama of the folder ``src`` (seeded by ``seed`` and its position in the sorted
    folder; ``seed`` 0 gives the scenes of earlier versions)."""
    scenes = []
    for index, info in enumerate(scan_folder(src)):
        rgb = read_rgb(info.path, max_width)
        scene_seed = index if seed == 0 else seed * 1000 + index
        scenes.append(write_rotation_scene(rgb, Path(out) / Path(info.name).stem, copies, max_tilt_deg,
                                           seed=scene_seed, capture_effects=capture_effects))
    return scenes
