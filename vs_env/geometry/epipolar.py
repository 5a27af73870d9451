"""Fundamental matrix and the collineation of a virtual plane (non-planar targets).

Mezouar & Chaumette, Section 8.3: when the target has no plane, three of its
points define a virtual plane. With F estimated from at least 8 points, the
collineation induced by the plane through the three chosen points is
(Hartley & Zisserman, result 13.6)

    G = A - e0 (M^-1 b)^T,   A = [e0]x F,
    b_i = (x_i × A x*_i)^T (x_i × e0) / |x_i × e0|^2,   M = [x*_1, x*_2, x*_3]^T,

where ``x^T F x* = 0`` and e0 is the epipole in the current image (``e0^T F = 0``).
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env._checks import as_float, as_points
from vs_env.geometry.decomposition import parallax_coefficients
from vs_env.geometry.homography import check_not_degenerate, conditioning_transform
from vs_env.geometry.projective import homogeneous
from vs_env.geometry.se3 import skew

__all__ = ["fundamental_matrix", "epipole_current", "virtual_plane_collineation", "refine_plane_and_parallax"]

#: The 8-point system (Hartley-conditioned, unit rows) must have rank 8: its 8th singular
#: value at least this fraction of the 1st, else F is not determined by the points.
FUNDAMENTAL_RANK_RTOL = 1e-8


def fundamental_matrix(x_star, x, ransac: bool = False, ransac_threshold_px: float = 1.0, seed: int | None = 0):
    """F with ``x^T F x* = 0``, by the float64 normalised 8-point algorithm with rank 2 enforced.

    Exact (to rounding) from 8 or more exact correspondences in general position.
    Raises ValueError when they do not determine F (see ``FUNDAMENTAL_RANK_RTOL``).

    ``ransac=True`` first selects inliers with ``cv2.findFundamentalMat(FM_RANSAC)``.
    Returns ``(F, inliers)`` with F of unit Frobenius norm.
    """
    ransac_threshold_px = as_float(ransac_threshold_px, "ransac_threshold_px", lo=0.0, lo_open=True)
    x_star = as_points(x_star, 2, "desired points", min_count=8)
    x = as_points(x, 2, "current points", min_count=8)
    if x_star.shape != x.shape:
        raise ValueError(f"desired and current points differ in shape: {x_star.shape} vs {x.shape}")
    check_not_degenerate(x_star, "desired points")
    check_not_degenerate(x, "current points")
    inliers = np.ones(len(x), dtype=bool)
    if ransac:
        if seed is not None:
            cv2.setRNGSeed(int(seed))
        _, mask = cv2.findFundamentalMat(x_star, x, cv2.FM_RANSAC, float(ransac_threshold_px), 0.999)
        if mask is None or mask.sum() < 8:
            raise ValueError("RANSAC kept fewer than 8 inliers for the fundamental matrix")
        inliers = mask.ravel().astype(bool)
    Ts, Tc = conditioning_transform(x_star[inliers]), conditioning_transform(x[inliers])
    a = homogeneous(x_star[inliers]) @ Ts.T
    b = homogeneous(x[inliers]) @ Tc.T
    A = np.einsum("ni,nj->nij", b, a).reshape(-1, 9)  # b^T F a = vec(b a^T) . vec(F)
    if len(A) < 9:
        # With exactly 8 points A is (8, 9): its null vector is the 9th right singular vector,
        # which a thin SVD of the 8 rows does not return. A zero row leaves the null space as is.
        A = np.vstack([A, np.zeros((9 - len(A), 9))])
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    # 8 correspondences in general position fix F (a 1-D null space); a second null direction
    # means they do not (FUNDAMENTAL_RANK_RTOL).
    if sv[7] < FUNDAMENTAL_RANK_RTOL * sv[0]:
        raise ValueError(
            f"the {len(x)} point correspondences do not determine a fundamental matrix (a degenerate "
            "configuration: the camera did not translate, all points lie on one plane, or points and "
            "both camera centres lie on one quadric); add points off those surfaces, or give 4 plane points"
        )
    Fc = Vt[-1].reshape(3, 3)
    U, s, Vt2 = np.linalg.svd(Fc)
    Fc = U @ np.diag([s[0], s[1], 0.0]) @ Vt2
    F = Tc.T @ Fc @ Ts
    return F / np.linalg.norm(F), inliers


def epipole_current(F) -> np.ndarray:
    """Epipole in the current image: the left null vector, ``e0^T F = 0`` (unit norm)."""
    U, _, _ = np.linalg.svd(np.asarray(F, float))
    return U[:, -1]


def virtual_plane_collineation(F, x_star3, x3):
    """Collineation of the plane through 3 point correspondences, given F (HZ result 13.6).

    Returns ``(G, e0)``; G has unit Frobenius norm and must still be normalised
    with K-hat before decomposition. Raises ValueError if the three points are
    collinear, or one of them coincides with the epipole.
    """
    x_star3 = as_points(x_star3, 2, "virtual-plane desired points")
    x3 = as_points(x3, 2, "virtual-plane current points")
    if len(x_star3) != 3 or len(x3) != 3:
        raise ValueError(f"a virtual plane needs exactly 3 points, got {len(x_star3)}")
    check_not_degenerate(x_star3, "virtual-plane desired points")
    check_not_degenerate(x3, "virtual-plane current points")
    F = np.asarray(F, float)
    e0 = epipole_current(F)
    A = skew(e0) @ F
    xs = homogeneous(x_star3)
    xc = homogeneous(x3)
    c = np.cross(xc, e0[None, :])
    cc = np.einsum("ij,ij->i", c, c)
    if np.any(cc < 1e-18 * np.einsum("ij,ij->i", xc, xc)):
        raise ValueError("a virtual-plane point coincides with the epipole; choose 3 other points")
    b = np.einsum("ij,ij->i", np.cross(xc, xs @ A.T), c) / cc
    v = np.linalg.solve(xs, b)
    G = A - np.outer(e0, v)
    return G / np.linalg.norm(G), e0


def refine_plane_and_parallax(G, e0, x_star, x, on_plane):
    """Maximum-likelihood (G, e0) of the plane-plus-parallax model, from a linear start.

    The model (Mezouar & Chaumette, eq. (28)): ``x_i ∝ G x*_i`` on the plane and
    ``x_j ∝ G x*_j + tau_j e0`` off it. With only 3 plane points and a nearly
    planar target, the linear estimate through F is poorly conditioned (0.5 px of
    noise gave depth errors of 12% median and up to 20x). This minimises the
    reprojection error in the current image over G (8 dof), e0 (2 dof) and every
    tau_j, with ``scipy.optimize.least_squares`` (Levenberg-Marquardt), in
    Hartley-conditioned coordinates. Returns ``(G, e0)`` with unit norms.
    """
    from scipy.optimize import least_squares

    x_star = as_points(x_star, 2, "desired points")
    x = as_points(x, 2, "current points")
    on_plane = np.asarray(on_plane, bool)
    off = ~on_plane
    Ts, Tc = conditioning_transform(x_star), conditioning_transform(x)
    hs = homogeneous(x_star) @ Ts.T
    xc = (homogeneous(x) @ Tc.T)[:, :2]
    Gc = Tc @ np.asarray(G, float) @ np.linalg.inv(Ts)
    ec = Tc @ np.asarray(e0, float)
    Gc, ec = Gc / np.linalg.norm(Gc), ec / np.linalg.norm(ec)
    tau0 = parallax_coefficients(Gc, ec, hs[off, :2], xc[off]) if off.any() else np.zeros(0)

    def residuals(p):
        g, e, tau = p[:9].reshape(3, 3), p[9:12], p[12:]
        h = hs @ g.T
        h[off] += tau[:, None] * e
        r = (h[:, :2] / h[:, 2:3] - xc).ravel()
        return np.concatenate([r, [np.sum(g * g) - 1.0, e @ e - 1.0]])  # fix the two scales

    p0 = np.concatenate([Gc.ravel(), ec, tau0])
    if len(residuals(p0)) < len(p0):
        return G, e0  # not enough points to refine
    sol = least_squares(residuals, p0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200 * len(p0))
    g, e = sol.x[:9].reshape(3, 3), sol.x[9:12]
    G_ref = np.linalg.solve(Tc, g @ Ts)
    e_ref = np.linalg.solve(Tc, e)
    return G_ref / np.linalg.norm(G_ref), e_ref / np.linalg.norm(e_ref)
