"""``edm-sfm frames VIDEO OUT``: keyframes of a 360° video, ready for ``edm-sfm reconstruct OUT/images``."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from .common import common_parser

DESCRIPTION = """\
Keep the frames of an equirectangular 360° video (mp4 / mov / avi, as Insta360 and Theta export them) that
Structure-from-Motion needs: one per MIN_PARALLAX degrees of motion, the sharpest of its window.

motion: corners are tracked frame to frame (optical flow, on a copy at most 512 px wide), the camera's
rotation is removed and the median angle left is the parallax, in degrees: what walking adds (a new
viewpoint), not what turning does. Standing still adds none, so a pause gives no pile of frames; a fast
turn neither adds frames nor, as the tracks follow it, leaves a gap. In a small room 1 m of walk gives ~25°.
sharpness: variance of the Laplacian between latitudes +-60° (higher: sharper; motion blur lowers it).

Writes OUT/images/frame_NNNNNN.jpg (NNNNNN: the frame index) and OUT/frames.json (per kept frame: file,
index, timestamp_s, sharpness, motion, odometer, window). A re-run into the same OUT replaces the frames
its frames.json lists; another non-empty folder is refused unless --overwrite."""

# FrameOptions' defaults (edm_sfm.frames loads OpenCV and pycolmap: not when the parser is built)
MIN_PARALLAX, WINDOW, QUALITY = 8.0, 0.25, 95

EPILOG = """examples:
  edm-sfm frames walk.mp4 walk_frames                 a frame per 8° of parallax (~0.3-0.4 m in a room)
  edm-sfm frames walk.mp4 walk_frames --min-parallax 5 --max-frames 200
  edm-sfm frames walk.mp4 walk_frames --every 0.5     the sharpest frame of each half second
  edm-sfm reconstruct walk_frames/images walk_out --pairs sequential --window 8"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``frames`` to the top-level subparsers."""
    p = subparsers.add_parser("frames", parents=[common_parser()], help="keyframes of a 360° video",
                              description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("video", type=Path, help="an equirectangular video (frames 2:1)")
    p.add_argument("out", type=Path, help="the folder to write (images/ and frames.json)")
    p.add_argument("--min-parallax", type=float, default=MIN_PARALLAX, metavar="DEG",
                   help="keep a frame per DEG degrees of rotation-free parallax; smaller: more, closer frames "
                   "(default %(default)s)")
    p.add_argument("--window", type=float, default=WINDOW, metavar="FRACTION",
                   help="the candidates of a kept frame are those between (1 - FRACTION) and (1 + FRACTION) x "
                   "DEG of parallax since the last kept one; the sharpest is kept; below 1/3 (default "
                   "%(default)s)")
    p.add_argument("--every", type=float, default=None, metavar="SECONDS",
                   help="instead: the sharpest frame of every SECONDS of video, whatever the motion")
    p.add_argument("--max-frames", type=int, default=None, metavar="N",
                   help="at most N frames: beyond it, the N most evenly spaced in motion (--every: in time) of the "
                   "kept frames stay, the others are deleted")
    p.add_argument("--quality", type=int, default=QUALITY, metavar="Q",
                   help="JPEG quality of the frames (default %(default)s)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a non-empty OUT that is no frames output (its images/frame_*.jpg are removed)")
    p.set_defaults(func=_cmd_frames)


def _cmd_frames(args: argparse.Namespace) -> int:
    from ..frames import FrameOptions, extract_frames

    if not args.verbose:  # FFmpeg's own lines ("moov atom not found") would precede our one-line error
        os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    options = FrameOptions(min_parallax=args.min_parallax, window=args.window, every=args.every,
                           max_frames=args.max_frames, quality=args.quality, overwrite=args.overwrite)
    options.check()
    doc = extract_frames(args.video, args.out, options, progress=not args.quiet)
    rule = f"every {args.every:g} s" if args.every is not None else f"{args.min_parallax:g}° of parallax"
    print(f"frames: {len(doc['frames'])} of {doc['frames_read']} kept ({rule}) -> {args.out / 'images'}, "
          f"{args.out / 'frames.json'}")
    return 0
