"""``edm-sfm view OUT``: a reconstruction as a page to look at, ``OUT/viewer/index.html``, and ``OUT/report.html``."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from .common import common_parser

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``view`` to the top-level subparsers."""
    from ..viewer import DEFAULT_MAX_POINTS, POINT_SOURCES

    p = subparsers.add_parser(
        "view", parents=[common_parser()], help="write (and serve) a 3-D page and report.html of a reconstruction",
        description="Write OUT/viewer/index.html: the point cloud (subsampled), every registered panorama as a "
        "marker oriented by its pose and coloured by its mean reprojection error, the verified pairs as lines, "
        "the localised queries of `edm-sfm localize` with their uncertainty; click a panorama to stand inside it "
        "with the other panoramas drawn where it sees them. The page and its scripts are local files: it opens "
        "from disk with no network. Also writes OUT/report.html (options, timings, pairs, plots).")
    p.add_argument("out", type=Path, help="a `reconstruct` output folder")
    p.add_argument("--points", choices=POINT_SOURCES, default="auto",
                   help="the model's sparse points or the dense cloud of `edm-sfm dense` (default %(default)s: "
                   "dense when there is one)")
    p.add_argument("--max-points", type=int, default=DEFAULT_MAX_POINTS, metavar="N",
                   help="show at most N points, a random subset, seed 0 (default %(default)s)")
    p.add_argument("--serve", action="store_true", help="then serve OUT on http://127.0.0.1:PORT/ until Ctrl-C")
    p.add_argument("--port", type=int, default=8000, help="--serve: the port (0: any free one; default %(default)s)")
    p.set_defaults(func=_cmd_view)


def _cmd_view(args: argparse.Namespace) -> int:
    from ..errors import InputError
    from ..viewer.page import write_viewer
    from ..viewer.report import write_report

    if not 0 <= args.port <= 65535:
        raise InputError(f"--port {args.port}: must be 0 to 65535")
    summary = write_viewer(args.out, args.points, args.max_points)
    report = write_report(args.out)
    if not args.quiet:
        p = summary["points"]
        print(f"{summary['loaded']} ({p['source']}, {p['total']} in all) -> {summary['index']} "
              f"({summary['bytes'] / 1e6:.1f} MB, {summary['seconds']:.1f} s); {report}")
    if args.serve:
        from ..viewer.serve import serve

        serve(args.out, args.port)
    return 0
