"""EDM (Efficient Dense Matching on the sphere, CVPR 2025): network, matcher, weights.

``load_edm_matcher(weights=None, **options)`` is what ``load_matcher("edm", **options)`` returns: this
package's network (:class:`EdmMatcher`) or, for a TorchScript file, the authors' release
(:class:`~edm_sfm.matching.edm.official.OfficialEdmMatcher`); both are :class:`WarpMatcher` s.
"""

from __future__ import annotations

from pathlib import Path

from .matcher import EdmMatcher
from .model import CONFIGS, EDM, EdmConfig, load_model, save_weights
from .official import OfficialEdmMatcher
from .sampling import sample_warp
from .warp import WarpMatcher

TORCHSCRIPT_SUFFIXES = (".pt", ".pth", ".ts", ".jit")


def load_edm_matcher(weights: str | Path | None = None, **options) -> WarpMatcher:
    """``load_matcher("edm", ...)``: a TorchScript file (``.pt``, ``.pth``, ``.ts``, ``.jit``) is the authors'
    release, anything else this package's weights (default: the shipped ones)."""
    if weights is not None and Path(weights).suffix.lower() in TORCHSCRIPT_SUFFIXES:
        options.pop("precision", None)
        options.pop("model", None)
        return OfficialEdmMatcher(weights, **options)
    return EdmMatcher(weights, **options)


__all__ = ["CONFIGS", "EDM", "EdmConfig", "EdmMatcher", "OfficialEdmMatcher", "WarpMatcher", "load_edm_matcher",
           "load_model", "sample_warp", "save_weights"]
