"""Arguments that several commands share: -v / -q, EDM weights, the learned detectors, the dense stage."""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError

if TYPE_CHECKING:
    from ..dense.pipeline import DenseOptions


def describe(doc: str | None, paragraph: int = 0) -> str:
    """A module docstring's paragraph as plain help text: one line, ``code`` as `code`, Sphinx roles
    (:func:`~a.b.name`) as the bare name, and no leading "``edm-sfm ...``:" (the command's own name)."""
    text = " ".join((doc or "").split("\n\n")[paragraph].split())
    text = re.sub(r":\w+:`~?([\w.]+)`", lambda m: m.group(1).rsplit(".", 1)[-1] if "~" in m.group(0) else m.group(1),
                  text)
    text = re.sub(r"^``edm-sfm [^`]*``:\s*", "", text)
    text = text.replace("``", "`")
    return text[:1].upper() + text[1:]


def add_size(p: argparse.ArgumentParser, default: str, help: str) -> None:
    """``--size WxH``, as every command writes sizes."""
    p.add_argument("--size", default=default, metavar="WxH", help=f"{help} (default {default})")


def size_option(text: str, multiple: int = 1) -> tuple[int, int]:
    """The (width, height) of an :func:`add_size` option."""
    from ..images import parse_size

    return parse_size(text, multiple)


def common_parser() -> argparse.ArgumentParser:
    """Flags every command takes."""
    common = argparse.ArgumentParser(add_help=False)
    verbosity = common.add_mutually_exclusive_group()
    verbosity.add_argument("-v", "--verbose", action="store_true", help="log every step")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="no progress bars, only errors")
    return common


def add_weights(p: argparse.ArgumentParser, refine: bool = True) -> None:
    """``--weights`` and, with ``refine``, EDM's ``--refine``."""
    p.add_argument("--weights", type=Path, default=None, metavar="FILE",
                   help="EDM weights: a safetensors file from `edm-sfm train`, or the authors' TorchScript "
                   "model.pt (default: the shipped weights)")
    if not refine:  # `dense` refines along epipolar arcs instead (--epipolar-radius)
        return
    p.add_argument("--refine", type=int, default=4, metavar="PX",
                   help="EDM: move each sparse match up to PX pixels (at 640 wide) to its best photometric "
                   "correlation and keep the ones that found a sure peak; 0: the network's matches as they are "
                   "(default %(default)s)")


def add_aliked(p: argparse.ArgumentParser) -> None:
    """The settings of the learned detectors (ALIKED, DISK) and the torch device."""
    p.add_argument("--projection", choices=("erp", "twin", "cube"), default="erp",
                   help="aliked / disk: detect on the ERP itself (padded across the seam), on it and on a copy turned "
                   "90 degrees for the polar caps (twin), or on six perspective views of 100 degrees (cube) "
                   "(default %(default)s: the best on the empty-home benchmark)")
    p.add_argument("--max-keypoints", type=int, default=4096, metavar="N",
                   help="aliked / disk: keypoints per panorama (default %(default)s)")
    p.add_argument("--detect-scale", default="1", metavar="S",
                   help="aliked / disk: detect on the panorama resized by S (keypoints are reported at its own "
                   "size); auto: up to 2x for panoramas narrower than 2048, so that detection is at most 2048 wide, "
                   "as SIFT detects on a 2x copy: better two-view poses, but more wrong pairs verified on whole "
                   "tours, 4-6x the time and the memory of a 2048-wide run (default %(default)s: as it is)")
    p.add_argument("--device", default="auto", help="edm / aliked / disk: torch device, e.g. cpu or cuda (default: "
                   "cuda when there is one)")


def matcher_options(args: argparse.Namespace, matcher: str = "edm") -> dict:
    """The options of ``load_matcher(matcher, ...)`` given on the command line."""
    if "+" in matcher:  # a union (aliked+sift): the options of its parts
        return {k: v for part in matcher.split("+") for k, v in matcher_options(args, part).items()}
    if matcher in ("aliked", "disk"):
        if args.max_keypoints < 1:
            raise InputError(f"--max-keypoints {args.max_keypoints}: must be at least 1")
        return {"projection": args.projection, "max_keypoints": args.max_keypoints, "device": args.device,
                "detect_scale": _detect_scale(args.detect_scale)}
    if matcher != "edm":
        return {}
    options = {"refine": args.refine} if getattr(args, "refine", None) is not None else {}
    if getattr(args, "device", None) is not None:
        options["device"] = args.device
    return {**options, "weights": args.weights} if args.weights is not None else options


def add_dense_arguments(parser: argparse.ArgumentParser) -> None:
    """The dense-stage options shared by ``edm-sfm dense`` and ``edm-sfm bench dense``."""
    from ..dense.pipeline import DenseOptions

    d = DenseOptions()
    parser.add_argument("--partners", type=int, default=d.partners, help="pairs per panorama (default %(default)s)")
    parser.add_argument("--width", type=int, default=d.width, help="depth-map width (default %(default)s)")
    parser.add_argument("--epipolar-radius", type=int, default=d.epipolar_radius, metavar="PX",
                        help="slide each match up to PX pixels along its epipolar arc to the best photometric "
                        "correlation before triangulating; 0: triangulate the matcher's warp as it is "
                        "(default %(default)s)")


def dense_options(args: argparse.Namespace) -> DenseOptions:
    """:class:`~edm_sfm.dense.pipeline.DenseOptions` from the arguments of :func:`add_dense_arguments`."""
    from ..dense.pipeline import DenseOptions

    if args.partners < 1:
        raise InputError(f"--partners {args.partners}: must be at least 1")
    if args.width < 64 or args.width % 2:
        raise InputError(f"--width {args.width}: the depth maps need an even width of at least 64 pixels")
    if args.epipolar_radius < 0:
        raise InputError("--epipolar-radius must be 0 or more")
    return DenseOptions(partners=args.partners, width=args.width, epipolar_radius=args.epipolar_radius)


def _detect_scale(text: str) -> float | str:
    """``--detect-scale``: "auto" or a number in the matcher's range (checked here, before any work starts)."""
    from ..matching.lightglue.matcher import DETECT_SCALES

    if text == "auto":
        return text
    try:
        scale = float(text)
    except ValueError:
        raise InputError(f"--detect-scale {text}: must be auto or a number") from None
    if not DETECT_SCALES[0] <= scale <= DETECT_SCALES[1]:
        raise InputError(f"--detect-scale {text}: must be between {DETECT_SCALES[0]:g} and {DETECT_SCALES[1]:g}")
    return scale
