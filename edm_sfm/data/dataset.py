"""A torch Dataset of ERP pairs with dense ground truth computed on the fly (for training EDM).

Reads dataset folders written by :mod:`edm_sfm.data.generate` (or the readers of :mod:`edm_sfm.data.readers`):
``images/``, ``depth/<stem>.npy``, ``sparse/`` and ``pairs.txt`` per scene.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import torch

from edm_sfm import sphere
from edm_sfm.data import correspondence as corr
from edm_sfm.data.generate import read_pairs, scene_dirs
from edm_sfm.data.pose_files import load_poses
from edm_sfm.errors import InputError
from edm_sfm.geometry.poses import relative_motion


def _load_image(path: Path, size: tuple[int, int]) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(f"cannot read image {path}")
    image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if (image.shape[1], image.shape[0]) != size:
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    return image


def _load_depth(path: Path, size: tuple[int, int]) -> np.ndarray:
    depth = np.load(path).astype(np.float32)
    if (depth.shape[1], depth.shape[0]) != size:
        depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
    return depth


def roll_view(image: np.ndarray, depth: np.ndarray, pose: tuple[np.ndarray, np.ndarray],
              shift: int) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Roll an ERP image and its depth by ``shift`` columns (:func:`sphere.roll_azimuth`) and update its
    cam_from_world pose (R, t) exactly: both are rotated by the roll."""
    image, Q = sphere.roll_azimuth(image, shift)
    depth, _ = sphere.roll_azimuth(depth, shift)
    R, t = pose
    return image, depth, (Q @ R, Q @ t)


class PairDataset(torch.utils.data.Dataset):
    """ERP pairs with overlap >= ``min_overlap`` from every scene's ``pairs.txt`` under ``root``.

    ``size = (W, H)``: images and depth are resized to it (area / nearest) if stored otherwise, and the ground
    truth is computed at that resolution. With ``roll_augment`` each item rolls A and B by independent random
    whole columns (the paper's azimuth augmentation), updating depth, pose and correspondences exactly; the
    shifts are a function of ``(seed, index, epoch)`` (see :meth:`set_epoch`).

    Items: ``image_a``/``image_b`` float32 (3, H, W) in [0, 1]; ``flow_a`` float32 (H, W, 2) network-grid
    match in B of every pixel centre of A, ``certainty_a`` float32 (H, W) 0/1; ``flow_b``/``certainty_b`` the
    same B -> A; ``depth_a``/``depth_b`` float32 (H, W) metres along the ray; ``rotation`` (3, 3) and
    ``translation`` (3,) float32: cam_b_from_cam_a (X_b = R X_a + t) after augmentation; ``name_a``/``name_b``
    ``"<scene>/<image>"``; ``shift_a``/``shift_b`` the column shifts (int64).
    """

    def __init__(self, root: str | os.PathLike, size: tuple[int, int] = (640, 320), roll_augment: bool = True,
                 seed: int = 0, min_overlap: float = 0.3) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(f"dataset folder {self.root} does not exist")
        self.size = (int(size[0]), int(size[1]))
        self.roll_augment = roll_augment
        self.seed = int(seed)
        self.epoch = 0
        self.pairs: list[tuple[Path, str, str, float]] = []
        self._poses: dict[Path, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
        for scene in scene_dirs(self.root):
            chosen = [(scene, a, b, o) for a, b, o in read_pairs(scene / "pairs.txt") if o >= min_overlap]
            if chosen:
                self._poses[scene] = load_poses(scene)
                self.pairs += chosen
        if not self.pairs:
            raise InputError(f"no pairs with overlap >= {min_overlap} under {self.root}")

    def set_epoch(self, epoch: int) -> None:
        """Draw other roll shifts for the next epoch."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.pairs)

    def _view(self, scene: Path, name: str) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        image = _load_image(scene / "images" / name, self.size)
        depth = _load_depth(scene / "depth" / (Path(name).stem + ".npy"), self.size)
        return image, depth, self._poses[scene][name]

    def __getitem__(self, index: int) -> dict:
        scene, name_a, name_b, _ = self.pairs[index]
        image_a, depth_a, pose_a = self._view(scene, name_a)
        image_b, depth_b, pose_b = self._view(scene, name_b)
        width = self.size[0]
        shifts = (0, 0)
        if self.roll_augment:
            rng = np.random.default_rng([self.seed, index, self.epoch])
            shifts = tuple(int(s) for s in rng.integers(0, width, 2))
            image_a, depth_a, pose_a = roll_view(image_a, depth_a, pose_a, shifts[0])
            image_b, depth_b, pose_b = roll_view(image_b, depth_b, pose_b, shifts[1])
        flow_a, cert_a = corr.gt_warp(depth_a, depth_b, pose_a, pose_b)
        flow_b, cert_b = corr.gt_warp(depth_b, depth_a, pose_b, pose_a)
        R, t = relative_motion(pose_a, pose_b)

        def chw(image: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0)

        def f32(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))

        return {"image_a": chw(image_a), "image_b": chw(image_b),
                "flow_a": f32(flow_a), "certainty_a": f32(cert_a), "flow_b": f32(flow_b), "certainty_b": f32(cert_b),
                "depth_a": f32(depth_a), "depth_b": f32(depth_b), "rotation": f32(R), "translation": f32(t),
                "name_a": f"{scene.name}/{name_a}", "name_b": f"{scene.name}/{name_b}",
                "shift_a": torch.tensor(shifts[0]), "shift_b": torch.tensor(shifts[1])}


class MixedPairs(torch.utils.data.Dataset):
    """Several pair datasets drawn in fixed shares: item ``k`` of the mix is a fixed item of one of them.

    ``shares[i]`` is the fraction of the mix's items that come from ``datasets[i]`` (normalised; None: in
    proportion to their sizes, i.e. plain concatenation). The mix is as long as it must be for every item of
    every dataset with a share to appear at least once: the dataset with the most items per unit of share
    appears once, the others repeat their items (each as often as the others, within one). So a small set of
    real-photo pairs can make a quarter of every epoch, about one pair of each batch of four."""

    def __init__(self, datasets: list[torch.utils.data.Dataset], shares: list[float] | None = None) -> None:
        if not datasets:
            raise InputError("no datasets to mix")
        sizes = [len(d) for d in datasets]
        if shares is None:
            shares = [float(s) for s in sizes]
        if len(shares) != len(datasets) or any(s < 0 for s in shares) or not sum(shares):
            raise InputError(f"shares {shares}: give one non-negative share per dataset, not all zero")
        if any(share > 0 and not size for share, size in zip(shares, sizes)):
            raise InputError("a dataset with a share has no pairs")
        fractions = [share / sum(shares) for share in shares]
        total = max(size / f for size, f in zip(sizes, fractions) if f > 0)
        counts = [max(size, round(f * total)) if f > 0 else 0 for size, f in zip(sizes, fractions)]
        self.datasets = datasets
        self.index = [(which, k % size) for which, (count, size) in enumerate(zip(counts, sizes)) for k in range(count)]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, index: int) -> dict:
        which, item = self.index[index]
        return self.datasets[which][item]
