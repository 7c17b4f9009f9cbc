"""The ``edm-sfm`` command line."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from pathlib import Path

from .. import __version__
from ..errors import InputError

EPILOG = """examples:
  edm-sfm demo                                  reconstruct the bundled synthetic sample, print accuracy
  edm-sfm reconstruct scans/flat out/flat       panoramas -> out/flat/{database.db,sparse/0,points.ply,report.json}
  edm-sfm reconstruct video_frames out --pairs sequential --window 8 --max-size 2048
  edm-sfm match a.jpg b.jpg --out viz.png       draw the matches of one pair

Images are equirectangular panoramas (width = 2 x height). Poses follow COLMAP: cam_from_world,
camera x right, y down, z forward; the model opens in COLMAP's GUI (File > Import model)."""


def _add_reconstruct(sub: argparse._SubParsersAction) -> None:
    from ..matching import MATCHERS
    from ..sfm.pipeline import MAPPERS, POSE_GRAPH_LOSSES, ReconstructOptions

    defaults = ReconstructOptions()
    p = sub.add_parser(
        "reconstruct", parents=[_common()],
        help="panoramas -> COLMAP database, model, PLY and report",
        description="Match every selected pair of panoramas, verify it on the sphere, write a COLMAP database "
        "(EQUIRECTANGULAR cameras) and run a mapper. Re-running on the same OUT resumes: pairs already in "
        "OUT/database.db are not matched again.",
    )
    p.add_argument("images", type=Path, help="folder of equirectangular panoramas (2:1)")
    p.add_argument("out", type=Path, help="output folder")
    p.add_argument("--matcher", choices=MATCHERS, default=defaults.matcher,
                   help="feature matcher (default %(default)s: ALIKED + LightGlue, trained on real photographs); "
                   "aliked+sift pools both matchers' matches, which placed more of the rendered empty-home tours "
                   "right (46 of 48 against 44) for about 1.1x the time")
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
    p.add_argument("--pairs", choices=("exhaustive", "sequential"), default=defaults.pairs,
                   help="which pairs to match (default %(default)s)")
    p.add_argument("--window", type=int, default=None,
                   help=f"with --pairs sequential: match frames at most this far apart (default {defaults.window})")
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
    _add_weights(p)
    _add_aliked(p)
    p.add_argument("--dense", action="store_true", help="then run `edm-sfm dense OUT` (EDM depth maps, cloud, mesh)")
    p.set_defaults(func=_cmd_reconstruct)


def _add_weights(p: argparse.ArgumentParser, refine: bool = True) -> None:
    p.add_argument("--weights", type=Path, default=None, metavar="FILE",
                   help="EDM weights: a safetensors file from `edm-sfm train`, or the authors' TorchScript "
                   "model.pt (default: the shipped weights)")
    if not refine:  # `dense` refines along epipolar arcs instead (--epipolar-radius)
        return
    p.add_argument("--refine", type=int, default=4, metavar="PX",
                   help="EDM: move each sparse match up to PX pixels (at 640 wide) to its best photometric "
                   "correlation and keep the ones that found a sure peak; 0: the network's matches as they are "
                   "(default %(default)s)")


def _add_aliked(p: argparse.ArgumentParser) -> None:
    p.add_argument("--projection", choices=("erp", "twin", "cube"), default="erp",
                   help="aliked / disk: detect on the ERP itself (padded across the seam), on it and on a copy turned "
                   "90 degrees for the polar caps (twin), or on six perspective views of 100 degrees (cube) "
                   "(default %(default)s: the best on the empty-home benchmark)")
    p.add_argument("--max-keypoints", type=int, default=4096, metavar="N",
                   help="aliked / disk: keypoints per panorama (default %(default)s)")
    p.add_argument("--device", default="auto", help="edm / aliked / disk: torch device, e.g. cpu or cuda (default: "
                   "cuda when there is one)")


def _matcher_options(args: argparse.Namespace, matcher: str = "edm") -> dict:
    """The options of ``load_matcher(matcher, ...)`` given on the command line."""
    if "+" in matcher:  # a union (aliked+sift): the options of its parts
        return {k: v for part in matcher.split("+") for k, v in _matcher_options(args, part).items()}
    if matcher in ("aliked", "disk"):
        if args.max_keypoints < 1:
            raise InputError(f"--max-keypoints {args.max_keypoints}: must be at least 1")
        return {"projection": args.projection, "max_keypoints": args.max_keypoints, "device": args.device}
    if matcher != "edm":
        return {}
    options = {"refine": args.refine} if getattr(args, "refine", None) is not None else {}
    if getattr(args, "device", None) is not None:
        options["device"] = args.device
    return {**options, "weights": args.weights} if args.weights is not None else options


def _cmd_reconstruct(args: argparse.Namespace) -> int:
    from ..dense.pipeline import DenseOptions
    from ..sfm.pipeline import ReconstructOptions, reconstruct

    if args.window is not None and args.pairs != "sequential":
        raise InputError(f"--window {args.window}: only with --pairs sequential")
    for flag, value in (("--scale-from", args.scale_from), ("--pose-graph-loss", args.pose_graph_loss)):
        if value is not None and args.mapper != "gtsam":
            raise InputError(f"{flag} {value}: only with --mapper gtsam (not {args.mapper})")
    given = {"window": args.window, "pose_graph_loss": args.pose_graph_loss}
    options = ReconstructOptions(
        matcher=args.matcher, mapper=args.mapper, max_size=args.max_size or None, mask_dir=args.masks,
        mask_nadir=args.mask_nadir, pairs=args.pairs, cell_size=args.cell_size, auto_mask=args.auto_mask,
        max_error_px=args.max_error, scale_from=args.scale_from,
        matcher_options=_matcher_options(args, args.matcher),
        **{k: v for k, v in given.items() if v is not None},
    )
    report = reconstruct(args.images, args.out, options, progress=not args.quiet, overwrite=args.overwrite)
    if not report["registered"]:
        pairs = report["pairs"]
        print(f"edm-sfm: no model: {report.get('no_model_reason', 'no panorama registered')} ({pairs['ok'] + pairs['pure_rotation']} of "
              f"{pairs['selected']} pairs verified; see {args.out}/report.json)", file=sys.stderr)
        return 1
    print(f"registered {report['registered']}/{report['images']} panoramas, {report['points3D']} points "
          f"-> {args.out}/sparse/0, {args.out}/points.ply, {args.out}/report.json")  # the result: also with -q
    if args.dense and report["registered"]:
        _run_dense(args.out, args.images, args, DenseOptions())
    return 0 if report["registered"] else 1


def _add_dense(sub: argparse._SubParsersAction) -> None:
    from ..dense.pipeline import add_dense_arguments

    p = sub.add_parser("dense", parents=[_common()], help="EDM depth maps, dense coloured cloud and mesh of a model",
                       description="For every registered panorama of OUT/sparse/0, match its most covisible "
                       "partners densely with EDM, slide every match along its epipolar arc to the best photometric "
                       "correlation, triangulate every pixel on rays, fuse the depths where at least "
                       "two pairs agree, and write OUT/dense/{depth/,points.ply,mesh.ply,report.json}. Panoramas "
                       "whose depth map exists are skipped (resume).")
    p.add_argument("out", type=Path, help="a folder written by `edm-sfm reconstruct`")
    p.add_argument("--images", dest="images_dir", type=Path, default=None,
                   help="the panoramas (default: the folder recorded in OUT/report.json)")
    add_dense_arguments(p)
    _add_weights(p, refine=False)
    p.set_defaults(func=_cmd_dense)


def _cmd_dense(args: argparse.Namespace) -> int:
    from ..dense.pipeline import dense_options

    images = args.images_dir
    if images is None:
        report_path = args.out / "report.json"
        images = json.loads(report_path.read_text()).get("images_dir") if report_path.exists() else None
        if images is None:
            raise InputError(f"{args.out}: no images folder recorded in report.json; pass --images DIR")
    _run_dense(args.out, Path(images), args, dense_options(args))
    return 0


def _run_dense(out: Path, images: Path, args: argparse.Namespace, options) -> None:
    from ..dense.pipeline import dense_reconstruct
    from ..matching import load_matcher

    matcher = load_matcher("edm", sample="dense", **_matcher_options(args))
    report = dense_reconstruct(out, images, matcher, options, progress=not args.quiet)
    if not args.quiet:
        print(f"{report['points']} points, {report['mesh_triangles']} triangles -> {out}/dense/")


def _add_match(sub: argparse._SubParsersAction) -> None:
    from ..matching import MATCHERS

    p = sub.add_parser("match", parents=[_common()], help="match two panoramas and draw the matches",
                       description="Match panoramas A and B, verify the pair on the sphere and draw the matches "
                       "(green: inliers of the relative pose, red: outliers).")
    p.add_argument("a", type=Path, help="first panorama")
    p.add_argument("b", type=Path, help="second panorama")
    p.add_argument("--out", type=Path, required=True, help="picture to write (PNG or JPEG)")
    p.add_argument("--matcher", choices=MATCHERS, default="sift")
    p.add_argument("--max-size", type=int, default=None, metavar="PX", help="match at most this width")
    _add_weights(p)
    _add_aliked(p)
    p.set_defaults(func=_cmd_match)


def _cmd_match(args: argparse.Namespace) -> int:
    import numpy as np

    from ..images import read_rgb
    from ..matching import load_matcher
    from ..matching.base import verify_pair
    from ..viz import draw_matches, write_rgb

    if args.out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise InputError(f"--out {args.out}: the picture must be .png, .jpg or .jpeg")
    if not args.out.parent.is_dir():
        raise InputError(f"--out {args.out}: no folder {args.out.parent}")
    if args.max_size is not None and args.max_size < 64:
        raise InputError(f"--max-size {args.max_size}: must be at least 64 pixels")
    rgb_a, rgb_b = read_rgb(args.a, args.max_size), read_rgb(args.b, args.max_size)
    matcher = load_matcher(args.matcher, **_matcher_options(args, args.matcher))
    matches = matcher.match(rgb_a, rgb_b)
    pose, verdict = verify_pair(matcher, matches, 2.0 * 360.0 / rgb_a.shape[1])
    inliers = pose.inliers if verdict.accepted else np.zeros(len(matches), bool)
    write_rgb(args.out, draw_matches(rgb_a, rgb_b, matches, inliers))
    if not args.quiet:
        print(f"{len(matches)} matches, {pose.num_inliers} inliers, pose: {verdict.reason} -> {args.out}")
    return 0


def _add_localize(sub: argparse._SubParsersAction) -> None:
    from ..matching import MATCHERS
    from ..sfm.localize import LocalizeOptions

    defaults = LocalizeOptions()
    p = sub.add_parser("localize", parents=[_common()], help="the pose of new panoramas in an existing map",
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
                   "MAP/localize/sparse/0 (their 2D-3D inliers; bundle adjustment with the map's poses fixed)")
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


def _add_export(sub: argparse._SubParsersAction) -> None:
    from ..export import FORMATS

    p = sub.add_parser("export", parents=[_common()], help="a reconstruction as pinhole views for 3DGS / NeRF tools",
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


def _add_demo(sub: argparse._SubParsersAction) -> None:
    from ..matching import MATCHERS
    from ..sfm.pipeline import MAPPERS

    p = sub.add_parser("demo", parents=[_common()], help="reconstruct the bundled synthetic sample and print its accuracy",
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


def _common() -> argparse.ArgumentParser:
    """Flags every command takes."""
    common = argparse.ArgumentParser(add_help=False)
    verbosity = common.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="store_true", help="log every step")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="no progress bars, only errors")
    return common


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="edm-sfm", description="Structure-from-Motion for 360° equirectangular panoramas.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"edm-sfm {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in (_add_reconstruct, _add_match, _add_localize, _add_export, _add_demo, _add_dense):
        add(sub)
    from ..data.cli import register as register_data
    from ..train.cli import register as register_train

    register_data(sub)
    register_train(sub)
    _add_bench(sub)
    return parser


def _add_bench(sub: argparse._SubParsersAction) -> None:
    from ..bench.dense import register as register_dense
    from ..bench.edm_stages import register as register_edm_stages
    from ..bench.features import register as register_features
    from ..bench.localize import register as register_localize
    from ..bench.sfm import register as register_sfm
    from ..bench.sift import register as register_sift
    from ..bench.tour import register as register_tour
    from ..bench.two_view import register as register_two_view
    from ..bench.verify import register as register_verify

    bench = sub.add_parser("bench", help="benchmarks that print numbers: two-view AUC, mappers, dense, whole tours, "
                           "SIFT against COLMAP's, verification, localisation",
                           description="Benchmarks on datasets with ground truth; each prints a table (or JSON).")
    benches = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK", required=True)
    register_two_view(benches)
    register_sfm(benches)
    register_dense(benches)
    register_tour(benches)
    register_sift(benches)
    register_verify(benches)
    register_localize(benches)
    register_edm_stages(benches)
    register_features(benches)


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
