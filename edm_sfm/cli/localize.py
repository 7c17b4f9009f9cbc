"""``edm-sfm localize MAP QUERY...``: the pose of new panoramas in an existing map."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .common import common_parser


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``localize`` to the top-level subparsers."""
    from ..matching import MATCHERS
    from ..sfm.localize import LocalizeOptions

    defaults = LocalizeOptions()
    p = subparsers.add_parser(
        "localize", parents=[common_parser()], help="the pose of new panoramas in an existing map",
        description="Match each query panorama with the map's panoramas (by the map's matcher and "
        "settings), verify every pair, and pose the query against the map's 3D points through the "
        "verified pairs. Writes MAP/localize/poses.txt (name qw qx qy qz tx ty tz, cam_from_world) "
        "and MAP/localize/results.json (per query: ok or the reason, pose, centre, inliers, the map "
        "panoramas it matched, 1-sigma position and rotation uncertainty). A query that cannot be "
        "localised gets ok: false and its reason, never a made-up pose; exit 0 once every query "
        "was processed.")
    p.add_argument("map", type=Path, help="a `reconstruct` output folder, or a COLMAP model folder (with --images)")
    p.add_argument("queries", type=Path, nargs="+", metavar="QUERY", help="panorama files and / or folders")
    p.add_argument("--images", type=Path, default=None, help="the map's panoramas (default: the folder in its report)")
    p.add_argument("--matcher", choices=MATCHERS, default=None, help="default: the map's own")
    p.add_argument("--top-k", type=int, default=defaults.top_k, metavar="K",
                   help="the K verified map panoramas with most inliers give the 2D-3D points (default %(default)s)")
    p.add_argument("--candidates", type=int, default=defaults.candidates, metavar="N",
                   help="match and verify the N map panoramas most like the query (default %(default)s)")
    p.add_argument("--add", action="store_true", help="also register the localised queries into a copy of the map, "
                   "MAP/localize/sparse/0: their 2D-3D inliers, new points triangulated from their other "
                   "verified matches, and a bundle adjustment with the map's poses fixed")
    p.add_argument("--json", action="store_true", help="one JSON object per query on stdout")
    p.set_defaults(func=_cmd_localize)


def _cmd_localize(args: argparse.Namespace) -> int:
    from ..sfm.localize import LocalizeOptions, localize

    options = LocalizeOptions(top_k=args.top_k, candidates=args.candidates)
    results = localize(args.map, args.queries, args.images, args.matcher, options, progress=not args.quiet,
                       add=args.add)
    for r in results:
        if args.json:
            print(json.dumps({k: v for k, v in r.items() if k != "covariance_rotvec_centre"}))
        elif r["ok"]:
            print(f"{r['name']}: centre {[round(v, 3) for v in r['centre']]} +- {r['sigma_position']:.3g}, "
                  f"{r['inliers']} inliers, matched with {len(r['matched_with'])}")
        else:
            print(f"{r['name']}: not localised: {r['reason']}")
    if not args.quiet and not args.json:
        print(f"localised {sum(r['ok'] for r in results)} of {len(results)} -> {args.map}/localize/")
    return 0
