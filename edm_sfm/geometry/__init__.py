"""Spherical two-view geometry and ray triangulation (``X_b = R X_a + t``, bearings anywhere on the sphere)."""

from edm_sfm.geometry.triangulation import (
    triangulate_angular,
    triangulate_midpoint,
    triangulate_rays,
    triangulation_angle_deg,
)
from edm_sfm.geometry.so3 import rotation_angle_deg, rotation_from_axis_angle, skew
from edm_sfm.geometry.two_view import (
    SOLVERS,
    RelativePose,
    choose_by_cheirality,
    decompose_essential,
    direction_angle_deg,
    eight_point,
    epipolar_angular_error,
    essential_from_pose,
    kabsch,
    relative_pose,
)

__all__ = [
    "SOLVERS",
    "RelativePose",
    "choose_by_cheirality",
    "decompose_essential",
    "direction_angle_deg",
    "eight_point",
    "epipolar_angular_error",
    "essential_from_pose",
    "kabsch",
    "relative_pose",
    "rotation_angle_deg",
    "rotation_from_axis_angle",
    "skew",
    "triangulate_angular",
    "triangulate_midpoint",
    "triangulate_rays",
    "triangulation_angle_deg",
]
