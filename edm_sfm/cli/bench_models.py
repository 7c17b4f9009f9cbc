"""``edm-sfm bench edm-stages`` and ``bench features``: what the networks' predictions and features are worth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .common import add_size, common_parser, describe, size_option


def register(benches: argparse._SubParsersAction) -> None:
    """Add the network benchmarks to the ``bench`` group's subparsers."""
    _add_edm_stages(benches)
    _add_features(benches)


def _add_edm_stages(benches: argparse._SubParsersAction) -> None:
    from ..bench import edm_stages

    p = benches.add_parser("edm-stages", parents=[common_parser()], help="EDM's error at every stride and the "
                           "quality of its certainty, on pairs with dense ground truth",
                           description=describe(edm_stages.__doc__))
    p.add_argument("dataset", type=Path,
                   help="scenes with depth/ and true poses (data synth, data rotations, data replica)")
    p.add_argument("--weights", default=None, help="EDM safetensors (default: the shipped weights)")
    p.add_argument("--size", default=None, metavar="WxH",
                   help="input size (default: the weights' training size)")
    p.add_argument("--min-overlap", type=float, default=0.3,
                   help="pairs with at least this GT overlap (default %(default)s)")
    p.add_argument("--max-pairs", type=int, default=None)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    p.set_defaults(func=_cmd_edm_stages)


def _cmd_edm_stages(args: argparse.Namespace) -> int:
    from ..bench.edm_stages import format_table, stage_statistics
    from ..data.dataset import PairDataset
    from ..matching.edm.matcher import DEFAULT_WEIGHTS
    from ..matching.edm.model import load_model

    model = load_model(args.weights or DEFAULT_WEIGHTS)
    size = tuple(model.config.size)
    if args.size:
        size = size_option(args.size, 32)
    dataset = PairDataset(args.dataset, size=size, roll_augment=False, min_overlap=args.min_overlap)
    result = stage_statistics(model, dataset, args.max_pairs, progress=not args.quiet and not args.json)
    result["dataset"] = str(args.dataset)
    if args.out:
        args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0


def _add_features(benches: argparse._SubParsersAction) -> None:
    from ..bench import features
    from ..bench.features import NETWORKS

    p = benches.add_parser("features", parents=[common_parser()], help="which frozen features transfer: "
                           "nearest-neighbour matching of XFeat's, EDM's, ALIKED's and DISK's feature maps against "
                           "dense ground truth",
                           description=describe(features.__doc__))
    p.add_argument("dataset", type=Path,
                   help="scenes with depth/ and true poses (data synth, data rotations, data replica)")
    p.add_argument("--networks", nargs="+", choices=NETWORKS, default=list(NETWORKS))
    p.add_argument("--weights", default=None, help="EDM safetensors for the edm network (default: the shipped weights)")
    add_size(p, "640x320", "input size")
    p.add_argument("--stride", type=int, choices=(4, 8, 16, 32), default=8,
                   help="cell size in pixels (default %(default)s)")
    p.add_argument("--min-overlap", type=float, default=0.3)
    p.add_argument("--max-pairs", type=int, default=None)
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    p.set_defaults(func=_cmd_features)


def _cmd_features(args: argparse.Namespace) -> int:
    from ..bench.features import format_table, probe
    from ..data.dataset import PairDataset

    size = size_option(args.size, 32)
    dataset = PairDataset(args.dataset, size=size, roll_augment=False, min_overlap=args.min_overlap)
    result = probe(dataset, args.networks, args.stride, args.max_pairs, args.weights,
                   progress=not args.quiet and not args.json)
    result["dataset"] = str(args.dataset)
    if args.out:
        args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2) if args.json else format_table(result))
    return 0
