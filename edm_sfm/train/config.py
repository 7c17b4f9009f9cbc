"""The definition of a training run (torch-free, so that building the CLI does not import torch)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class TrainConfig:
    """Everything that defines a run (stored in every checkpoint)."""

    out: str
    model: str = "small"
    steps: int = 1000
    batch_size: int = 4
    lr: float = 1e-4  # decoders and refiners (paper)
    lr_encoder: float = 5e-6  # encoder (paper; raise it when training from scratch)
    weight_decay: float = 1e-2
    lam: float = 0.01
    seed: int = 0
    device: str = "cpu"
    amp: str = "none"  # "none" | "bf16" | "fp16" (CUDA)
    roll_augment: bool = True
    init: str = "scratch"  # "scratch" | "xfeat" | path of an EDM .safetensors file (fine-tune from it)
    xfeat_weights: str | None = None
    checkpoint_every: int = 500
    snapshot_every: int = 0  # > 0: also keep the weights of every this many steps (snapshots/step_NNNNNN.safetensors)
    log_every: int = 10
    log_format: str = "csv"  # "csv" | "json"
    workers: int = 0
    grad_clip: float = 1.0
    lr_schedule: str = "constant"  # "constant" | "cosine" (to 5 % of the learning rates at ``steps``)
    min_stride: int = 1  # train the strides >= this only (the finer refiners are left as they are)
    # train only the heads of these strides (their projection and decoder or refiner); the encoder and every
    # other head are frozen (eval mode, no gradients, so the backward pass is short). None: train everything
    train_strides: list[int] | None = None
    regression: str = "paper"  # "paper": 1 - cos at every stride | "robust": chord distance, see loss.py
    time_limit_s: float | None = None  # stop (with a checkpoint) after this many seconds
    extra: dict = field(default_factory=dict)



def lr_factor(step: int, config: TrainConfig) -> float:
    """Multiplier of both learning rates at ``step`` (a function of the step, so a resumed run matches)."""
    if config.lr_schedule == "constant":
        return 1.0
    if config.lr_schedule == "cosine":
        return 0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * min(step, config.steps) / max(config.steps, 1)))
    raise ValueError(f"unknown lr schedule {config.lr_schedule!r}")
