"""Measure camera-fixed mask detection (edm_sfm.masking) on captures with and without a composited tripod.

    PYTHONPATH=. python recipes/camera_fixed_masks.py CAPTURE_DIR [...] [--tripod [--detail]] [--save DIR]

Each CAPTURE_DIR is a folder of panoramas (or a data-engine scene folder with images/). With ``--tripod``
a camera-fixed tripod (edm_sfm.data.camera_fixed) is composited onto every panorama, its brightness
following a random exposure gain (x0.7-1.4) per panorama (``--detail``: with a fixed texture, so SIFT matches it).
Prints, per capture, the false mask fraction
(masked area outside the tripod / area outside it) and the missed fraction (tripod area not masked), in
pixels and in solid angle, and the detection time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from edm_sfm.data.camera_fixed import composite_tripod, tripod_alpha
from edm_sfm.images import read_rgb, scan_folder
from edm_sfm.masking import detect_camera_fixed, sphere_fraction
from edm_sfm.sphere import row_solid_angles


def measure(folder: Path, tripod: bool, seed: int, save: Path | None, detail: bool = False) -> dict:
    folder = folder / "images" if (folder / "images").is_dir() else folder
    infos = scan_folder(folder)
    rgbs = [read_rgb(info.path) for info in infos]
    height, width = rgbs[0].shape[:2]
    truth = np.zeros((height, width), bool)
    if tripod:
        alpha = tripod_alpha(width, height)
        truth = alpha > 0.5
        rng = np.random.default_rng(seed)
        rgbs = [composite_tripod(rgb, alpha, gain=float(np.exp(rng.uniform(np.log(0.7), np.log(1.4)))),
                                 detail=detail, rng=rng)
                for rgb in rgbs]
    start = time.perf_counter()
    result = detect_camera_fixed(rgbs)
    seconds = time.perf_counter() - start
    keep = result.keep(width, height)
    masked = np.zeros((height, width), bool) if keep is None else ~keep
    weight = row_solid_angles(height)[:, None] * np.ones((1, width))
    out = {
        "capture": str(folder), "images": len(rgbs), "tripod": tripod, "reason": result.reason,
        "false_px": float(masked[~truth].mean()),
        "false_sphere": float((weight * (masked & ~truth)).sum() / (weight * ~truth).sum()),
        "missed_px": float((~masked[truth]).mean()) if truth.any() else None,
        "missed_sphere": float((weight * (~masked & truth)).sum() / (weight * truth).sum()) if truth.any() else None,
        "tripod_sphere": sphere_fraction(truth), **result.report(), "seconds": round(seconds, 3),
    }
    if save is not None:
        save.mkdir(parents=True, exist_ok=True)
        name = "_".join(folder.parts[-3:]) + ("_tripod.png" if tripod else "_none.png")
        view = cv2.cvtColor(rgbs[0], cv2.COLOR_RGB2BGR)
        view[masked] = (0.5 * view[masked] + [0, 0, 127]).astype(np.uint8)
        cv2.imwrite(str(save / name), view)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("captures", type=Path, nargs="+")
    parser.add_argument("--tripod", action="store_true")
    parser.add_argument("--detail", action="store_true", help="the tripod with a fixed texture")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--save", type=Path, default=None, help="write the first panorama with its mask in red")
    args = parser.parse_args()
    for folder in args.captures:
        row = measure(folder, args.tripod, args.seed, args.save, args.detail)
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}))


if __name__ == "__main__":
    main()
