"""``edm-sfm bench``: the benchmark commands; each prints a table (or JSON).

The benchmarks themselves are :mod:`edm_sfm.bench`'s modules; their first docstring paragraph is the command's
description. This module holds the ``bench`` group and the pipeline benchmarks (two-view, mappers, dense, whole
tours, SIFT, verification, localisation, hand-written code against libraries); :mod:`.bench_models` those of the
networks, :mod:`.bench_speed` the speed benchmarks.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..errors import InputError
from . import bench_models, bench_speed, export
from .common import add_dense_arguments, common_parser, dense_options, describe


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench`` and its benchmarks to the top-level subparsers."""
    bench = subparsers.add_parser(
        "bench", help="benchmarks that print numbers: two-view AUC, mappers, dense, whole tours, SIFT against "
        "COLMAP's, verification, localisation, hand-written code against libraries",
        description="Benchmarks on datasets with ground truth; each prints a table (or JSON).")
    benches = bench.add_subparsers(dest="bench_command", metavar="BENCHMARK", required=True)
    for add in (_add_two_view, _add_sfm, _add_dense, _add_tour, _add_sift, _add_verify, _add_localize,
                _add_library):
        add(benches)
    bench_models.register(benches)
    bench_speed.register(benches)
    export.register_bench(benches)  # `bench export`: its arguments are `export`'s, so it lives in cli/export.py


def _add_two_view(benches: argparse._SubParsersAction) -> None:
    from ..bench import two_view
    from ..geometry import SOLVERS

    p = benches.add_parser("two-view", parents=[common_parser()],
                           help="relative-pose AUC@5/10/20 of matchers on a dataset",
                           description=describe(two_view.__doc__))
    p.add_argument("dataset", type=Path, help="a scene folder or a root of scene folders")
    p.add_argument("--matcher", nargs="+", default=["sift"], help="matchers to compare: sift, edm, edm-raw "
                   "(EDM without its photometric match refinement), aliked / disk (ALIKED / DISK + LightGlue); "
                   "options as NAME:KEY=VALUE,... "
                   "e.g. aliked:projection=cube (default: sift)")
    p.add_argument("--weights", default=None,
                   help="EDM weights for --matcher edm (safetensors, or a TorchScript release)")
    p.add_argument("--official", default=None, metavar="MODEL_PT",
                   help="also benchmark the authors' TorchScript release")
    p.add_argument("--device", default="auto")
    p.add_argument("--window", type=int, default=2, help="without pairs.txt: pairs at most this far apart (default 2)")
    p.add_argument("--min-overlap", type=float, default=0.3, help="minimum GT overlap of a pair (default 0.3)")
    p.add_argument("--max-pairs", type=int, default=None)
    p.add_argument("--max-error", type=float, default=0.5, metavar="DEG", help="RANSAC inlier threshold (default 0.5°)")
    p.add_argument("--solver", choices=(*SOLVERS, "upright"), nargs="+", default=["five-point"],
                   help="two-view solver(s), each pair matched once for all: pycolmap's 5-point or the 8-point "
                        "essential-matrix RANSAC, or upright (each panorama's gravity from its vertical lines, then "
                        "a yaw and a baseline; 5-point where no gravity is found) (default five-point)")
    p.add_argument("--mask-nadir", type=float, default=0.0, metavar="DEG",
                   help="drop matches within DEG of the nadir in either panorama (a tripod) (default: 0, none)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    p.set_defaults(func=_cmd_two_view)


def _cmd_two_view(args: argparse.Namespace) -> int:
    from ..bench.two_view import build_matchers, format_table, run_two_view

    matchers = build_matchers(args.matcher, args.weights, args.official, args.device)
    results = run_two_view(args.dataset, matchers, args.window, args.min_overlap, args.max_pairs, args.max_error,
                           progress=not args.quiet and not args.json, mask_nadir_deg=args.mask_nadir,
                           solver=args.solver)
    if args.out:
        args.out.write_text(json.dumps(results, indent=2))
    print(json.dumps(results, indent=2) if args.json else format_table(results))
    return 0


def _add_sfm(benches: argparse._SubParsersAction) -> None:
    from ..bench import sfm
    from ..bench.sfm import LAYOUTS, MAPPERS, SceneSpec

    p = benches.add_parser("sfm", parents=[common_parser()],
                           help="mappers on synthetic ERP databases: registration, pose errors, time",
                           description=describe(sfm.__doc__))
    p.add_argument("--layouts", default=",".join(LAYOUTS), help="comma-separated (default %(default)s)")
    p.add_argument("--views", type=_ints, default=[10, 30, 60], help="panoramas per scene (default 10,30,60)")
    p.add_argument("--seeds", type=_ints, default=[0], help="seeds (default 0)")
    p.add_argument("--mappers", default=",".join(MAPPERS), help="comma-separated (default %(default)s)")
    p.add_argument("--outlier-ratio", type=float, default=SceneSpec.outlier_ratio,
                   help="fraction of random matches per pair (default %(default)s)")
    p.add_argument("--points", type=int, default=SceneSpec.num_points,
                   help="surface points per scene; fewer = a more textureless scene (default %(default)s)")
    p.add_argument("--noise", choices=("pixel", "angular"), default=SceneSpec.noise,
                   help="keypoint noise model: isotropic in ERP pixels or on the sphere (default %(default)s)")
    p.add_argument("--wrong-pairs", type=int, default=SceneSpec.wrong_pairs,
                   help="far pairs given consistent false matches (default %(default)s)")
    p.add_argument("--wrong-kind", choices=("rotation", "symmetric"), default=SceneSpec.wrong_kind,
                   help="false pairs as a pure rotation, or as the room turned 180° (a false motion with translation "
                   "that two-view checks accept) (default %(default)s)")
    p.add_argument("--timing", type=int, default=0, metavar="N",
                   help="also time the gtsam mapper alone on an N-panorama hall (e.g. 100)")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    p.set_defaults(func=_cmd_sfm)


def _cmd_sfm(args: argparse.Namespace) -> int:
    from ..bench.sfm import SceneSpec, bench_scene, format_table, summarize

    rows = []
    mappers = [m for m in args.mappers.split(",") if m]
    for layout in [x for x in args.layouts.split(",") if x]:
        for views in args.views:
            for seed in args.seeds:
                spec = SceneSpec(layout=layout, num_views=views, seed=seed, outlier_ratio=args.outlier_ratio,
                                 num_points=args.points, wrong_pairs=args.wrong_pairs, noise=args.noise,
                                 wrong_kind=args.wrong_kind)
                rows.append(bench_scene(spec, mappers))
                if not args.json and not getattr(args, "quiet", False):
                    print(format_table(rows[-1:]).split("\n", 1)[1], flush=True)
    doc = {"rows": rows, "summary": summarize(rows)}
    if args.timing:
        doc["timing"] = bench_scene(SceneSpec(layout="hall", num_views=args.timing, num_points=12000), ["gtsam"])
    if args.json:
        print(json.dumps(doc, default=float))
    else:
        print(format_table(rows))
        print(json.dumps(doc["summary"], indent=1))
        if args.timing:
            print(format_table([doc["timing"]]))
            print("gtsam stages (s):", doc["timing"]["mappers"]["gtsam"]["seconds"])
    return 0

def _matchers(items: list[str]) -> list[str]:
    """``--matchers``: each argument a spec with options (NAME:KEY=VALUE,...) or comma-separated names."""
    return [m for item in items for m in ([item] if ":" in item else item.split(",")) if m]


def _ints(text: str) -> list[int]:
    """``"10,30"`` -> [10, 30]."""
    return [int(x) for x in text.split(",") if x]


def _add_dense(benches: argparse._SubParsersAction) -> None:
    from ..bench import dense

    p = benches.add_parser("dense", parents=[common_parser()],
                           help="dense cloud accuracy / completeness on the sample or a data-engine scene",
                           description=describe(dense.__doc__))
    p.add_argument("--work", type=Path, default=Path("edm-sfm-bench-dense"),
                   help="working folder (default %(default)s)")
    p.add_argument("--weights", type=Path, default=None, help="EDM weights (default: the shipped ones)")
    p.add_argument("--matcher", choices=("edm", "oracle"), default="edm",
                   help="oracle: the true correspondences instead of EDM, the dense stage's own ceiling "
                   "(default %(default)s)")
    add_dense_arguments(p)
    p.add_argument("--scene", type=Path, default=None, metavar="DIR",
                   help="a scene folder of `edm-sfm data synth` instead of the sample, on its true poses")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    p.set_defaults(func=_cmd_dense)


def _cmd_dense(args: argparse.Namespace) -> int:
    from ..bench.dense import format_table, run_dense_bench, run_scene_bench

    options = dense_options(args)
    if args.scene is not None:
        result = run_scene_bench(args.scene, args.work, args.weights, not args.quiet, args.matcher, options)
    else:
        result = run_dense_bench(args.work, args.weights, not args.quiet, args.matcher, options)
    print(format_table(result))
    if args.json:
        print(json.dumps(result))
    return 0


def _add_tour(benches: argparse._SubParsersAction) -> None:
    from ..bench import tour
    from ..bench.sfm import MAPPERS
    from ..bench.tour import MATCHERS
    from ..sfm.pipeline import ReconstructOptions

    p = benches.add_parser("tour", parents=[common_parser()],
                           help="matcher + mapper on rendered walk-throughs: registration and pose errors",
                           description=describe(tour.__doc__) + " Make scenes with e.g. `edm-sfm data synth "
                           "TOURS --scenes 6 --views-per-scene 12 --size 1024x512 --finish textureless --split test`.")
    p.add_argument("dataset", type=Path, help="a dataset folder of `edm-sfm data synth` (or one scene folder)")
    p.add_argument("--work", type=Path, required=True, help="folder for the databases (re-used by later runs)")
    p.add_argument("--matchers", nargs="+", default=[",".join(MATCHERS)], metavar="M",
                   help="matcher names, comma-separated, and / or specs NAME:KEY=VALUE,... "
                        "(e.g. --matchers sift,aliked aliked:detection_threshold=0.1) "
                        f"(default {','.join(MATCHERS)}; also aliked, disk)")
    p.add_argument("--max-error-px", type=float, default=ReconstructOptions.max_error_px,
                   help="two-view inlier threshold in pixels at the matching resolution (default %(default)s)")
    p.add_argument("--mappers", default=",".join(MAPPERS), help="comma-separated (default %(default)s)")
    p.add_argument("--pairs", default="exhaustive", help="pair selection as in reconstruct (default %(default)s)")
    p.add_argument("--scenes", type=int, default=None, metavar="N", help="only the first N scenes")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    p.set_defaults(func=_cmd_tour)


def _cmd_tour(args: argparse.Namespace) -> int:
    from ..bench.sfm import MAPPERS
    from ..bench.tour import bench_tour, format_table, summarize
    from ..data.generate import dataset_scenes

    scenes = dataset_scenes(args.dataset, args.scenes)
    matchers = _matchers(args.matchers)
    mappers = [m for m in args.mappers.split(",") if m]
    for mapper in mappers:
        if mapper not in MAPPERS:
            raise InputError(f"unknown mapper {mapper!r} (choose from: {', '.join(MAPPERS)})")
    progress = not args.json and not getattr(args, "quiet", False)
    results = []
    for scene in scenes:
        results.append(bench_tour(scene, args.work, matchers, mappers, progress, args.pairs, args.max_error_px))
        if progress:
            print(format_table(results[-1:]).split("\n", 1)[1], flush=True)
    doc = {"scenes": results, "summary": summarize(results)}
    if args.json:
        print(json.dumps(doc, default=float))
    else:
        print(format_table(results))
        print(json.dumps(doc["summary"], indent=1, default=float))
    return 0


def _add_sift(benches: argparse._SubParsersAction) -> None:
    from ..bench import sift

    p = benches.add_parser("sift", parents=[common_parser()],
                           help="our SIFT pipeline against COLMAP's own SIFT on the same panoramas",
                           description=describe(sift.__doc__) + " " + describe(sift.__doc__, 1) + " Set "
                           "OMP_NUM_THREADS to --threads for numpy's share of ours.")
    p.add_argument("images", type=Path, help="a folder of ERP panoramas, or a scene folder (images/, sparse/)")
    p.add_argument("--work", type=Path, required=True,
                   help="folder for the two sides: WORK/ours/ and WORK/colmap/ are emptied first")
    p.add_argument("--max-size", type=int, default=None, metavar="PX", help="width both sides work at "
                   "(default: full resolution)")
    p.add_argument("--threads", type=int, default=1, help="threads of COLMAP and OpenCV (default %(default)s)")
    p.add_argument("--max-features", type=int, default=8192, help="per image, both sides (default %(default)s)")
    p.add_argument("--sift", default="", metavar="K=V,...", help="more options of our SiftMatcher, e.g. "
                   "contrast_threshold=0.01,dsp_scales=3")
    p.add_argument("--mapper", default="gtsam", help="mapper run on each database, 'none' to skip "
                   "(default %(default)s)")
    p.add_argument("--rotated-from", type=Path, default=None, metavar="SRC", help="first write IMAGES as a scene of "
                   "SRC's panoramas and rotated, exposure-changed copies (exact ground truth)")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of the table")
    p.set_defaults(func=_cmd_sift)


def _cmd_sift(args: argparse.Namespace) -> int:
    from ..bench.sift import bench_sift, format_table, make_rotated_copies
    from ..matching import load_matcher

    if args.rotated_from is not None:
        if not args.rotated_from.is_dir():
            raise InputError(f"{args.rotated_from}: no such folder")
        make_rotated_copies(args.rotated_from, args.images, args.max_size or 1024)
    if not args.images.is_dir():
        raise InputError(f"{args.images}: no such folder")
    options = {"max_features": args.max_features, **_sift_options(args.sift)}
    try:
        load_matcher("sift", **options)
    except TypeError as error:
        raise InputError(f"--sift: {error}") from None
    mapper = None if args.mapper == "none" else args.mapper
    result = bench_sift(args.images, args.work, args.max_size, args.threads, options, mapper,
                        progress=not args.json and not args.quiet)
    print(json.dumps(result, default=float) if args.json else format_table(result))
    return 0

def _sift_options(text: str) -> dict:
    """``--sift k=v,k=v`` -> a dict of ints, floats or booleans."""
    from ..bench.two_view import parse_key_values

    options = parse_key_values(text, f"--sift {text}")
    for key, value in options.items():
        if isinstance(value, str):
            raise InputError(f"--sift {key}={value}: the value must be a number or true/false")
    return options


def _add_verify(benches: argparse._SubParsersAction) -> None:
    from ..bench import verify

    p = benches.add_parser("verify", parents=[common_parser()],
                           help="false-accept / true-accept rates of two-view verification",
                           description=describe(verify.__doc__))
    p.add_argument("--work", type=Path, required=True, help="folder for cached matches (re-used by later runs)")
    p.add_argument("--tours", type=Path, nargs="+", default=None, help="`data synth` datasets or scenes (default: 4 "
                   "small scenes rendered into WORK/scenes)")
    p.add_argument("--shared", type=Path, default=Path("../shared"),
                   help="folder with data/{replica360,polyhaven_indoor,sphorb_pairs,stella_vslam_pair} (used when "
                   "present; default %(default)s)")
    p.add_argument("--matchers", nargs="+", default=["sift,edm"], metavar="M",
                   help="comma-separated, or specs with options one per argument (e.g. --matchers aliked+sift "
                   "aliked:detect_scale=2) (default sift,edm)")
    p.add_argument("--per-scene", type=int, default=12, help="overlapping pairs per scene, and as many pairs across "
                   "scenes (default %(default)s)")
    p.add_argument("--sets", default=None, help="comma-separated subset of the sets")
    p.add_argument("--cached-only", action="store_true", help="only the pairs already matched into WORK (re-score)")
    p.add_argument("--no-upright", action="store_true",
                   help="verify the free pose only, without the panoramas' gravity and the upright pose")
    p.add_argument("--json", action="store_true", help="print one JSON document (rows and summary)")
    p.set_defaults(func=_cmd_verify)


def _cmd_verify(args: argparse.Namespace) -> int:
    from ..bench.verify import format_table, render_default_scenes, run, shared_pairs, summarize, synth_pairs
    from ..data.generate import scene_dirs
    from ..geometry.verify import VerifyOptions

    args.work.mkdir(parents=True, exist_ok=True)
    if args.tours is not None:
        missing = [t for t in args.tours if not t.is_dir()]
        if missing:
            raise InputError(f"{missing[0]}: no such folder")
        scenes = [s for t in args.tours for s in scene_dirs(t) if (s / "images").is_dir()]
    else:
        scenes = render_default_scenes(args.work)
    if len(scenes) < 2:
        raise InputError("bench verify needs at least two scenes")
    pairs = synth_pairs(scenes, args.per_scene)
    data = args.shared / "data"
    if data.is_dir():
        pairs += shared_pairs(data)
    if args.sets:
        wanted = set(args.sets.split(","))
        pairs = [p for p in pairs if p.set in wanted]
    matchers = _matchers(args.matchers)
    options = VerifyOptions(upright=not args.no_upright)
    rows = run(pairs, matchers, args.work, options,
               progress=not args.json and not args.quiet, cached_only=args.cached_only)
    summary = summarize(rows)
    if args.json:
        print(json.dumps({"rows": rows, "summary": summary}, default=float))
    else:
        print(format_table(summary))
        print(json.dumps({m: s["reasons"] for m, s in summary.items()}, indent=1))
    return 0


def _add_localize(benches: argparse._SubParsersAction) -> None:
    from ..bench import localize

    p = benches.add_parser("localize", parents=[common_parser()], help="leave-one-out localisation against maps",
                           description=describe(localize.__doc__))
    p.add_argument("dataset", type=Path, help="a dataset folder of `edm-sfm data synth` (or one scene folder)")
    p.add_argument("--work", type=Path, required=True, help="folder for the maps")
    p.add_argument("--matcher", default="sift", help="matcher of the maps (default %(default)s)")
    p.add_argument("--max-size", type=int, default=None, metavar="PX", help="matching width (default: full)")
    p.add_argument("--every", type=int, default=1, metavar="N", help="leave out every N-th panorama (default all)")
    p.add_argument("--scenes", type=int, default=None, metavar="N", help="only the first N scenes")
    p.add_argument("--unrelated", type=Path, nargs="*", default=[], help="query files / folders from elsewhere")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of the summary")
    p.set_defaults(func=_cmd_localize)


def _cmd_localize(args: argparse.Namespace) -> int:
    from ..bench.localize import bench_scene, summarize
    from ..data.generate import dataset_scenes
    from ..data.pose_files import load_poses
    from ..sfm.pipeline import ReconstructOptions

    scenes = dataset_scenes(args.dataset, args.scenes)
    options = ReconstructOptions(matcher=args.matcher, max_size=args.max_size)
    results = [bench_scene(scene / "images", load_poses(scene), args.work / scene.name, options, args.every,
                           args.unrelated if k == 0 else []) for k, scene in enumerate(scenes)]
    summary = summarize(results)
    if args.json:
        print(json.dumps({"scenes": results, "summary": summary}, indent=1))
    else:
        for key, value in summary.items():
            print(f"{key:>22}: {value:.4g}" if isinstance(value, float) else f"{key:>22}: {value}")
    return 0


def _add_library(benches: argparse._SubParsersAction) -> None:
    from ..bench import library

    p = benches.add_parser("library", parents=[common_parser()],
                           help="the hand-written geometry against pycolmap, open3d, scipy and GTSAM",
                           description=describe(library.__doc__) + " " + describe(library.__doc__, 1))
    p.add_argument("--parts", default=",".join(library.PARTS),
                   help="comma-separated subset of the parts (default %(default)s)")
    p.add_argument("--quick", action="store_true", help="small sizes and one seed (a first look, the tests)")
    p.add_argument("--data", type=Path, default=Path("../shared/data"),
                   help="folder with sphorb_pairs/, stella_vslam_pair/, polyhaven_indoor/ for two-view-real "
                   "(skipped when absent; default %(default)s)")
    p.add_argument("--seeds", type=int, default=None, help="seeds of the synthetic parts (default 5, quick 1)")
    p.add_argument("--matches", type=int, default=None, help="synthetic matches per pair (default 3000, quick 300)")
    p.add_argument("--json", action="store_true", help="print one JSON document (the rows of each part)")
    p.set_defaults(func=_cmd_library)


def _cmd_library(args: argparse.Namespace) -> int:
    from ..bench.library import PARTS, format_tables, run

    parts = [x for x in args.parts.split(",") if x]
    unknown = [x for x in parts if x not in PARTS]
    if unknown or not parts:
        raise InputError(f"--parts {args.parts}: choose from {', '.join(PARTS)}")
    doc = run(parts, args.quick, args.data, args.seeds, args.matches)
    print(json.dumps(doc, default=float) if args.json else format_tables(doc))
    return 0
