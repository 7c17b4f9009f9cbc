"""``edm-sfm dense OUT``: EDM depth maps, dense coloured cloud and mesh of a model."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from .common import add_dense_arguments, add_weights, common_parser, dense_options, matcher_options

if TYPE_CHECKING:
    from ..dense.pipeline import DenseOptions


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dense`` to the top-level subparsers."""
    p = subparsers.add_parser(
        "dense", parents=[common_parser()],
        help="EDM depth maps, dense coloured cloud and mesh of a model",
        description="For every registered panorama of OUT/sparse/0, match its most covisible "
        "partners densely with EDM, slide every match along its epipolar arc to the best "
        "photometric correlation, triangulate every pixel on rays, fuse the depths where at "
        "least two pairs agree, and write OUT/dense/{depth/,points.ply,mesh.ply,report.json}. "
        "Panoramas whose depth map exists are skipped (resume).")
    p.add_argument("out", type=Path, help="a folder written by `edm-sfm reconstruct`")
    p.add_argument("--images", dest="images_dir", type=Path, default=None,
                   help="the panoramas (default: the folder recorded in OUT/report.json)")
    add_dense_arguments(p)
    add_weights(p, refine=False)
    p.set_defaults(func=_cmd_dense)


def _cmd_dense(args: argparse.Namespace) -> int:
    from ..dense.pipeline import recorded_images

    run_dense(args.out, args.images_dir or recorded_images(args.out), args, dense_options(args))
    return 0


def run_dense(out: Path, images: Path | None, args: argparse.Namespace, options: DenseOptions) -> None:
    """The dense stage on ``out`` with the EDM matcher of the command line (also ``reconstruct --dense``)."""
    from ..dense.pipeline import dense_reconstruct
    from ..matching import load_matcher

    matcher = load_matcher("edm", sample="dense", **matcher_options(args))
    report = dense_reconstruct(out, images, matcher, options, progress=not args.quiet)
    if not args.quiet:
        print(f"{report['points']} points, {report['mesh_triangles']} triangles -> {out}/dense/")
