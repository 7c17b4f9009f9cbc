"""``edm-sfm bench edm-speed`` and ``bench render``: how fast the EDM matcher and the data engine's renderer run."""

from __future__ import annotations

import argparse

from .common import add_size, common_parser, describe, size_option

EDM_CONFIGS = ("paper", "small")  # the names of edm_sfm.matching.edm.model.CONFIGS, here so that --help needs no torch


def register(benches: argparse._SubParsersAction) -> None:
    """Add the speed benchmarks to the ``bench`` group's subparsers."""
    _add_edm_speed(benches)
    _add_render(benches)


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
