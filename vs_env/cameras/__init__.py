"""Camera models: projection, lifting and the point interaction matrix in pixels.

Conventions (docs/math.md §Conventions): camera axes follow OpenCV (x right,
y down, z forward); pixels are homogeneous ``x = K m``; the camera twist is
``[v; w]`` expressed in the camera frame.

One class per model on a small base, in the manner of the Machine Vision
Toolbox: :class:`PinholeCamera` (perspective, :mod:`vs_env.cameras.pinhole`) and
:class:`UnifiedCamera` (central catadioptric, Geyer/Barreto unified model with
parameter xi, :mod:`vs_env.cameras.unified`), on :class:`Camera`
(:mod:`vs_env.cameras.base`: intrinsics, image size, pixel checks).
Everything is imported from here: ``from vs_env.cameras import PinholeCamera``.
"""

from vs_env.cameras.base import MAX_NORMALISED, Camera, fov_intrinsics, intrinsics, normalised_point_jacobian
from vs_env.cameras.pinhole import PinholeCamera
from vs_env.cameras.unified import DEGENERATE_RTOL, EQUATOR_EPS, FOV_EPS, UnifiedCamera
from vs_env.geometry.projective import homogeneous, normalise_lines

# homogeneous and normalise_lines live in vs_env.geometry.projective; re-exported here for users.
__all__ = ["Camera", "PinholeCamera", "UnifiedCamera", "intrinsics", "fov_intrinsics", "homogeneous", "normalise_lines",
           "normalised_point_jacobian", "MAX_NORMALISED", "FOV_EPS", "EQUATOR_EPS", "DEGENERATE_RTOL"]
