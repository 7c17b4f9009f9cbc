"""Independent check of a synthetic dataset's ground truth, with pycolmap's camera instead of edm_sfm's.

    python recipes/check_ground_truth.py DATASET [--scenes 30]

For consecutive views k, k+1 of each scene: lift view k's pixels with their depth, move them into view
k+1 with the poses of the scene's COLMAP model, project with pycolmap's EQUIRECTANGULAR camera, keep the
pixels that view k+1 sees at the same distance (1 %) away from depth edges, and compare colours after a
per-channel gain (exposure and white balance differ per view by design). A control does the same with
view k+1 shifted by 3 px: the true alignment must score clearly better.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap


def colour_difference(scene: Path, image_a: pycolmap.Image, image_b: pycolmap.Image, camera: pycolmap.Camera,
                      shift_px: float = 0.0) -> float:
    """Median over compared pixels of the largest per-channel |A - gain * B(warped)| (0-255)."""
    rgb_a = cv2.imread(str(scene / "images" / image_a.name)).astype(np.float32)
    rgb_b = cv2.imread(str(scene / "images" / image_b.name)).astype(np.float32)
    depth_a = np.load(scene / "depth" / f"{Path(image_a.name).stem}.npy")
    depth_b = np.load(scene / "depth" / f"{Path(image_b.name).stem}.npy")
    height, width = depth_a.shape
    uv = np.stack(np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5), -1).reshape(-1, 2)
    rays = np.asarray(camera.cam_ray_from_img(uv))
    points_a = rays / np.linalg.norm(rays, axis=1, keepdims=True) * depth_a.reshape(-1, 1)
    b_from_a = image_b.cam_from_world() * image_a.cam_from_world().inverse()
    points_b = points_a @ b_from_a.rotation.matrix().T + np.asarray(b_from_a.translation)
    pixels_b = np.asarray(camera.img_from_cam(points_b))
    cols = np.floor(pixels_b[:, 0]).astype(int) % width
    rows = np.clip(np.floor(pixels_b[:, 1]).astype(int), 0, height - 1)
    seen = depth_b[rows, cols]
    visible = (depth_a.reshape(-1) > 0) & (np.abs(seen - np.linalg.norm(points_b, axis=1)) < 0.01 * seen)
    edges = cv2.dilate((np.abs(cv2.Laplacian(depth_a, cv2.CV_32F)) > 0.05).astype(np.uint8), np.ones((5, 5)))
    keep = visible & (edges.reshape(-1) == 0)
    map_x = (pixels_b[:, 0] - 0.5 + shift_px).reshape(height, width).astype(np.float32)
    map_y = (pixels_b[:, 1] - 0.5).reshape(height, width).astype(np.float32)
    warped = cv2.remap(rgb_b, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1, 3)[keep]
    target = rgb_a.reshape(-1, 3)[keep]
    gain = (target * warped).sum(0) / np.maximum((warped * warped).sum(0), 1e-6)
    return float(np.median(np.abs(target - warped * gain).max(axis=1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--scenes", type=int, default=30)
    args = parser.parse_args()
    scenes = sorted(p for p in args.dataset.iterdir() if (p / "sparse").is_dir())[: args.scenes]
    true, control = [], []
    for scene in scenes:
        model = pycolmap.Reconstruction(str(scene / "sparse"))
        camera = next(iter(model.cameras.values()))
        images = sorted(model.images.values(), key=lambda image: image.name)
        for image_a, image_b in zip(images[:-1], images[1:]):
            true.append(colour_difference(scene, image_a, image_b, camera))
            control.append(colour_difference(scene, image_a, image_b, camera, shift_px=3.0))
    print(json.dumps({"pairs": len(true), "median": float(np.median(true)), "p90": float(np.percentile(true, 90)),
                      "control_shift_3px_median": float(np.median(control))}))


if __name__ == "__main__":
    main()
