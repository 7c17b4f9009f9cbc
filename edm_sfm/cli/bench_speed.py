"""``edm-sfm bench edm-speed``, ``bench render``, ``bench dask`` and ``bench scale``: how fast the EDM matcher, the
data engine's renderer and matching on a Dask cluster run, and how each stage of ``reconstruct`` grows with the
capture."""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import add_size, common_parser, describe, size_option

EDM_CONFIGS = ("paper", "small")  # the names of edm_sfm.matching.edm.model.CONFIGS, here so that --help needs no torch


def register(benches: argparse._SubParsersAction) -> None:
    """Add the speed benchmarks to the ``bench`` group's subparsers."""
    _add_edm_speed(benches)
    _add_render(benches)
    _add_dask(benches)
    _add_scale(benches)


def _add_edm_speed(benches: argparse._SubParsersAction) -> None:
    from ..bench import edm_speed

    p = benches.add_parser("edm-speed", parents=[common_parser()],
                           help="seconds per pair of the EDM matcher (pairs per second with --batch)",
                           description=describe(edm_speed.__doc__))
    p.add_argument("--config", default="small", choices=EDM_CONFIGS,
                   help="network without --weights, randomly initialised (default %(default)s)")
    p.add_argument("--weights", default=None, help="EDM weights to time instead (safetensors)")
    add_size(p, "640x320", "resolution the network runs at")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default %(default)s)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs after one warm-up (default %(default)s)")
    p.add_argument("--device", default="cpu", help="torch device (default %(default)s)")
    p.add_argument("--batch", type=int, default=1, help="pairs per forward pass (match_batch when > 1)")
    p.add_argument("--refine", type=int, default=4, help="photometric refinement radius, 0: off (default 4)")
    p.set_defaults(func=_cmd_edm_speed)


def _cmd_edm_speed(args: argparse.Namespace) -> int:
    from ..bench.edm_speed import seconds_per_pair

    r = seconds_per_pair(args.config, args.weights, size_option(args.size), args.threads, args.repeats, args.device,
                         args.batch, args.refine)
    print(f"EDM {r['config']} ({r['parameters'] / 1e6:.2f} M parameters), network at {r['size'][0]}x{r['size'][1]}, "
          f"refine {r['refine']} px, "
          f"{r['threads']} threads on {r['device']}, batch {r['batch']}: {r['median_s']:.3f} s per pair, "
          f"{r['pairs_per_s']:.2f} pairs/s (median of {args.repeats}; min {r['min_s']:.3f} s)")
    return 0


def _add_render(benches: argparse._SubParsersAction) -> None:
    from ..bench import render

    p = benches.add_parser("render", parents=[common_parser()],
                           help="frames per second of the synthetic data engine's renderer",
                           description=describe(render.__doc__))
    add_size(p, "640x320", "rendered panorama size")
    p.add_argument("--frames", type=int, default=20, help="views rendered (default %(default)s)")
    p.add_argument("--scenes", type=int, default=4, help="generated scenes they are spread over (default %(default)s)")
    p.add_argument("--threads", type=int, default=None, help="render threads (default: the CPU count, at most 8)")
    p.set_defaults(func=_cmd_render)


def _cmd_render(args: argparse.Namespace) -> int:
    from ..bench.render import benchmark

    width, height = size_option(args.size)
    r = benchmark(width, height, args.frames, args.scenes, args.threads)
    print(f"{r['fps']:.2f} frames/s ({r['ms_per_frame']:.0f} ms/frame) at {width}x{height}, {r['frames']} frames, "
          f"{r['threads']} threads, {r['cpu_ms_per_frame']:.0f} CPU-ms/frame (all threads), scene build "
          f"{r['scene_build_s']:.2f} s/scene, load average {r['load_average']:.1f}")
    return 0


def _add_dask(benches: argparse._SubParsersAction) -> None:
    from ..bench import dask_speed
    from ..matching import MATCHERS

    p = benches.add_parser("dask", parents=[common_parser()],
                           help="pairs per second of reconstruct's matching serially and on local Dask clusters",
                           description=describe(dask_speed.__doc__))
    p.add_argument("--images", type=Path, default=None, metavar="DIR",
                   help="panoramas to match, every pair (default: the bundled sample's first --panoramas views, "
                   "rendered at --width)")
    p.add_argument("--panoramas", type=int, default=8, metavar="N",
                   help="views of the sample without --images (default %(default)s: 28 pairs)")
    p.add_argument("--width", type=int, default=512, metavar="PX",
                   help="width of the sample's views without --images (default %(default)s)")
    p.add_argument("--matcher", nargs="+", choices=MATCHERS, default=["sift", "edm"],
                   help="matchers to time (default: sift edm)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2], metavar="N",
                   help="local clusters of N single-threaded workers to time (default: 1 2)")
    p.add_argument("--device", default="cpu", help="torch device of edm / aliked / disk (default %(default)s)")
    p.set_defaults(func=_cmd_dask)


def _cmd_dask(args: argparse.Namespace) -> int:
    import tempfile

    from ..bench.dask_speed import benchmark, format_table, sample_panoramas
    from ..errors import InputError
    from ..sfm.distributed import require_dask

    require_dask()
    if any(n < 1 for n in args.workers):
        raise InputError("--workers: each cluster needs at least 1 worker")
    if args.images is None and (args.panoramas < 2 or args.width < 64 or args.width % 2):
        raise InputError("--panoramas must be at least 2 and --width an even number of at least 64 pixels")
    with tempfile.TemporaryDirectory(prefix="edm-sfm-bench-dask-sample-") as scratch:
        images = args.images or sample_panoramas(Path(scratch), args.panoramas, args.width)
        print(format_table(benchmark(images, args.matcher, args.workers, args.device)))
    return 0


def _add_scale(benches: argparse._SubParsersAction) -> None:
    from ..bench import scale
    from ..matching import MATCHERS

    p = benches.add_parser("scale", parents=[common_parser()],
                           help="time and peak memory of each stage of reconstruct for growing captures",
                           description=describe(scale.__doc__))
    p.add_argument("scene", type=Path,
                   help="a walk-through with its true poses and at least max(--sizes) panoramas, e.g. WALK/scene_0000 "
                   "of `edm-sfm data synth WALK --scenes 1 --views-per-scene 200 --size 512x256 --finish empty-home`")
    p.add_argument("--sizes", type=int, nargs="+", default=[25, 50, 100, 200], metavar="N",
                   help="panoramas of each run: the scene's first N (default: 25 50 100 200)")
    p.add_argument("--work", type=Path, required=True, metavar="DIR",
                   help="where each run's output folder is written (emptied first: every run starts afresh)")
    p.add_argument("--matcher", choices=MATCHERS, default="aliked+sift", help="matcher (default %(default)s)")
    p.add_argument("--top-k", type=int, default=10, metavar="K", help="--pairs retrieval's K (default %(default)s)")
    p.add_argument("--max-size", type=int, default=0, metavar="PX",
                   help="matching width, 0: the panoramas' own (default %(default)s)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch and OpenCV threads of each run, 0: the libraries' default (default %(default)s)")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the result as JSON")
    p.set_defaults(func=_cmd_scale)


def _cmd_scale(args: argparse.Namespace) -> int:
    from ..bench.scale import benchmark, format_table
    from ..errors import InputError
    from ..fileio import write_json

    if args.top_k < 1 or args.max_size < 0 or args.threads < 0:
        raise InputError("--top-k must be at least 1, --max-size and --threads at least 0")
    result = benchmark(args.scene, args.sizes, args.work, args.matcher, args.top_k, args.max_size or None,
                       args.threads, progress=not args.quiet)
    if args.json is not None:
        write_json(args.json, result)
    print(format_table(result))
    return 0
