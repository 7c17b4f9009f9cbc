"""Training EDM: the paper's loss (``loss``), azimuth-roll augmentation (``augment``), the loop with checkpoints
(``loop``), the run's definition (``config``) and the ``train`` command (``cli``).

Import the submodules directly; this package stays light so that ``edm-sfm --help`` does not load torch.
"""

from .config import TrainConfig

__all__ = ["TrainConfig"]
