"""``plan_image_path``: the closed-form image-space planner, from two images only.

Pipeline for a pinhole camera (Mezouar & Chaumette; MATH.md):

1. G0 with ``x(0) ∝ G0 x*`` from >= 4 plane points (and plane lines), by a
   float64 normalised DLT; or, for a target with only 3 chosen plane points,
   from a fundamental matrix of >= 8 points (Section 8.3).
2. Scale and sign normalisation of G0 with K-hat (MATH.md, mandatory).
3. The collineation path: Prop. 1 (rotation), Prop. 2 (translation) or
   Prop. 3 (general, decomposition + disambiguation with K-hat).
4. Off-plane points: the epipole from their parallax and their tau_i.
"""

from __future__ import annotations

import numpy as np

from vs_env._checks import as_points, check_choice
from vs_env.cameras import Camera, homogeneous
from vs_env.geometry.decomposition import decompose_collineation, epipole_from_parallax, parallax_coefficients
from vs_env.geometry.epipolar import fundamental_matrix, refine_plane_and_parallax, virtual_plane_collineation
from vs_env.geometry.homography import estimate_collineation, normalise_euclidean_homography
from vs_env.planning.collineation import GeneralPath, RotationPath, TranslationPath
from vs_env.planning.image_path import PerspectiveImagePath
from vs_env.planning.timing import TIMING_LAWS

__all__ = ["plan_image_path", "PlanningError", "MOTIONS"]

MOTIONS = ("general", "rotation", "translation")

#: Prop. 2 refuses images that its pure-translation model misses by more than this (px).
TRANSLATION_MODEL_PX = 5.0
#: The planned path is checked on this many instants for points crossing the camera plane.
_CHECK_INSTANTS = 201


class PlanningError(ValueError):
    """The images admit no valid plan (e.g. a planned point would pass behind the camera)."""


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
    on_plane : (N,) bool, or None for "every point on the reference plane".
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

    Prop. 1 refuses images that are not a pure rotation (eigenvalues of
    ``G0/det(G0)^(1/3)`` off the unit circle) and Prop. 2 images that its
    rank-1 pure-translation model misses by more than ``TRANSLATION_MODEL_PX``.

    Returns
    -------
    ImagePath with ``points``, ``point_velocities``, ``depth_ratios``,
    ``collineation``, ``camera_path`` (and ``lines`` / ``conics``).
    """
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a PinholeCamera or UnifiedCamera, got {type(camera).__name__}")
    check_choice(motion, MOTIONS, "motion")
    check_choice(timing, tuple(TIMING_LAWS), "timing law")
    x0 = as_points(initial, 2, "initial points")
    xs = as_points(desired, 2, "desired points")
    if x0.shape != xs.shape:
        raise ValueError(f"initial and desired points differ in shape: {x0.shape} vs {xs.shape}")
    n = len(x0)
    if on_plane is None:
        on_plane = np.ones(n, dtype=bool)
    on_plane = np.asarray(on_plane)
    if on_plane.shape != (n,):
        raise ValueError(f"on_plane must be a (N,) bool mask with N = {n} points, got shape {on_plane.shape}")
    on_plane = on_plane.astype(bool)

    if getattr(camera, "xi", 0.0) != 0.0 or initial_conics is not None or desired_conics is not None:
        from vs_env.planning.catadioptric import plan_catadioptric_path

        return plan_catadioptric_path(
            x0, xs, camera, on_plane, motion, timing,
            initial_conics=initial_conics, desired_conics=desired_conics,
            ransac=ransac, ransac_threshold_px=ransac_threshold_px, normal_hint=normal_hint,
        )
    return _plan_perspective(
        x0, xs, camera, on_plane, motion, timing, initial_lines, desired_lines,
        ransac, ransac_threshold_px, normal_hint,
    )


def _plan_perspective(x0, xs, camera, on_plane, motion, timing, initial_lines, desired_lines, ransac, ransac_thr, normal_hint):
    K = camera.K
    Kinv = camera.K_inv
    have_lines = initial_lines is not None or desired_lines is not None
    if have_lines and (initial_lines is None or desired_lines is None):
        raise ValueError("lines need both initial_lines and desired_lines")
    l0 = as_points(initial_lines, 3, "initial lines") if have_lines else np.zeros((0, 3))
    ls = as_points(desired_lines, 3, "desired lines") if have_lines else np.zeros((0, 3))
    if l0.shape != ls.shape:
        raise ValueError(f"initial and desired lines differ in shape: {l0.shape} vs {ls.shape}")

    if motion == "rotation":
        # Under a pure rotation every point, on the plane or not, moves by the infinite homography.
        on_plane = np.ones(len(x0), dtype=bool)
    declared_off = ~on_plane  # RANSAC outliers must not vote for the epipole
    n_plane = int(on_plane.sum())
    virtual = n_plane == 3 and len(ls) == 0 and len(x0) >= 8 and motion != "rotation"

    if virtual:
        F, _ = fundamental_matrix(xs, x0, ransac=ransac)
        G0, e_img = virtual_plane_collineation(F, xs[on_plane], x0[on_plane])
        # The linear estimate is fragile for nearly planar targets: refine (G0, e0) on the
        # reprojection error of the plane-plus-parallax model.
        G0, e_img = refine_plane_and_parallax(G0, e_img, xs, x0, on_plane)
    else:
        if n_plane + len(ls) < 4:
            raise ValueError(
                f"at least 4 reference-plane features are needed (points with on_plane=True, or lines), got {n_plane + len(ls)}; "
                "with exactly 3 plane points and >= 8 points in all, the 3 define a virtual plane"
            )
        G0, inl = estimate_collineation(xs[on_plane], x0[on_plane], ls, l0, ransac=ransac, ransac_threshold_px=ransac_thr)
        if ransac and not inl.all():
            # Plane points rejected as outliers are planned as off-plane points.
            idx = np.flatnonzero(on_plane)
            on_plane = on_plane.copy()
            on_plane[idx[~inl]] = False
        e_img = None

    m_star = homogeneous(xs) @ Kinv.T
    m0 = homogeneous(x0) @ Kinv.T
    P, O = on_plane, ~on_plane
    if motion == "general":
        # Exact scale and sign with K-hat (MATH.md, "Scale normalisation"); lines only: det H > 0.
        # Props 1 and 2 fix their own scale from G0 alone (cube root of det, rank-1 root).
        H = Kinv @ G0 @ K
        if P.any():
            H0 = normalise_euclidean_homography(H, m_star[P], m0[P])
        else:
            H0 = H / np.linalg.svd(H, compute_uv=False)[1]
            H0 = H0 * np.sign(np.linalg.det(H0))
        G0 = K @ H0 @ Kinv
    if motion == "general" and np.linalg.det(H0) <= 0:
        # det H0 = d/d*: the initial camera is on the far side of the reference plane. A real
        # board is not seen through from behind, and OpenCV's decomposition assumes d > 0.
        raise ValueError(
            "the initial camera is behind the reference plane (det H0 = d/d* <= 0): the plane's "
            "points are seen from its back side; Prop. 3 needs both cameras on the same side"
        )
    if motion == "rotation":
        path = RotationPath(G0, K, n_star_hint=normal_hint)
    elif motion == "translation":
        path = TranslationPath(G0, K, m_star[P] if P.any() else np.array([[0.0, 0.0, 1.0]]))
        if P.any():
            # Prop. 2's rank-1 model must still reproduce the initial image of the plane points.
            h = homogeneous(xs[P]) @ path.G(np.zeros(1))[0].T
            miss = float(np.linalg.norm(h[:, :2] / h[:, 2:3] - x0[P], axis=1).max())
            if miss > TRANSLATION_MODEL_PX:
                raise ValueError(
                    f"the images are not related by a pure translation: the best pure-translation collineation "
                    f"misses the initial plane points by {miss:.1f} px (> {TRANSLATION_MODEL_PX} px); "
                    "the camera rotated: use motion='general'"
                )
    else:
        if P.any():
            D = declared_off
            dec, _ = decompose_collineation(G0, K, xs[P], x0[P], xs[D] if D.any() else None, x0[D] if D.any() else None, normal_hint)
        else:
            dec = _decompose_lines_only(G0, K, normal_hint)
        path = GeneralPath(dec.R, dec.t, dec.n, K)

    tau = np.zeros(len(x0))
    G0 = path.G(np.zeros(1))[0]  # exact scale, whatever the proposition
    if O.any():
        e_scale = path.e0  # K t0
        if e_img is None:
            D = declared_off
            e_img = epipole_from_parallax(G0, xs[D], x0[D]) if D.any() else None
        if e_img is not None and np.linalg.norm(e_scale) > 1e-12:
            # Direction from the images (exact under a wrong K-hat: MATH.md), length and sign from
            # K-hat t0, so that tau keeps its meaning (d* - n*^T X*)/Z* used by the depth ratios.
            sign = 1.0 if e_img @ e_scale >= 0 else -1.0
            path.e0 = sign * e_img * np.linalg.norm(e_scale) / np.linalg.norm(e_img)
        tau[O] = parallax_coefficients(G0, path.e0, xs[O], x0[O]) if np.linalg.norm(path.e0) > 0 else 0.0

    lines_star = ls if len(ls) else None
    image_path = PerspectiveImagePath(camera, path, timing, xs, x0, tau, on_plane, lines_star=lines_star)
    _check_in_front(image_path)
    return image_path


def _decompose_lines_only(G0, K, normal_hint):
    import cv2

    from vs_env.geometry.decomposition import Decomposition

    _, Rs, ts, ns = cv2.decomposeHomographyMat(G0, K)
    hint = np.asarray(normal_hint, float) / np.linalg.norm(normal_hint)
    sols = [Decomposition(np.asarray(R), np.asarray(t).ravel(), np.asarray(n).ravel()) for R, t, n in zip(Rs, ts, ns)]
    return max(sols, key=lambda s: s.n @ hint)


def _check_in_front(path: PerspectiveImagePath) -> None:
    t = np.linspace(0.0, 1.0, _CHECK_INSTANTS)
    alpha = path.alphas(t)
    if not np.all(np.isfinite(alpha)) or np.any(alpha <= 0):
        ti, pi = np.argwhere(~(alpha > 0))[0]
        raise PlanningError(
            f"the planned path takes point {pi} behind the camera (Z <= 0) at t = {t[ti]:.3f}; "
            "the decomposition or K-hat is inconsistent with the images"
        )
