"""The perspective (pinhole) planner of Mezouar & Chaumette, from two images only.

Pipeline (docs/math.md §Scale normalisation, §Proposition 1-3):

1. G0 with ``x(0) ∝ G0 x*`` from >= 4 plane points (and plane lines), by a
   float64 normalised DLT; or, for a target with only 3 chosen plane points,
   from a fundamental matrix of >= 8 points (Section 8.3).
2. Scale and sign normalisation of G0 with K-hat (mandatory).
3. The collineation path: Prop. 1 (rotation), Prop. 2 (translation) or
   Prop. 3 (general, decomposition + disambiguation with K-hat).
4. Off-plane points: the epipole from their parallax and their tau_i.
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env._checks import as_points
from vs_env.geometry.decomposition import (
    Decomposition,
    accurate_decompositions,
    check_decompositions,
    decompose_collineation,
    epipole_from_parallax,
    parallax_coefficients,
)
from vs_env.geometry.epipolar import fundamental_matrix, refine_plane_and_parallax, virtual_plane_collineation
from vs_env.geometry.homography import estimate_collineation, normalise_euclidean_homography
from vs_env.geometry.projective import homogeneous
from vs_env.planning.collineation import GeneralPath, RotationPath, TranslationPath
from vs_env.planning.common import (
    CHECK_INSTANTS,
    MOTION_MODEL_PX,
    PlanningError,
    check_plan_inputs,
    check_plane_model,
)
from vs_env.planning.image_path import PerspectiveImagePath

__all__ = ["plan_perspective_path", "MOTION_MODEL_PX", "TRANSLATION_MODEL_PX"]

#: The former name of MOTION_MODEL_PX, when only Prop. 2 had this check.
TRANSLATION_MODEL_PX = MOTION_MODEL_PX


def plan_perspective_path(
    x0,
    xs,
    camera,
    on_plane,
    motion,
    timing,
    *,
    initial_lines=None,
    desired_lines=None,
    ransac=False,
    ransac_threshold_px=2.0,
    normal_hint=(0.0, 0.0, 1.0),
) -> PerspectiveImagePath:
    """Plan point and line trajectories for a pinhole camera (called by ``plan_image_path``).

    Arguments as :func:`~vs_env.planning.plan_image_path`. Raises ValueError for bad
    input and PlanningError when a planned point would pass behind the camera.
    """
    x0, xs, on_plane = check_plan_inputs(camera, x0, xs, on_plane, motion, timing)
    ransac_thr = ransac_threshold_px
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
        # The plan starts at G0 x*: refuse a planar model that the plane points contradict.
        G0 = check_plane_model(_transfer_of, G0, xs[on_plane], x0[on_plane], np.flatnonzero(on_plane), motion)
        e_img = None

    m_star = homogeneous(xs) @ Kinv.T
    m0 = homogeneous(x0) @ Kinv.T
    P, O = on_plane, ~on_plane
    if motion == "general":
        # Exact scale and sign with K-hat (docs/math.md §Scale normalisation); lines only: det H > 0.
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
    if motion in ("rotation", "translation"):
        if motion == "rotation":
            path = RotationPath(G0, K, n_star_hint=normal_hint)
        else:
            path = TranslationPath(G0, K, m_star[P] if P.any() else np.array([[0.0, 0.0, 1.0]]))
        if P.any():
            # Props 1 and 2 keep only the exact part of G0 for their model (a rotation, a rank-1
            # translation), so that the path ends at the desired image; it must still start at the
            # initial image of the plane points.
            h = homogeneous(xs[P]) @ path.G(np.zeros(1))[0].T
            miss = float(np.linalg.norm(h[:, :2] / h[:, 2:3] - x0[P], axis=1).max())
            if miss > MOTION_MODEL_PX:
                other = "rotated" if motion == "translation" else "translated"
                raise ValueError(
                    f"the images are not related by a pure {motion}: the best pure-{motion} collineation "
                    f"misses the initial plane points by {miss:.1f} px (> MOTION_MODEL_PX = {MOTION_MODEL_PX} px); "
                    f"the camera {other}: use motion='general'"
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
            # Direction from the images (exact under a wrong K-hat: docs/math.md §Proposition 3), length and sign from
            # K-hat t0, so that tau keeps its meaning (d* - n*^T X*)/Z* used by the depth ratios.
            sign = 1.0 if e_img @ e_scale >= 0 else -1.0
            path.e0 = sign * e_img * np.linalg.norm(e_scale) / np.linalg.norm(e_img)
        tau[O] = parallax_coefficients(G0, path.e0, xs[O], x0[O]) if np.linalg.norm(path.e0) > 0 else 0.0

    lines_star = ls if len(ls) else None
    image_path = PerspectiveImagePath(camera, path, timing, xs, x0, tau, on_plane, lines_star=lines_star)
    _check_in_front(image_path)
    return image_path


def _transfer_of(G):
    """The pixel map of the collineation G (dehomogenised)."""

    def transfer(uv):
        h = homogeneous(uv) @ G.T
        return h[:, :2] / h[:, 2:3]

    return transfer


def _decompose_lines_only(G0, K, normal_hint):
    """With lines only, the decomposition whose n* is closest to ``normal_hint``."""
    _, Rs, ts, ns = cv2.decomposeHomographyMat(G0, K)
    hint = np.asarray(normal_hint, float) / np.linalg.norm(normal_hint)
    sols = [Decomposition(np.asarray(R), np.asarray(t).ravel(), np.asarray(n).ravel()) for R, t, n in zip(Rs, ts, ns)]
    if len(sols) > 1:
        H = np.linalg.solve(K, G0 @ K)
        sols = accurate_decompositions(H, sols)
        check_decompositions(H, sols)
    return max(sols, key=lambda s: s.n @ hint)


def _check_in_front(path: PerspectiveImagePath) -> None:
    t = np.linspace(0.0, 1.0, CHECK_INSTANTS)
    alpha = path.alphas(t)
    if not np.all(np.isfinite(alpha)) or np.any(alpha <= 0):
        ti, pi = np.argwhere(~(alpha > 0))[0]
        raise PlanningError(
            f"the planned path takes point {pi} behind the camera (Z <= 0) at t = {t[ti]:.3f}; "
            "the decomposition or K-hat is inconsistent with the images"
        )
