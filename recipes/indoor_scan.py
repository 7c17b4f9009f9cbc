"""Reconstruct a folder of 360° panoramas of an indoor space and summarise the result.

    python recipes/indoor_scan.py IMAGES OUT [--mapper colmap-global] [--mask-nadir 30]

The same as ``edm-sfm reconstruct`` through the Python API, then a look at the model with pycolmap:
registered panoramas, camera path length, mean track length.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pycolmap

import edm_sfm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("images", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--mapper", default="gtsam")
    parser.add_argument("--mask-nadir", type=float, default=None)
    args = parser.parse_args()

    report = edm_sfm.reconstruct(args.images, args.out,
                                 edm_sfm.ReconstructOptions(mapper=args.mapper, mask_nadir=args.mask_nadir))
    print(f"registered {report['registered']} of {report['images']} panoramas; seconds per stage {report['timings_s']}")
    if not report["registered"]:
        return
    model = pycolmap.Reconstruction(str(args.out / "sparse" / "0"))
    images = sorted(model.images.values(), key=lambda image: image.name)
    centres = np.array([image.projection_center() for image in images if image.has_pose])
    path = np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()
    tracks = [point.track.length() for point in model.points3D.values()]
    print(f"camera path {path:.2f} (model units), {len(tracks)} points, mean track length {np.mean(tracks):.2f}")


if __name__ == "__main__":
    main()
