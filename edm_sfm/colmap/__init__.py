"""COLMAP side of edm-sfm: ERP databases, dense-match quantisation into keypoints, mapper runs, model output."""

from edm_sfm.colmap.database import Config, ErpDatabase, PairGeometry
from edm_sfm.colmap.mapping import (
    camera_centers,
    global_options,
    incremental_options,
    largest_model,
    mapper_options,
    registered_poses,
    run_mapper,
    write_model,
    write_ply,
    write_points_ply,
)
from edm_sfm.colmap.quantize import KeypointQuantizer

__all__ = [
    "Config",
    "ErpDatabase",
    "KeypointQuantizer",
    "PairGeometry",
    "camera_centers",
    "global_options",
    "incremental_options",
    "largest_model",
    "mapper_options",
    "registered_poses",
    "run_mapper",
    "write_model",
    "write_ply",
    "write_points_ply",
]
