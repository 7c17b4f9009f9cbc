"""``edm-sfm data``: make synthetic 360° training sets, list pairs by overlap, draw a pair's ground truth.

``register(subparsers)`` adds the ``data`` command group to the main parser; handlers raise
:class:`~edm_sfm.errors.InputError` for bad input.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from .common import add_size, common_parser, size_option

HISTOGRAM_BINS = np.linspace(0.0, 1.0, 11)


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``data`` with ``synth``, ``pairs`` and ``show`` to an argparse sub-parser collection."""
    data = subparsers.add_parser("data", help="synthetic training data, pair lists, ground-truth pictures",
                                 description="Make and inspect ERP datasets (one folder per scene: images/, "
                                 "depth/, sparse/, pairs.txt, scene.ply).")
    sub = data.add_subparsers(dest="data_command", required=True)

    p = sub.add_parser("synth", parents=[common_parser()], help="render a synthetic indoor dataset (resumable)",
                       description="Render procedural indoor scenes (rooms, L-shapes, corridors, suites of rooms "
                       "joined by doorways) along walk-through trajectories. Scenes already complete in OUT are "
                       "skipped.")
    p.add_argument("out", type=Path, help="output dataset folder")
    p.add_argument("--scenes", type=int, default=200, help="number of scenes (default %(default)s)")
    p.add_argument("--views-per-scene", type=int, default=5, help="panoramas per scene (default %(default)s)")
    add_size(p, "640x320", "size of the panoramas")
    p.add_argument("--seed", type=int, default=0, help="base seed (default %(default)s)")
    p.add_argument("--split", choices=("train", "test"), default="train",
                   help="texture split: disjoint photos and procedural seed streams (default %(default)s)")
    p.add_argument("--no-augment", action="store_true",
                   help="no exposure / white balance / noise / JPEG (empty-home: nor vignetting, seam and blur)")
    p.add_argument("--no-tripod", action="store_true",
                   help="no tripod at the nadir (empty-home: the capture's fixed tripod; other finishes: the "
                   "random tripod disc of some views)")
    p.add_argument("--finish", choices=("mixed", "textureless", "empty-home"), default="mixed",
                   help="room finishes: mixed (half the walls textured), textureless (plain paint walls and "
                   "ceilings, carpet or paint floors: the hard case for SIFT) or empty-home (an unfurnished "
                   "home of 3-5 rooms as a tripod-mounted Theta captures it: white walls with baseboards, doors, "
                   "blown-out windows, sun patches, real CC0 floor photos, a tripod at the nadir, exposure, "
                   "vignetting, seam, noise, JPEG) (default %(default)s)")
    p.add_argument("--threads", type=int, default=None, help="render threads (default: CPU count)")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("pairs", parents=[common_parser()],
                       help="list the pairs of a dataset with overlap >= a threshold",
                       description="Read every scene's pairs.txt (or compute it from depth and poses where missing) "
                       "and print the pairs with overlap >= --min-overlap and a histogram of all overlaps.")
    p.add_argument("dataset", type=Path, help="dataset folder (scene folders) or one scene folder")
    p.add_argument("--min-overlap", type=float, default=0.3, help="threshold (default %(default)s)")
    p.add_argument("--out", type=Path, default=None, help="write the pairs here ('scene/a scene/b overlap')")
    p.set_defaults(func=_cmd_pairs)

    p = sub.add_parser("show", parents=[common_parser()], help="draw A, B and B warped into A times the GT certainty",
                       description="NAME_A / NAME_B are image names; with a dataset of several scenes write "
                       "them as SCENE/NAME.")
    p.add_argument("dataset", type=Path)
    p.add_argument("name_a")
    p.add_argument("name_b")
    p.add_argument("--out", type=Path, required=True, help="picture to write (PNG or JPEG)")
    p.set_defaults(func=_cmd_show)

    p = sub.add_parser("replica", parents=[common_parser()], help="semi-real test scenes from Replica 360 views",
                       description="For every NAME-rgb.png / NAME-depth.dpt in SRC (one ERP view with metric depth), "
                       "write a scene folder OUT/NAME with that view and three re-renderings from shifted and turned "
                       "cameras (the depth-lifted panorama splatted with a z-buffer), with exact poses, depth and "
                       "pairs.txt: a two-view test set of real indoor appearance. Research-only data: evaluate on "
                       "it, never train shipped weights on it.")
    p.add_argument("src", type=Path, help="folder of NAME-rgb.png and NAME-depth.dpt files")
    p.add_argument("out", type=Path, help="output dataset folder")
    p.set_defaults(func=_cmd_replica)

    p = sub.add_parser("rotations", parents=[common_parser()],
                       help="rotation pairs of real panoramas (exact ground truth)",
                       description="For every panorama in SRC, write a scene folder OUT/NAME with it and turned copies "
                       "(any yaw, pitch and roll up to --max-tilt), each with its own exposure, white balance, noise "
                       "and JPEG, poses.json and pairs.txt: matching under real appearance with exact ground truth "
                       "(no parallax: bench two-view scores these pairs by their rotation error).")
    p.add_argument("src", type=Path, help="folder of ERP panoramas")
    p.add_argument("out", type=Path, help="output dataset folder")
    p.add_argument("--copies", type=int, default=3, help="turned copies per panorama (default %(default)s)")
    p.add_argument("--max-tilt", type=float, default=30.0, metavar="DEG",
                   help="pitch and roll limit (default %(default)s)")
    p.add_argument("--max-size", type=int, default=1024, metavar="PX", help="width of the scenes (default %(default)s)")
    p.add_argument("--capture", action="store_true",
                   help="see every view through one 360° camera: a tripod fixed at the nadir, vignetting, the lens "
                   "seam, blur (the data engine's empty-home camera) besides exposure, noise and JPEG")
    p.add_argument("--seed", type=int, default=0, help="other turns and camera effects (default %(default)s)")
    p.set_defaults(func=_cmd_rotations)
    return data


def _cmd_rotations(args: argparse.Namespace) -> int:
    from ..data.rotations import convert_rotations

    if args.copies < 1:
        raise InputError(f"--copies {args.copies}: must be at least 1")
    scenes = convert_rotations(args.src, args.out, args.copies, args.max_tilt, args.max_size, args.capture, args.seed)
    _say(args, f"{args.out}: {len(scenes)} scenes of {args.copies + 1} views")
    return 0


def _cmd_replica(args: argparse.Namespace) -> int:
    from ..data.readers import REPLICA_SHIFTS, REPLICA_YAWS, read_replica, replica_pairs, write_scene

    if not args.src.is_dir():
        raise InputError(f"{args.src}: not a folder")
    for view in read_replica(args.src):
        scene = write_scene(args.out / Path(view.name).stem, replica_pairs(view, REPLICA_SHIFTS, REPLICA_YAWS))
        print(f"{scene}: {len(list((scene / 'images').iterdir()))} views")
    return 0


def _say(args: argparse.Namespace, text: str) -> None:
    if not getattr(args, "quiet", False):
        print(text)


def histogram(overlaps: list[float]) -> list[int]:
    """Pairs per 0.1 bin of overlap, [0, 0.1), ..., [0.9, 1.0]."""
    counts, _ = np.histogram(np.clip(overlaps, 0.0, 1.0), bins=HISTOGRAM_BINS)
    return counts.tolist()


def _format_histogram(overlaps: list[float]) -> str:
    counts = histogram(overlaps)
    return "\n".join(f"  {lo:.1f}-{lo + 0.1:.1f}: {c}" for lo, c in zip(HISTOGRAM_BINS[:-1], counts))


def _cmd_synth(args: argparse.Namespace) -> int:
    from ..data.generate import SynthConfig, synthesize

    width, height = size_option(args.size)
    if args.scenes < 1 or args.views_per_scene < 2:
        raise InputError("--scenes must be >= 1 and --views-per-scene >= 2")
    config = SynthConfig(views=args.views_per_scene, width=width, height=height, seed=args.seed, split=args.split,
                         photometric=not args.no_augment, finish=args.finish, tripod=not args.no_tripod)
    started, made, skipped = time.perf_counter(), 0, 0
    for _, meta in synthesize(args.out, args.scenes, config, progress=not getattr(args, "quiet", False),
                              threads=args.threads):
        made, skipped = made + (meta is not None), skipped + (meta is None)
    _say(args, f"{made} scenes rendered, {skipped} already complete, "
               f"{time.perf_counter() - started:.1f} s -> {args.out}")
    return 0


def _scene_pairs(scene: Path) -> list[tuple[str, str, float]]:
    from ..data.generate import pair_overlaps, read_pairs, write_pairs
    from ..data.pose_files import load_poses

    if (scene / "pairs.txt").exists():
        return read_pairs(scene / "pairs.txt")
    poses = load_poses(scene)
    depths = {name: np.load(scene / "depth" / (Path(name).stem + ".npy")) for name in poses}
    pairs = pair_overlaps(depths, poses)
    write_pairs(scene / "pairs.txt", pairs)
    return pairs


def _scenes(dataset: Path) -> list[Path]:
    if not dataset.is_dir():
        raise InputError(f"dataset folder {dataset} does not exist")
    if (dataset / "sparse").is_dir():
        return [dataset]
    scenes = sorted(p for p in dataset.iterdir()
                    if p.is_dir() and (p / "sparse").is_dir() and not p.name.startswith("."))
    if not scenes:
        raise InputError(f"{dataset} holds no scene folders (with sparse/, depth/, images/)")
    return scenes


def _cmd_pairs(args: argparse.Namespace) -> int:
    scenes = _scenes(args.dataset)
    single = scenes == [args.dataset]
    everything, chosen = [], []
    for scene in scenes:
        for a, b, o in _scene_pairs(scene):
            everything.append(o)
            if o >= args.min_overlap:
                chosen.append((a, b, o) if single else (f"{scene.name}/{a}", f"{scene.name}/{b}", o))
    lines = [f"{a} {b} {o:.4f}" for a, b, o in chosen]
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("".join(line + "\n" for line in lines))
    elif not getattr(args, "quiet", False):
        print("\n".join(lines))
    _say(args, f"{len(chosen)} of {len(everything)} pairs in {len(scenes)} scenes have overlap >= {args.min_overlap}\n"
               f"overlap histogram (pairs per bin):\n{_format_histogram(everything)}")
    return 0


def _resolve(dataset: Path, name: str) -> tuple[Path, str]:
    scenes = _scenes(dataset)
    if "/" in name:
        scene, image = name.split("/", 1)
        folder = dataset / scene
    elif len(scenes) == 1:
        folder, image = scenes[0], name
    else:
        raise InputError(f"{dataset} holds several scenes: write the image as SCENE/NAME, not {name!r}")
    if not (folder / "images" / image).exists():
        raise InputError(f"no image {folder / 'images' / image}")
    return folder, image


def _cmd_show(args: argparse.Namespace) -> int:
    import cv2

    from ..data import correspondence as corr
    from ..data.pose_files import load_poses

    (scene_a, a), (scene_b, b) = _resolve(args.dataset, args.name_a), _resolve(args.dataset, args.name_b)
    if scene_a != scene_b:
        raise InputError("A and B must come from the same scene")
    poses = load_poses(scene_a)
    images = [cv2.imread(str(scene_a / "images" / n)) for n in (a, b)]
    depths = [np.load(scene_a / "depth" / (Path(n).stem + ".npy")) for n in (a, b)]
    if images[0].shape[:2] != depths[0].shape:
        depths = [cv2.resize(d, images[0].shape[1::-1], interpolation=cv2.INTER_NEAREST) for d in depths]
    flow, certain = corr.gt_warp(depths[0], depths[1], poses[a], poses[b])
    warped = corr.warp_image(images[1], flow) * certain[..., None]
    picture = np.concatenate([images[0], images[1], warped.astype(np.uint8)], axis=0)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(args.out), picture):
        raise InputError(f"cannot write {args.out} (use .png or .jpg)")
    _say(args, f"overlap {corr.overlap(depths[0], depths[1], poses[a], poses[b]):.3f}, "
               f"{certain.mean():.1%} of A certain -> {args.out}")
    return 0
