"""``edm-sfm frames VIDEO OUT``: keyframes of an equirectangular 360° video for Structure-from-Motion.

Every frame is read once (OpenCV's video reader) and looked at as a grey image at most ``ANALYSIS_WIDTH`` wide.
*Motion* is the parallax the camera gained: corners (``goodFeaturesToTrack``, polar caps left out) are tracked
frame to frame with pyramidal Lucas-Kanade (forward-backward checked, the image padded across the seam so that
a turn does not lose them), turned into bearings, and the rotation from the reference frame is removed (Kabsch on
the bearings); the median angle left is the parallax, which a pure turn does not raise and a pause does not grow.
The reference moves on after each ``REBASE_DEG`` of parallax (or when half the tracks are lost), banking what it
measured, so the odometer adds up the parallax along the walk (not just the chord from the last kept frame) and
noise does not pile up while the camera stands still. *Sharpness* is the variance of the Laplacian of the grey
image between latitudes +-``CAP_LATITUDE_DEG`` (the tripod and the zenith carry no detail).

A frame is kept per ``min_parallax`` degrees of motion: the window of candidates opens when the odometer has
gained ``(1 - window) * min_parallax`` since the last kept frame and closes at ``(1 + window) * min_parallax``;
the sharpest frame of the window is kept. A pause inside a window only adds candidates (no frame is kept until
the walk goes on), a turn adds no motion. ``window`` < 1/3 keeps windows from overlapping. With ``every``
seconds instead, the sharpest frame of each interval is kept. ``max_frames`` thins the result to the frames most
evenly spaced in motion (or time).

Thresholds, chosen on the rendered walk of :func:`edm_sfm.data.video.make_walk_video` (the 6 x 5 m sample room,
5 cm a frame, 1.2-1.5° of parallax a frame there): ``min_parallax`` 8° keeps a frame every 0.25-0.6 m of that
walk (0.37 m on average, 15 frames of 142; 6° and 10° gave the same spacing CV of 0.19-0.27), about the steps of
the bundled sample that ``edm-sfm reconstruct`` registers at ease; deeper rooms give fewer frames per metre, as
they need. ``REBASE_DEG`` 1° is well above the tracking noise of a still camera (0.01-0.1° at 256 px) yet short
enough that the parallax chunks add up along a curved walk. ``window`` 0.25 makes a window of ~4° (3-4 frames
there): with 30 % of the frames blurred, no blurred frame was kept where its window held a sharp one.

Output: ``OUT/images/frame_NNNNNN.jpg`` (the frame index, sortable, so ``edm-sfm reconstruct OUT/images REC
--pairs sequential`` takes them in order) and ``OUT/frames.json`` (rewritten after every kept frame, ``complete``
at the end): per kept frame its file, index, timestamp_s, sharpness, motion (degrees of parallax since the
previous kept frame), odometer (degrees since the start) and window (first and last candidate index).
"""

from __future__ import annotations

import json
import logging
import math
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np
from tqdm import tqdm

from . import sphere
from .errors import InputError
from .fileio import write_bytes, write_json
from .geometry.two_view import kabsch
from .images import check_erp_size

log = logging.getLogger(__name__)

FORMAT = "edm-sfm frames"
VERSION = 1
ANALYSIS_WIDTH = 512
CAP_LATITUDE_DEG = 60.0
REBASE_DEG = 1.0
MAX_CORNERS = 400
MIN_TRACKS = 30
FORWARD_BACKWARD_PX = 1.0
NAME = re.compile(r"^frame_\d{6,}\.jpg$")


@dataclass(frozen=True)
class FrameOptions:
    """How ``extract_frames`` keeps frames (see the module docstring)."""

    min_parallax: float = 8.0
    window: float = 0.25
    every: float | None = None
    max_frames: int | None = None
    quality: int = 95
    overwrite: bool = False

    def check(self) -> None:
        """InputError for an option out of range."""
        if not self.min_parallax > 0:
            raise InputError(f"--min-parallax {self.min_parallax}: must be above 0")
        if not 0 <= self.window < 1 / 3:
            raise InputError(f"--window {self.window}: must be in [0, 1/3) (wider windows would overlap)")
        if self.every is not None and not self.every > 0:
            raise InputError(f"--every {self.every}: must be above 0 seconds")
        if self.max_frames is not None and self.max_frames < 1:
            raise InputError(f"--max-frames {self.max_frames}: must be at least 1")
        if not 1 <= self.quality <= 100:
            raise InputError(f"--quality {self.quality}: must be in 1-100")


# --- measuring frames ----------------------------------------------------------------------------


def analysis_grey(bgr: np.ndarray) -> np.ndarray:
    """The grey image the measures look at: at most ``ANALYSIS_WIDTH`` wide (area filter)."""
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY) if bgr.ndim == 3 else bgr
    h, w = grey.shape
    if w > ANALYSIS_WIDTH:
        grey = cv2.resize(grey, (ANALYSIS_WIDTH, ANALYSIS_WIDTH // 2), interpolation=cv2.INTER_AREA)
    return grey


def _cap_rows(height: int) -> slice:
    """The rows between latitudes +-CAP_LATITUDE_DEG."""
    margin = round(height * (90.0 - CAP_LATITUDE_DEG) / 180.0)
    return slice(margin, height - margin)


def sharpness(grey: np.ndarray) -> float:
    """Variance of the Laplacian of ``grey`` outside the polar caps (higher: sharper)."""
    return float(cv2.Laplacian(grey[_cap_rows(grey.shape[0])], cv2.CV_64F).var())


def rotation_free_parallax(ref: np.ndarray, cur: np.ndarray) -> float:
    """Median angle (degrees) between bearings ``cur`` (N, 3) and ``ref`` (N, 3) once the best rotation between
    them is removed (Kabsch, refitted once without the tracks beyond 3x the median)."""
    if len(ref) < 3:
        return 0.0
    R = kabsch(ref, cur)
    residual = sphere.angle_between(ref @ R.T, cur)
    inliers = residual <= max(3.0 * float(np.median(residual)), 1e-4)
    if inliers.sum() >= 3:
        R = kabsch(ref[inliers], cur[inliers])
        residual = sphere.angle_between(ref @ R.T, cur)
    return math.degrees(float(np.median(residual)))


class ParallaxOdometer:
    """Degrees of rotation-free parallax gained since the first frame (see the module docstring)."""

    def __init__(self) -> None:
        self.banked = 0.0
        self.prev: np.ndarray | None = None
        self.points = np.zeros((0, 2), np.float32)
        self.ref = np.zeros((0, 3))
        self.detected = 0
        self.pad = 0

    def _padded(self, grey: np.ndarray) -> np.ndarray:
        return cv2.copyMakeBorder(grey, 0, 0, self.pad, self.pad, cv2.BORDER_WRAP)

    def _bearings(self, points: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        return sphere.pixel_to_bearing(points.astype(np.float64) + 0.5, shape[1], shape[0])

    def _detect(self, grey: np.ndarray) -> None:
        h, w = grey.shape
        mask = np.zeros_like(grey)
        mask[_cap_rows(h)] = 255
        corners = cv2.goodFeaturesToTrack(grey, MAX_CORNERS, 0.01, max(3.0, w / 64), mask=mask, blockSize=5)
        self.points = np.zeros((0, 2), np.float32) if corners is None else corners.reshape(-1, 2)
        self.ref = self._bearings(self.points, grey.shape)
        self.detected = len(self.points)

    def _track(self, padded: np.ndarray, width: int) -> None:
        if not len(self.points):
            return
        p0 = (self.points + np.float32([self.pad, 0])).reshape(-1, 1, 2)
        lk = {"winSize": (21, 21), "maxLevel": 3,
              "criteria": (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)}
        p1, ok1, _ = cv2.calcOpticalFlowPyrLK(self.prev, padded, p0, None, **lk)
        back, ok2, _ = cv2.calcOpticalFlowPyrLK(padded, self.prev, p1, None, **lk)
        p1, back, p0 = p1.reshape(-1, 2), back.reshape(-1, 2), p0.reshape(-1, 2)
        good = (ok1.ravel() == 1) & (ok2.ravel() == 1) & (np.linalg.norm(back - p0, axis=1) < FORWARD_BACKWARD_PX)
        good &= (p1[:, 1] >= 0) & (p1[:, 1] < padded.shape[0])
        points = p1[good] - np.float32([self.pad, 0])
        points[:, 0] %= width
        self.points, self.ref = points, self.ref[good]

    def update(self, grey: np.ndarray) -> float:
        """Take the next frame's :func:`analysis_grey`; return the odometer (degrees) at it."""
        if self.prev is None:
            self.pad = grey.shape[1] // 8
            self._detect(grey)
            self.prev = self._padded(grey)
            return 0.0
        padded = self._padded(grey)
        self._track(padded, grey.shape[1])
        current = rotation_free_parallax(self.ref, self._bearings(self.points, grey.shape))
        if current >= REBASE_DEG or len(self.points) < max(MIN_TRACKS, self.detected // 2):
            self.banked += current
            current = 0.0
            self._detect(grey)
        self.prev = padded
        return self.banked + current


# --- reading ---------------------------------------------------------------------------------------


def open_video(path: str | Path) -> tuple[cv2.VideoCapture, dict]:
    """Open ``path``; InputError unless it is a readable video of 2:1 frames. Returns the reader (at frame 0)
    and ``fps``, ``frame_count`` (0 when the container does not say), ``width``, ``height``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such video file")
    cap = cv2.VideoCapture(str(path))
    ok, frame = cap.read() if cap.isOpened() else (False, None)
    if not ok or frame is None:
        cap.release()
        raise InputError(f"{path}: not a video OpenCV can read (mp4 / mov / avi)")
    height, width = frame.shape[:2]
    check_erp_size(width, height, str(path))
    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
    info = {"fps": float(cap.get(cv2.CAP_PROP_FPS) or 0.0),
            "frame_count": max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0), "width": width, "height": height}
    return cap, info


def read_frames(cap: cv2.VideoCapture, fps: float) -> Iterator[tuple[int, float, np.ndarray]]:
    """(index, timestamp in seconds, BGR frame) of every frame: the container's timestamp where it gives one,
    else index / fps."""
    index = 0
    while True:
        ok, frame = cap.read()
        if not ok or frame is None:
            return
        ms = cap.get(cv2.CAP_PROP_POS_MSEC)
        stamp = ms / 1000.0 if ms > 0 or index == 0 else (index / fps if fps > 0 else float(index))
        yield index, stamp, frame
        index += 1


# --- the output folder ---------------------------------------------------------------------------


def _prepare_out(out: Path, overwrite: bool) -> None:
    """Make ``out`` ready: remove the frames of an earlier run (those its frames.json lists and the other
    images/frame_*.jpg); refuse a non-empty folder that is not a frames output unless ``overwrite`` (then its
    images/frame_*.jpg are removed too, other files are left)."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    doc_path = out / "frames.json"
    old = None
    if doc_path.is_file():
        try:
            old = json.loads(doc_path.read_text())
        except (OSError, ValueError):
            old = None
        if not isinstance(old, dict) or old.get("format") != FORMAT:
            old = None
    images = out / "images"
    ours = {p.name for p in images.glob("frame_*.jpg")} if images.is_dir() else set()
    if old is not None:  # also the frame an interrupted run wrote before listing it
        names = ours | {Path(f.get("file", "")).name for f in old.get("frames", []) if isinstance(f, dict)}
    elif out.is_dir() and any(not p.name.startswith(".") for p in out.iterdir()):
        if not overwrite:
            raise InputError(f"{out}: not empty and not an `edm-sfm frames` output (no frames.json of its own); "
                             "choose another folder or pass --overwrite")
        names = ours
    else:
        names = set()
    for name in names:
        if NAME.match(name):
            (images / name).unlink(missing_ok=True)
    doc_path.unlink(missing_ok=True)


class _Writer:
    """Writes kept frames and keeps frames.json up to date."""

    def __init__(self, out: Path, doc: dict, digits: int, quality: int) -> None:
        self.out, self.doc, self.digits, self.quality = out, doc, digits, quality

    def keep(self, index: int, stamp: float, sharp: float, odometer: float, window: tuple[int, int],
             frame: np.ndarray) -> None:
        ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        name = f"images/frame_{index:0{self.digits}d}.jpg"
        write_bytes(self.out / name, data.tobytes())
        frames = self.doc["frames"]
        motion = odometer - frames[-1]["odometer"] if frames else 0.0
        frames.append({"file": name, "index": index, "timestamp_s": round(stamp, 4), "sharpness": round(sharp, 2),
                       "motion": round(motion, 3), "odometer": round(odometer, 3), "window": list(window)})
        self.save()

    def save(self) -> None:
        write_json(self.out / "frames.json", self.doc)


def thin(keys: list[float], count: int) -> list[int]:
    """Indices of ``count`` of the sorted ``keys`` closest to ``count`` evenly spaced values from the first to the
    last (the first and last kept), in order."""
    if count >= len(keys):
        return list(range(len(keys)))
    if count == 1:
        return [0]
    chosen: list[int] = []
    keys_a = np.asarray(keys, float)
    for k, target in enumerate(np.linspace(keys_a[0], keys_a[-1], count)):
        lo = chosen[-1] + 1 if chosen else 0
        hi = len(keys) - (count - k)  # leave room for the targets still to come
        chosen.append(lo + int(np.argmin(np.abs(keys_a[lo:hi + 1] - target))))
    return chosen


# --- the command -----------------------------------------------------------------------------------


def extract_frames(video: str | Path, out: str | Path, options: FrameOptions = FrameOptions(),
                   progress: bool = True) -> dict:
    """Keep the frames of ``video`` (see the module docstring) in ``out``; return the frames.json document."""
    options.check()
    started = time.perf_counter()
    cap, info = open_video(video)
    out = Path(out)
    _prepare_out(out, options.overwrite)
    (out / "images").mkdir(parents=True, exist_ok=True)
    doc = {"format": FORMAT, "version": VERSION, "video": str(video), **info, "frames_read": 0, "complete": False,
           "options": {k: v for k, v in asdict(options).items() if k != "overwrite"},
           "analysis": {"width": ANALYSIS_WIDTH, "cap_latitude_deg": CAP_LATITUDE_DEG, "rebase_deg": REBASE_DEG},
           "frames": []}
    writer = _Writer(out, doc, max(6, len(str(info["frame_count"]))), options.quality)
    odometer = ParallaxOdometer()
    thr, a = options.min_parallax, options.window
    last = -thr  # the odometer at the last kept frame: the first window is [-a, a] * thr around the start
    best: tuple | None = None  # (sharpness, index, stamp, odometer, frame) of the best candidate
    first = -1
    bin_of = None
    bar = tqdm(total=info["frame_count"] or None, desc="frames", unit="frame", disable=not progress)
    try:
        for index, stamp, frame in read_frames(cap, info["fps"]):
            grey = analysis_grey(frame)
            sharp, reading = sharpness(grey), odometer.update(grey)
            if options.every is not None:
                b = math.floor(stamp / options.every + 1e-9)
                if best is not None and b != bin_of:
                    writer.keep(best[1], best[2], best[0], best[3], (first, index - 1), best[4])
                    best = None
                if best is None:
                    bin_of, first = b, index
                if best is None or sharp > best[0]:
                    best = (sharp, index, stamp, reading, frame)
            else:
                if best is not None and reading - last > (1 + a) * thr:
                    writer.keep(best[1], best[2], best[0], best[3], (first, index - 1), best[4])
                    last, best = best[3], None
                if reading - last >= (1 - a) * thr and (best is None or sharp > best[0]):
                    first = index if best is None else first
                    best = (sharp, index, stamp, reading, frame)
            doc["frames_read"] = index + 1
            bar.update(1)
            bar.set_postfix(kept=len(doc["frames"]), refresh=False)
        if best is not None:
            writer.keep(best[1], best[2], best[0], best[3], (first, doc["frames_read"] - 1), best[4])
    finally:
        bar.close()
        cap.release()
    frames = doc["frames"]
    if options.max_frames is not None and len(frames) > options.max_frames:
        key = "timestamp_s" if options.every is not None else "odometer"
        chosen = set(thin([f[key] for f in frames], options.max_frames))
        for k, f in enumerate(frames):
            if k not in chosen:
                (out / f["file"]).unlink(missing_ok=True)
        frames[:] = [f for k, f in enumerate(frames) if k in chosen]
        for prev, f in zip(frames, frames[1:]):
            f["motion"] = round(f["odometer"] - prev["odometer"], 3)
    doc["complete"] = True
    doc["seconds"] = round(time.perf_counter() - started, 2)
    writer.save()
    log.info("%d of %d frames kept in %.1f s", len(frames), doc["frames_read"], doc["seconds"])
    return doc
