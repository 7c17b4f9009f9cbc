"""``edm-sfm export OUT DEST``: a reconstruction as pinhole views for 3DGS / NeRF tools."""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import common_parser


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``export`` to the top-level subparsers."""
    from ..export import FORMATS

    p = subparsers.add_parser(
        "export", parents=[common_parser()], help="a reconstruction as pinhole views for 3DGS / NeRF tools",
        description="Render every registered panorama of OUT into virtual pinhole views and write "
        "them with their poses as a COLMAP model of PINHOLE cameras (colmap-pinhole: what Gaussian "
        "splatting reads), as nerfstudio's transforms.json (nerfstudio), or write the coloured "
        "points (ply).")
    p.add_argument("out", type=Path, help="a folder written by `edm-sfm reconstruct`")
    p.add_argument("dest", type=Path, help="the folder to write")
    p.add_argument("--format", dest="fmt", choices=FORMATS, default="colmap-pinhole",
                   help="default %(default)s")
    p.add_argument("--views", choices=("cube", "ring12"), default="cube",
                   help="six cube faces, or four yaws at three pitches (default %(default)s)")
    p.add_argument("--size", type=int, default=800, metavar="PX", help="view width = height (default %(default)s)")
    p.add_argument("--fov", type=float, default=90.0, metavar="DEG", help="view field of view (default %(default)s)")
    p.add_argument("--points", choices=("sparse", "dense"), default="sparse",
                   help="the model's points or the dense cloud of `edm-sfm dense` (default %(default)s)")
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from ..export import export

    summary = export(args.out, args.dest, args.fmt, args.views, args.size, args.fov, args.points,
                     progress=not args.quiet)
    print(f"{args.fmt}: {summary.get('views', 0)} views of {summary.get('panoramas', 0)} panoramas, "
          f"{summary.get('points3D', 'the')} points -> {args.dest}")
    return 0
