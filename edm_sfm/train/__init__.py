"""Training EDM: the paper's loss, azimuth-roll augmentation, the loop with checkpoints, the ``train`` command."""

from .loss import downsample_gt, edm_loss
from .loop import TrainConfig, evaluate, train

__all__ = ["TrainConfig", "downsample_gt", "edm_loss", "evaluate", "train"]
