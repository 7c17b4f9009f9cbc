"""Dense mapping: per-pixel triangulation of dense warps, multi-view depth fusion, point clouds and meshes."""

from edm_sfm.dense.fusion import FusedDepth, fuse_depths
from edm_sfm.dense.triangulate import PairDepth, depth_from_warp

__all__ = ["FusedDepth", "PairDepth", "depth_from_warp", "fuse_depths"]
