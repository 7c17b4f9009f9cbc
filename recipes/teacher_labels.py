"""Label panorama pairs that have no ground truth with a real-image teacher's verified matches.

    python recipes/teacher_labels.py IMAGES OUT.npz [--pairs sequential --window 3] [--min-inliers 50]

ALIKED + LightGlue (``--matcher aliked``: networks trained on real photographs) matches every selected pair,
camera-fixed content (a tripod) masked as ``reconstruct`` masks it; the pair verifier
(:func:`edm_sfm.geometry.verify.verify_matches`: the chance test and the spread over the sphere) keeps the
inliers of verified relative poses with a baseline; pairs with at least ``--min-inliers`` are written to one
``.npz``: for pair k, ``pair_k_names`` (the two file names), ``pair_k_points`` (M, 4:
u_a, v_a, u_b, v_b full-resolution ERP pixels), ``pair_k_rotation`` / ``pair_k_translation`` (cam_b_from_cam_a,
unit translation) and ``pair_k_scores``. Such sparse, verified correspondences are what a matcher like EDM can
be fine-tuned on where a capture has no depth or poses (real-appearance supervision).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from edm_sfm.fileio import atomic_path
from edm_sfm.geometry.verify import verify_matches
from edm_sfm.images import scan_folder
from edm_sfm.matching import load_matcher, select_pairs
from edm_sfm.sfm.pipeline import FeatureStore, ReconstructOptions, _ImageCache, _masks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("images", type=Path)
    parser.add_argument("out", type=Path, help="the .npz to write")
    parser.add_argument("--pairs", choices=("exhaustive", "sequential"), default="exhaustive")
    parser.add_argument("--window", type=int, default=3)
    parser.add_argument("--max-size", type=int, default=1024, help="matching width (default %(default)s)")
    parser.add_argument("--min-inliers", type=int, default=50)
    parser.add_argument("--max-error", type=float, default=0.5, metavar="DEG", help="inlier threshold (default 0.5°)")
    args = parser.parse_args()

    infos = scan_folder(args.images)
    matcher = load_matcher("aliked")
    masks = _masks(infos, ReconstructOptions(matcher="aliked", max_size=args.max_size))
    store = FeatureStore(matcher, args.out.parent / f".{args.out.stem}-features", _ImageCache(args.max_size), masks)
    for info in tqdm(infos, desc="features"):
        store.get(info)
    labels: dict[str, np.ndarray] = {}
    kept = 0
    for i, j in tqdm(select_pairs(len(infos), args.pairs, args.window), desc="pairs"):
        a, b = infos[i], infos[j]
        matches = store.match(a, b)
        pose, verdict = verify_matches(matches.bearings_a, matches.bearings_b, matches.scores, args.max_error)
        if verdict.status != "ok" or pose.num_inliers < args.min_inliers:
            continue
        inliers = matches.select(pose.inliers)
        labels[f"pair_{kept}_names"] = np.array([a.name, b.name])
        labels[f"pair_{kept}_points"] = np.c_[inliers.points_a, inliers.points_b].astype(np.float32)
        labels[f"pair_{kept}_rotation"], labels[f"pair_{kept}_translation"] = pose.rotation, pose.translation
        labels[f"pair_{kept}_scores"] = inliers.scores.astype(np.float32)
        kept += 1
    with atomic_path(args.out) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **labels)
    print(f"{kept} verified pairs of {len(infos)} panoramas -> {args.out}")


if __name__ == "__main__":
    main()
