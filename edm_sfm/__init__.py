"""edm-sfm: Structure-from-Motion for 360° equirectangular panoramas.

The public API, the same jobs as the command line::

    import edm_sfm
    report = edm_sfm.reconstruct("panos/", "out/", edm_sfm.ReconstructOptions(matcher="aliked"))
    edm_sfm.dense_reconstruct("out/")                      # depth maps, cloud and mesh (EDM)
    records = edm_sfm.localize("out/", ["new_pano.jpg"])   # poses of new panoramas in the map
    edm_sfm.export("out/", "splat/", "colmap-pinhole")     # pinhole views for Gaussian splatting / NeRF
    matches = edm_sfm.load_matcher("aliked").match(rgb_a, rgb_b)
    pose = edm_sfm.relative_pose(matches.bearings_a, matches.bearings_b)

Poses are COLMAP's cam_from_world; the sphere convention is :mod:`edm_sfm.sphere`'s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from edm_sfm.geometry import RelativePose, relative_pose
from edm_sfm.matching import Matches, load_matcher

if TYPE_CHECKING:  # what the lazy names below are, for type checkers and editors
    from edm_sfm.dense.pipeline import DenseOptions, dense_reconstruct
    from edm_sfm.export import export
    from edm_sfm.sfm.localize import LocalizeOptions, localize
    from edm_sfm.sfm.pipeline import ReconstructOptions, reconstruct

__version__ = "0.1.0"

# the whole jobs load on first use (they pull the mappers, torch and open3d)
_LAZY = {"reconstruct": "edm_sfm.sfm.pipeline", "ReconstructOptions": "edm_sfm.sfm.pipeline",
         "dense_reconstruct": "edm_sfm.dense.pipeline", "DenseOptions": "edm_sfm.dense.pipeline",
         "localize": "edm_sfm.sfm.localize", "LocalizeOptions": "edm_sfm.sfm.localize",
         "export": "edm_sfm.export"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'edm_sfm' has no attribute {name!r}")


__all__ = ["DenseOptions", "LocalizeOptions", "Matches", "ReconstructOptions", "RelativePose", "__version__",
           "dense_reconstruct", "export", "load_matcher", "localize", "reconstruct", "relative_pose"]
