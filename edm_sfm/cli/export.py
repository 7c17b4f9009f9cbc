"""``edm-sfm export OUT DEST``: a reconstruction as pinhole views for 3DGS / NeRF tools; ``edm-sfm bench export``:
the checks of an export, as numbers."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .common import common_parser, describe

VIEWS_HELP = ("cube: the six 90° faces; ring12: yaws 0, 90, 180, 270 at pitches -45, 0, 45; N (3 to 36): N yaws "
              "evenly round the horizon plus the zenith and nadir views (--fov at least 360/N; at 90 they cover the "
              "whole sphere when N is a multiple of 4, else 99-99.9 %%: --fov 100 closes the slivers); erp "
              "(nerfstudio only): no views, the panoramas themselves as EQUIRECTANGULAR cameras (default %(default)s)")


def _add_export_arguments(p: argparse.ArgumentParser) -> None:
    from ..export import FORMATS, MAX_DENSE_POINTS

    p.add_argument("--format", dest="fmt", choices=FORMATS, default="colmap-pinhole",
                   help="default %(default)s")
    p.add_argument("--views", default="cube", metavar="cube|ring12|N|erp", help=VIEWS_HELP)
    p.add_argument("--size", type=int, default=800, metavar="PX", help="view width = height (default %(default)s)")
    p.add_argument("--fov", type=float, default=90.0, metavar="DEG", help="view field of view (default %(default)s)")
    p.add_argument("--points", choices=("sparse", "dense"), default="sparse",
                   help="the model's points or the dense cloud of `edm-sfm dense`, each point observed in the views "
                   "where the panoramas' dense depth says it is visible (default %(default)s)")
    p.add_argument("--max-points", type=int, default=MAX_DENSE_POINTS, metavar="N",
                   help="--points dense: at most N points (a random subset, seed 0) in the COLMAP model and "
                   "transforms.json's points.ply (default %(default)s)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``export`` to the top-level subparsers."""
    p = subparsers.add_parser(
        "export", parents=[common_parser()], help="a reconstruction as pinhole views for 3DGS / NeRF tools",
        description="Render every registered panorama of OUT into virtual pinhole views and write "
        "them with their poses as a COLMAP model of PINHOLE cameras (colmap-pinhole: what Gaussian "
        "splatting reads), as nerfstudio's transforms.json (nerfstudio; --views erp: the panoramas as "
        "EQUIRECTANGULAR cameras), as six cube faces per panorama (cubemap), or write the coloured "
        "points and the dense mesh (ply).")
    p.add_argument("out", type=Path, help="a folder written by `edm-sfm reconstruct`")
    p.add_argument("dest", type=Path, help="the folder to write")
    _add_export_arguments(p)
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from ..export import export

    summary = export(args.out, args.dest, args.fmt, args.views, args.size, args.fov, args.points,
                     progress=not args.quiet, max_points=args.max_points)
    if args.fmt == "ply":
        print(f"ply: {summary['points']}" + (f", {summary['mesh']}" if summary["mesh"] else " (no dense mesh)"))
        return 0
    if summary.get("camera_model") == "EQUIRECTANGULAR":
        print(f"nerfstudio: {summary['panoramas']} panoramas as EQUIRECTANGULAR cameras -> {args.dest}")
        return 0
    covered = f", {100 * summary['coverage']:.1f} % of the sphere" if "coverage" in summary else ""
    points = "" if "points3D" not in summary else f", {summary['points3D']} points" + (
        f" (of {summary['points_source']} in the dense cloud)" if args.points == "dense" else "")
    print(f"{args.fmt}: {summary.get('views', 0)} views of {summary.get('panoramas', 0)} panoramas{covered}{points} "
          f"-> {args.dest}")
    return 0


def register_bench(benches: argparse._SubParsersAction) -> None:
    """Add ``bench export`` to the bench subparsers."""
    from ..bench import export as bench_export

    p = benches.add_parser("export", parents=[common_parser()], help="export a reconstruction and check it",
                           description=describe(bench_export.__doc__))
    p.add_argument("out", type=Path, help="a folder written by `edm-sfm reconstruct`")
    p.add_argument("--dest", type=Path, default=None, help="where to export (default: a temporary folder, removed)")
    _add_export_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.set_defaults(func=_cmd_bench_export)


def _cmd_bench_export(args: argparse.Namespace) -> int:
    from ..bench.export import format_table, run_export_bench

    result = run_export_bench(args.out, args.fmt, args.views, args.size, args.fov, args.points, args.dest,
                              args.max_points, progress=not args.quiet and not args.json)
    print(json.dumps(result) if args.json else format_table(result))
    return 0
