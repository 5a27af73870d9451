"""Geometry: projective helpers, SE(3) helpers, collineation estimation/normalisation/decomposition, epipolar tools."""

from vs_env.geometry.decomposition import (
    Decomposition,
    accurate_decompositions,
    choose_decompositions,
    decompose_collineation,
    decompose_with_normals,
    epipole_from_parallax,
    parallax_coefficients,
)
from vs_env.geometry.epipolar import epipole_current, fundamental_matrix, refine_plane_and_parallax, virtual_plane_collineation
from vs_env.geometry.homography import (
    conditioning_transform,
    dlt_collineation,
    estimate_collineation,
    normalise_collineation,
    normalise_euclidean_homography,
)
from vs_env.geometry.projective import homogeneous, normalise_lines
from vs_env.geometry.se3 import exp_so3, inverse_pose, log_so3, make_pose, project_to_so3, skew, transform, twist_exp

__all__ = [
    "Decomposition",
    "accurate_decompositions",
    "choose_decompositions",
    "decompose_collineation",
    "decompose_with_normals",
    "epipole_from_parallax",
    "parallax_coefficients",
    "epipole_current",
    "fundamental_matrix",
    "virtual_plane_collineation",
    "refine_plane_and_parallax",
    "conditioning_transform",
    "dlt_collineation",
    "estimate_collineation",
    "normalise_collineation",
    "normalise_euclidean_homography",
    "homogeneous",
    "normalise_lines",
    "exp_so3",
    "inverse_pose",
    "log_so3",
    "make_pose",
    "project_to_so3",
    "skew",
    "transform",
    "twist_exp",
]
