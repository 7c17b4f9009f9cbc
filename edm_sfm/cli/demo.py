"""``edm-sfm demo``: reconstruct the bundled synthetic sample and print its accuracy."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .common import common_parser


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``demo`` to the top-level subparsers."""
    from ..matching import MATCHERS
    from ..sfm.pipeline import MAPPERS

    p = subparsers.add_parser(
        "demo", parents=[common_parser()], help="reconstruct the bundled synthetic sample and print its accuracy",
        description="Render the bundled synthetic indoor sample (deterministic, cached), reconstruct "
        "it and compare the poses with the ground truth after a similarity alignment.")
    p.add_argument("--out", type=Path, default=Path("edm-sfm-demo"), help="output folder (default %(default)s)")
    p.add_argument("--matcher", choices=MATCHERS, default="sift", help="matcher (default %(default)s)")
    p.add_argument("--mapper", choices=MAPPERS, default="gtsam", help="mapper (default %(default)s)")
    p.add_argument("--json", action="store_true", help="end with one JSON line of the figures")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    from ..demo import format_table, run_demo

    summary = run_demo(args.out, matcher=args.matcher, mapper=args.mapper, progress=not args.quiet)
    if not args.quiet:
        print(format_table(summary))
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k != "per_image"}))
    return 0 if summary["registered"] == summary["images"] else 1
