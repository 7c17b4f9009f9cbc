"""``edm-sfm reconstruct IMAGES OUT``: panoramas -> COLMAP database, model, PLY and report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import InputError
from .common import add_aliked, add_weights, common_parser, matcher_options
from .dense import run_dense


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``reconstruct`` to the top-level subparsers."""
    from ..matching import MATCHERS
    from ..matching.pairs import STRATEGIES
    from ..sfm.pipeline import MAPPERS, POSE_GRAPH_LOSSES, ReconstructOptions

    defaults = ReconstructOptions()
    p = subparsers.add_parser(
        "reconstruct", parents=[common_parser()],
        help="panoramas -> COLMAP database, model, PLY and report",
        description="Match every selected pair of panoramas, verify it on the sphere, write a COLMAP database "
        "(EQUIRECTANGULAR cameras) and run a mapper. Re-running on the same OUT resumes: pairs already in "
        "OUT/database.db are not matched again.",
    )
    p.add_argument("images", type=Path, help="folder of equirectangular panoramas (2:1)")
    p.add_argument("out", type=Path, help="output folder")
    p.add_argument("--matcher", choices=MATCHERS, default=defaults.matcher,
                   help="feature matcher (default %(default)s: ALIKED + LightGlue, trained on real photographs, and "
                   "SIFT, each pair matched by both and the matches pooled, a pair kept only when one of them "
                   "verifies it alone: on the rendered empty-home test tours at 2048 wide 46 of 48 placed right "
                   "with the gtsam mapper, none wrong, 44 right of 46 placed with colmap-global); aliked alone is "
                   "about 10 %% faster; sift for panoramas under about 640 pixels wide")
    p.add_argument("--mapper", choices=MAPPERS, default=defaults.mapper, help="pose solver (default %(default)s)")
    p.add_argument("--max-size", type=int, default=defaults.max_size, metavar="PX",
                   help="match at most this width in pixels; 0: full resolution (default %(default)s: a Ricoh "
                        "Theta's full size, the most accurate measured: on the 2048-wide empty-home test tours 44 of "
                        "48 placed right against 32 at 1024, for about 3x the matching time; larger panoramas are "
                        "matched at it so that memory stays bounded); outputs stay full size")
    p.add_argument("--mask-nadir", type=float, default=None, metavar="DEG",
                   help="ignore the bottom DEG degrees around the nadir (tripod, photographer)")
    p.add_argument("--masks", type=Path, default=None, metavar="DIR",
                   help="folder of masks <image name>.png (non-zero = use), as COLMAP expects")
    p.add_argument("--no-auto-mask", dest="auto_mask", action="store_false",
                   help="do not detect camera-fixed content (a tripod, a hand, a logo: the same pixels in every "
                   "panorama, which would match itself) to ignore; by default it is found from the panoramas "
                   "(at least 4) and written to OUT/masks/camera_fixed.png, its extent to report.json")
    p.add_argument("--pairs", choices=STRATEGIES, default=defaults.pairs,
                   help="which pairs to match (default %(default)s): exhaustive: every pair (N(N-1)/2); sequential: "
                   "frames of a video at most --window apart, plus --loops; retrieval: each panorama's --top-k most "
                   "similar ones, by a VLAD descriptor of its own local features (vocabulary learnt from this "
                   "capture, nothing downloaded; unchanged by a turn of the camera)")
    p.add_argument("--window", type=int, default=None,
                   help=f"with --pairs sequential: match frames at most this far apart (default {defaults.window})")
    p.add_argument("--top-k", type=int, default=None, metavar="K",
                   help=f"with --pairs retrieval: match each panorama with its K most similar ones, K*N/2 to K*N "
                   f"pairs (default {defaults.top_k}: on a 200-panorama empty-home walk-through 94-98 %% of them "
                   "overlap by 0.3 or more; on 60 of its panoramas with sift 357 pairs instead of 1770 placed the "
                   "same 19 right, see the README)")
    p.add_argument("--loops", type=int, default=None, metavar="K",
                   help="with --pairs sequential: also match each frame with its K most similar frames outside the "
                   f"window, by the ranking of --pairs retrieval (loop closures; default {defaults.loops}: none)")
    p.add_argument("--cell-size", type=float, default=defaults.cell_size, metavar="PX",
                   help="merge match locations within cells of this size into one keypoint (default %(default)s)")
    p.add_argument("--max-error", type=float, default=defaults.max_error_px, metavar="PX",
                   help="two-view inlier threshold in pixels at matching resolution (default %(default)s)")
    p.add_argument("--overwrite", action="store_true",
                   help="OUT was matched with other settings (matcher, size, threshold, masks): delete its matches "
                   "and dense outputs and match again (without it such a re-run stops with the differences)")
    p.add_argument("--scale-from", default=None, metavar="SPEC",
                   help="with --mapper gtsam: metric scale from camera-height=1.6 (metres above the floor) or "
                   "distance=NAME_A,NAME_B,METRES (default: median neighbour baseline = 1)")
    p.add_argument("--pose-graph-loss", choices=POSE_GRAPH_LOSSES, default=None,
                   help=f"with --mapper gtsam: robust loss of the pose graph (default {defaults.pose_graph_loss}); "
                   "gnc (graduated non-convexity, truncated "
                   "least squares) ignores wrong pairs outright where many are wrong (default %(default)s)")
    p.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="match on a running Dask cluster, its scheduler at ADDRESS (e.g. tcp://host:8786): each pair's "
                   "matching and verification run on the workers, this process alone writes OUT (the database is "
                   "the same as without it); the panoramas must be at the same path on every worker (needs "
                   "edm-sfm[dask]; see the README)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="match on a local Dask cluster of N single-threaded worker processes (needs edm-sfm[dask])")
    add_weights(p)
    add_aliked(p)
    p.add_argument("--dense", action="store_true", help="then run `edm-sfm dense OUT` (EDM depth maps, cloud, mesh)")
    p.set_defaults(func=_cmd_reconstruct)


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from ..dense.pipeline import DenseOptions
    from ..sfm.left_out import summarize_left_out
    from ..sfm.pipeline import ReconstructOptions, reconstruct

    for flag, value, strategy in (("--window", args.window, "sequential"), ("--loops", args.loops, "sequential"),
                                  ("--top-k", args.top_k, "retrieval")):
        if value is not None and args.pairs != strategy:
            raise InputError(f"{flag} {value}: only with --pairs {strategy}")
    for flag, value in (("--scale-from", args.scale_from), ("--pose-graph-loss", args.pose_graph_loss)):
        if value is not None and args.mapper != "gtsam":
            raise InputError(f"{flag} {value}: only with --mapper gtsam (not {args.mapper})")
    given = {"window": args.window, "top_k": args.top_k, "loops": args.loops, "pose_graph_loss": args.pose_graph_loss}
    options = ReconstructOptions(
        matcher=args.matcher, mapper=args.mapper, max_size=args.max_size or None, mask_dir=args.masks,
        mask_nadir=args.mask_nadir, pairs=args.pairs, cell_size=args.cell_size, auto_mask=args.auto_mask,
        max_error_px=args.max_error, scale_from=args.scale_from,
        matcher_options=matcher_options(args, args.matcher), dask=args.dask, workers=args.workers,
        **{k: v for k, v in given.items() if v is not None},
    )
    report = reconstruct(args.images, args.out, options, progress=not args.quiet, overwrite=args.overwrite)
    if not report["registered"]:
        pairs = report["pairs"]
        print(f"edm-sfm: no model: {report.get('no_model_reason', 'no panorama registered')} "
              f"({pairs['ok'] + pairs['pure_rotation']} of "
              f"{pairs['selected']} pairs verified; see {args.out}/report.json)", file=sys.stderr)
        return 1
    print(f"registered {report['registered']}/{report['images']} panoramas, {report['points3D']} points "
          f"-> {args.out}/sparse/0, {args.out}/points.ply, {args.out}/report.json")  # the result: also with -q
    if report.get("left_out"):
        print(f"left out {len(report['left_out'])}: {summarize_left_out(report['left_out'])} (report.json: left_out)")
    if args.dense and report["registered"]:
        run_dense(args.out, args.images, args, DenseOptions())
    return 0 if report["registered"] else 1
