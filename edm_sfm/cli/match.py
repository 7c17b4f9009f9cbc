"""``edm-sfm match A B --out PICTURE``: match two panoramas and draw the matches."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from .common import add_aliked, add_weights, common_parser, matcher_options


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``match`` to the top-level subparsers."""
    from ..matching import MATCHERS

    p = subparsers.add_parser(
        "match", parents=[common_parser()], help="match two panoramas and draw the matches",
        description="Match panoramas A and B, verify the pair on the sphere and draw the matches "
        "(green: inliers of the relative pose, red: outliers).")
    p.add_argument("a", type=Path, help="first panorama")
    p.add_argument("b", type=Path, help="second panorama")
    p.add_argument("--out", type=Path, required=True, help="picture to write (PNG or JPEG)")
    p.add_argument("--matcher", choices=MATCHERS, default="sift")
    p.add_argument("--max-size", type=int, default=None, metavar="PX", help="match at most this width")
    add_weights(p)
    add_aliked(p)
    p.set_defaults(func=_cmd_match)


def _cmd_match(args: argparse.Namespace) -> int:
    import numpy as np

    from ..images import read_rgb
    from ..matching import load_matcher
    from ..matching.base import FeatureMatcher, verify_pair
    from ..sfm.pair_work import gravity_vector
    from ..viz import draw_matches, write_rgb

    if args.out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise InputError(f"--out {args.out}: the picture must be .png, .jpg or .jpeg")
    if not args.out.parent.is_dir():
        raise InputError(f"--out {args.out}: no folder {args.out.parent}")
    if args.max_size is not None and args.max_size < 64:
        raise InputError(f"--max-size {args.max_size}: must be at least 64 pixels")
    rgb_a, rgb_b = read_rgb(args.a, args.max_size), read_rgb(args.b, args.max_size)
    matcher = load_matcher(args.matcher, **matcher_options(args, args.matcher))
    matches = matcher.match(rgb_a, rgb_b)
    # as reconstruct verifies a feature matcher's pairs: with both panoramas' gravity (the upright pose)
    gravity = (gravity_vector(rgb_a), gravity_vector(rgb_b)) if isinstance(matcher, FeatureMatcher) else None
    pose, verdict = verify_pair(matcher, matches, 2.0 * 360.0 / rgb_a.shape[1], gravity=gravity)
    inliers = pose.inliers if verdict.accepted else np.zeros(len(matches), bool)
    write_rgb(args.out, draw_matches(rgb_a, rgb_b, matches, inliers))
    if not args.quiet:
        print(f"{len(matches)} matches, {pose.num_inliers} inliers, pose: {verdict.reason} -> {args.out}")
    return 0
