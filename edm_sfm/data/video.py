"""A rendered 360° walk as a video file, with its true camera path: the test input of ``edm-sfm frames``.

:func:`make_walk_video` renders ERP frames of a walk through the bundled sample room (:mod:`edm_sfm.data.sample`)
with a pause (the camera standing still) and a fast turn in place, adds sensor noise to every frame and motion
blur to some, and writes them with OpenCV's video writer (mp4v in .mp4, MJPG in .avi).
:func:`evaluate_keyframes` scores a ``frames.json`` against that truth: the spacing of the kept frames in distance
walked, the frames kept in the pause and the turn, and blurred frames kept where a sharp one was in their window.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from edm_sfm import sphere
from edm_sfm.data.render import render_erp
from edm_sfm.data.sample import _WAYPOINTS, _loop_points, sample_scene
from edm_sfm.fileio import atomic_path, write_json
from edm_sfm.geometry.poses import pose_from_center

# The default walk: (kind, frames); walk at STEP_M a frame, pause in place, turn TURN_DEG in place.
SCHEDULE = (("walk", 45), ("pause", 20), ("walk", 25), ("turn", 12), ("walk", 40))
STEP_M = 0.05
TURN_DEG = 180.0
CODECS = {".mp4": "mp4v", ".avi": "MJPG"}


def _path_xz() -> tuple[np.ndarray, np.ndarray]:
    """The sample room's walking loop (M, 2) and its cumulative arc length (M + 1,)."""
    curve = _loop_points(_WAYPOINTS)
    closed = np.vstack([curve, curve[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    return closed, arc


def walk_poses(schedule=SCHEDULE, step_m: float = STEP_M, turn_deg: float = TURN_DEG,
               start_m: float = 0.0) -> dict[str, np.ndarray]:
    """Per frame: ``centre`` (N, 3) world position, ``yaw`` (N,) radians, ``distance`` (N,) metres walked,
    ``kind`` (N,) the schedule entry ("walk", "pause", "turn"). The camera faces along the walk (heading of the
    loop) plus the turns made so far, 1.5 m above the floor with a 2 cm step bob."""
    closed, arc = _path_xz()
    distance, extra_yaw, kinds, yaws = [], [], [], []
    s, turned = start_m, 0.0
    for kind, count in schedule:
        for k in range(count):
            if kind == "walk":
                s += step_m
            elif kind == "turn":
                turned += math.radians(turn_deg) / count
            distance.append(s - start_m)
            extra_yaw.append(turned)
            kinds.append(kind)
    distance = np.array(distance)
    at = (start_m + distance) % arc[-1]
    xz = np.stack([np.interp(at, arc, closed[:, k]) for k in range(2)], axis=1)
    ahead = np.stack([np.interp((at + 0.3) % arc[-1], arc, closed[:, k]) for k in range(2)], axis=1) - xz
    yaws = np.arctan2(ahead[:, 0], ahead[:, 1]) + np.array(extra_yaw)
    height = 1.5 + 0.02 * np.sin(distance / 0.35 * math.pi)
    centre = np.stack([xz[:, 0], -height, xz[:, 1]], axis=1)
    return {"centre": centre, "yaw": yaws, "distance": distance, "kind": np.array(kinds)}


def motion_blur(image: np.ndarray, length: int, angle_deg: float) -> np.ndarray:
    """``image`` blurred along a line of ``length`` pixels at ``angle_deg`` (a camera shaken during exposure)."""
    size = length | 1
    kernel = np.zeros((size, size), np.float32)
    c, d = size // 2, (length - 1) / 2
    dx, dy = d * math.cos(math.radians(angle_deg)), d * math.sin(math.radians(angle_deg))
    cv2.line(kernel, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0, 1)
    return cv2.filter2D(image, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REFLECT)


def make_walk_video(path: str | Path, width: int = 256, fps: float = 10.0, blur_fraction: float = 0.3,
                    blur_px: int | None = None, noise: float = 1.5, seed: int = 0, schedule=SCHEDULE,
                    step_m: float = STEP_M, supersample: int = 1) -> dict:
    """Render the walk (:func:`walk_poses`) at ``width`` x ``width / 2`` and write it to ``path`` (.mp4: mp4v,
    .avi: MJPG) at ``fps``; a random ``blur_fraction`` of the frames get motion blur of ``blur_px`` (default
    width / 28) pixels in a random direction; every frame gets Gaussian noise of ``noise`` grey levels.

    Returns the truth (also written as JSON beside the video, ``path`` with suffix .json): ``video``, ``fps``,
    ``width``, ``height``, ``distance`` (metres walked at each frame), ``blurred`` (bool per frame), ``kind``,
    ``centre``, ``yaw``. The 142 frames at 256 x 128 take ~7 s (2 of them building the room)."""
    path = Path(path)
    codec = CODECS.get(path.suffix.lower())
    if codec is None:
        raise ValueError(f"{path}: write .mp4 or .avi")
    height = width // 2
    blur_px = blur_px or max(3, round(width / 28))
    poses = walk_poses(schedule, step_m)
    rng = np.random.default_rng([seed, 20])
    blurred = rng.random(len(poses["yaw"])) < blur_fraction
    scene = sample_scene(0)
    cache: dict[tuple, np.ndarray] = {}
    with atomic_path(path) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*codec), float(fps), (width, height))
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV cannot write {codec} video here")
        for i, (centre, yaw) in enumerate(zip(poses["centre"], poses["yaw"])):
            key = (*np.round(centre, 6), round(float(yaw), 6))
            if key not in cache:
                R, t = pose_from_center(sphere.look_rotation(float(yaw)).T, centre)
                cache = {key: render_erp(scene, R, t, width, height, supersample)[0]}
            frame = cache[key].astype(np.float32)
            if blurred[i]:
                frame = motion_blur(frame, blur_px, rng.uniform(-30.0, 30.0))
            frame = frame + rng.normal(0.0, noise, frame.shape)
            writer.write(np.ascontiguousarray(np.clip(np.rint(frame), 0, 255).astype(np.uint8)[:, :, ::-1]))
        writer.release()
    truth = {"video": str(path), "fps": float(fps), "width": width, "height": height,
             "distance": poses["distance"].tolist(), "blurred": blurred.tolist(), "kind": poses["kind"].tolist(),
             "centre": poses["centre"].tolist(), "yaw": poses["yaw"].tolist()}
    write_json(path.with_suffix(".json"), truth, indent=None)
    return truth


def evaluate_keyframes(frames_doc: dict, truth: dict) -> dict:
    """Score the kept frames of a ``frames.json`` against the walk's truth: ``kept``, ``gaps_m`` (distance walked
    between consecutive kept frames), ``gap_cv`` (their coefficient of variation, std / mean), ``in_pause`` /
    ``in_turn`` (kept frames inside the pause / the turn), ``blurred_kept`` (kept blurred frames) and
    ``blurred_with_sharp_in_window`` (kept blurred frames whose window held a sharp frame)."""
    kept = [f["index"] for f in frames_doc["frames"]]
    distance = np.asarray(truth["distance"])
    blurred = np.asarray(truth["blurred"])
    kind = np.asarray(truth["kind"])
    gaps = np.diff(distance[kept]) if kept else np.zeros(0)
    bad = [f["index"] for f in frames_doc["frames"]
           if blurred[f["index"]] and not blurred[f["window"][0]:f["window"][1] + 1].all()]
    return {"kept": len(kept), "gaps_m": [round(float(g), 3) for g in gaps],
            "gap_cv": float(gaps.std() / gaps.mean()) if len(gaps) > 1 and gaps.mean() > 0 else float("nan"),
            "in_pause": int(sum(kind[i] == "pause" for i in kept)),
            "in_turn": int(sum(kind[i] == "turn" for i in kept)),
            "blurred_kept": int(blurred[kept].sum()) if kept else 0, "blurred_with_sharp_in_window": len(bad)}
