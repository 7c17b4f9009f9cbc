"""edm-sfm: Structure-from-Motion for 360° equirectangular cameras."""

from edm_sfm.geometry import RelativePose, relative_pose
from edm_sfm.matching import Matches, load_matcher

__version__ = "0.1.0"

# the whole-job functions load on first use (they pull the mappers and open3d)
_LAZY = {"reconstruct": "edm_sfm.sfm.pipeline", "localize": "edm_sfm.sfm.localize", "export": "edm_sfm.export"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'edm_sfm' has no attribute {name!r}")


__all__ = ["Matches", "RelativePose", "__version__", "export", "load_matcher", "localize", "reconstruct",
           "relative_pose"]
