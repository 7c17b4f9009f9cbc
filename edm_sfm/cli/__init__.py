"""The ``edm-sfm`` command line: :func:`main` parses the arguments and runs one command.

Each command group lives in its own module of this package with a ``register(subparsers)``; the arguments
several commands share are in :mod:`.common`. Library modules never import this package.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from .. import __version__
from ..errors import InputError
from . import bench, data, demo, dense, export, export_weights, frames, localize, match, reconstruct, train, view

EPILOG = """examples:
  edm-sfm demo                                  reconstruct the bundled synthetic sample, print accuracy
  edm-sfm reconstruct scans/flat out/flat       panoramas -> out/flat/{database.db,sparse/0,points.ply,report.json}
  edm-sfm reconstruct video_frames out --pairs sequential --window 8 --max-size 2048
  edm-sfm match a.jpg b.jpg --out viz.png       draw the matches of one pair
  edm-sfm view out/flat --serve                 look at it: out/flat/viewer/index.html, out/flat/report.html

Images are equirectangular panoramas (width = 2 x height). Poses follow COLMAP: cam_from_world,
camera x right, y down, z forward; the model opens in COLMAP's GUI (File > Import model)."""


def build_parser() -> argparse.ArgumentParser:
    """The ``edm-sfm`` parser: every command of the package's command modules, in the order of its help."""
    parser = argparse.ArgumentParser(
        prog="edm-sfm", description="Structure-from-Motion for 360° equirectangular panoramas.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"edm-sfm {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in (reconstruct, frames, match, localize, view, export, demo, dense, data, train, export_weights,
                    bench):
        command.register(sub)
    return parser


def _quiet_colmap(verbose: bool) -> None:
    """COLMAP logs every mapper step to stderr; show only its warnings and errors unless -v."""
    import pycolmap

    pycolmap.logging.minloglevel = 0 if verbose else 1


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    level = logging.DEBUG if args.verbose else logging.ERROR if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    _quiet_colmap(verbose=args.verbose)
    signal.signal(signal.SIGTERM, _interrupt)  # a kill (SIGTERM) stops like Ctrl-C: locks released, resumable
    try:
        return args.func(args)
    except InputError as error:
        print(f"edm-sfm: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("edm-sfm: interrupted (re-run the same command to resume)", file=sys.stderr)
        return 130
