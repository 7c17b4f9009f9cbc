"""edm-sfm: Structure-from-Motion for 360° equirectangular cameras."""

from edm_sfm.geometry import RelativePose, relative_pose
from edm_sfm.matching import Matches, load_matcher

__version__ = "0.1.0"

__all__ = ["Matches", "RelativePose", "__version__", "load_matcher", "relative_pose"]
