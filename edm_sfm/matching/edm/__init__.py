"""EDM (Efficient Dense Matching on the sphere, CVPR 2025): network, matcher, weights.

``load_edm_matcher(weights=None, **options)`` is what ``load_matcher("edm", **options)`` returns.
"""

from .matcher import EdmMatcher, WarpMatcher, load_edm_matcher
from .model import CONFIGS, EDM, EdmConfig, load_model, save_weights
from .sampling import sample_warp

__all__ = ["CONFIGS", "EDM", "EdmConfig", "EdmMatcher", "WarpMatcher", "load_edm_matcher", "load_model",
           "sample_warp", "save_weights"]
