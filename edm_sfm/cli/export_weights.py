"""``edm-sfm export-weights CHECKPOINT OUT``: a training checkpoint's model as a safetensors file."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import InputError
from .common import common_parser, describe


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``export-weights`` to the top-level subparsers."""
    from ..train import export

    p = subparsers.add_parser("export-weights", parents=[common_parser()],
                              help="a training checkpoint's model as a safetensors file (a run's model mid-way)",
                              description=describe(export.__doc__))
    p.add_argument("checkpoint", type=Path, help="a checkpoint of `edm-sfm train`, e.g. RUN/checkpoints/last.pt")
    p.add_argument("out", type=Path, help="the .safetensors file to write (for --weights)")
    p.set_defaults(func=_cmd_export_weights)


def _cmd_export_weights(args: argparse.Namespace) -> int:
    from ..train.export import export_checkpoint

    if not args.checkpoint.is_file():
        raise InputError(f"{args.checkpoint}: no such checkpoint")
    print(f"step {export_checkpoint(args.checkpoint, args.out)} -> {args.out}")
    return 0
