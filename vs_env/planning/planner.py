"""``plan_image_path``: the closed-form image-space planner, from two images only.

A thin dispatcher: pinhole cameras (with image lines) go to
:func:`vs_env.planning.perspective.plan_perspective_path` (Mezouar & Chaumette),
central catadioptric cameras (with line conics) to
:func:`vs_env.planning.catadioptric.plan_catadioptric_path` (Hadj-Abdelkader et al.).
"""

from __future__ import annotations

from vs_env._checks import as_float
from vs_env.cameras import Camera
from vs_env.planning.catadioptric import plan_catadioptric_path
from vs_env.planning.common import MOTIONS, PlanningError, check_plan_inputs
from vs_env.planning.perspective import MOTION_MODEL_PX, TRANSLATION_MODEL_PX, plan_perspective_path

__all__ = ["plan_image_path", "PlanningError", "MOTIONS", "MOTION_MODEL_PX", "TRANSLATION_MODEL_PX"]


def plan_image_path(
    initial,
    desired,
    camera: Camera,
    on_plane=None,
    motion: str = "general",
    timing: str = "min_acceleration",
    *,
    initial_lines=None,
    desired_lines=None,
    initial_conics=None,
    desired_conics=None,
    ransac: bool = False,
    ransac_threshold_px: float = 2.0,
    normal_hint=(0.0, 0.0, 1.0),
):
    """Plan the image trajectories of the features from the initial to the desired image.

    Parameters
    ----------
    initial, desired : (N, 2) pixels at t = 0 and t = 1.
    camera : the ASSUMED camera (K-hat), a :class:`~vs_env.cameras.PinholeCamera`
        or :class:`~vs_env.cameras.UnifiedCamera`.
    on_plane : (N,) bool mask (boolean dtype), or None for "every point on the reference plane".
        At least 4 plane points (or 4 plane features counting lines) are needed;
        exactly 3 with at least 8 points in all selects the virtual plane through
        those 3 (Section 8.3, via a fundamental matrix).
    motion : "general" (Prop. 3) | "rotation" (Prop. 1) | "translation" (Prop. 2).
    timing : "min_acceleration" (q = 3t^2 - 2t^3) | "min_energy" (q = t).
    initial_lines, desired_lines : (M, 3) homogeneous image lines of the plane
        (pinhole camera); they help estimate G0 and come out as ``path.lines(t)``.
    initial_conics, desired_conics : (M, 3, 3) line conics (unified camera).
    ransac : reject outlier plane points with OpenCV's RANSAC before the float64 fit.
    normal_hint : with plane points only, Prop. 3's two decompositions both fit
        the images; the one with n* closest to this direction (in F*) is kept.
        Under Prop. 1 (no translation, so no plane is observable) it is also the
        plane normal that the depth ratios assume.

    ValueError for bad input: among others a non-boolean ``on_plane``, pixels more than
    ``MAX_NORMALISED`` focal lengths from the principal point, and plane points that the
    fitted planar model misses by more than ``PLANE_MODEL_PX`` (5 px, first-order distance
    over both images: points off the plane must be marked ``on_plane=False``).
    Prop. 1 refuses images that are not a pure rotation (eigenvalues of
    ``G0/det(G0)^(1/3)`` off the unit circle), and Props 1 and 2 refuse images whose
    initial plane points their exact rotation or rank-1 translation model misses by
    more than ``MOTION_MODEL_PX``.

    Returns
    -------
    ImagePath with ``points``, ``point_velocities``, ``depth_ratios``,
    ``collineation``, ``camera_path`` (and ``lines`` / ``conics``).
    """
    x0, xs, on_plane = check_plan_inputs(camera, initial, desired, on_plane, motion, timing)
    ransac_threshold_px = as_float(ransac_threshold_px, "ransac_threshold_px", lo=0.0, lo_open=True)
    common = dict(ransac=ransac, ransac_threshold_px=ransac_threshold_px, normal_hint=normal_hint)
    if getattr(camera, "xi", 0.0) != 0.0 or initial_conics is not None or desired_conics is not None:
        return plan_catadioptric_path(
            x0, xs, camera, on_plane, motion, timing, initial_conics=initial_conics, desired_conics=desired_conics, **common
        )
    return plan_perspective_path(
        x0, xs, camera, on_plane, motion, timing, initial_lines=initial_lines, desired_lines=desired_lines, **common
    )
