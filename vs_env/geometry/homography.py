"""Collineation (homography) estimation and its scale/sign normalisation.

Notation (docs/math.md §Conventions): the collineation G maps desired-image pixels
to current-image pixels, ``x ∝ G x*``, for points of the reference plane; lines
of that plane map by ``l ∝ G^-T l*``. Its Euclidean counterpart is
``H = K^-1 G K = R + (b/d*) n*^T``.

The estimator is a float64 normalised DLT (Hartley & Zisserman, Alg. 4.2) that
takes points and lines together. OpenCV's ``findHomography`` runs in float32
(about 1e-8 relative, docs/math.md §Scale normalisation), so it is used only for the opt-in RANSAC inlier
search, after which the inliers are refitted here in float64.
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env._checks import as_matrix, as_points
from vs_env.geometry.projective import homogeneous
from vs_env.geometry.se3 import skew

__all__ = [
    "conditioning_transform",
    "dlt_collineation",
    "estimate_collineation",
    "normalise_euclidean_homography",
    "normalise_collineation",
    "check_not_degenerate",
]


def conditioning_transform(uv: np.ndarray) -> np.ndarray:
    """Hartley's similarity T: centroid to the origin, mean distance sqrt(2)."""
    uv = np.asarray(uv, dtype=float)
    c = uv.mean(axis=0)
    d = np.linalg.norm(uv - c, axis=1).mean()
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _line_feet(lines: np.ndarray) -> np.ndarray:
    """Foot of the perpendicular from the origin to each homogeneous line (pixels)."""
    a, b, c = lines.T
    n2 = a * a + b * b
    return np.stack([-a * c / n2, -b * c / n2], axis=1)


def check_not_degenerate(uv: np.ndarray, name: str, scale: float | None = None) -> None:
    """Raise ValueError for coincident points or all points on one line.

    ``scale`` sets what "coincident" means (default: the spread of the points).
    """
    uv = np.asarray(uv, dtype=float)
    n = len(uv)
    spread = float(np.ptp(uv, axis=0).max()) if n else 0.0
    tol = 1e-9 * max(spread if scale is None else scale, 1.0)
    if n >= 2:
        d = np.linalg.norm(uv[:, None, :] - uv[None, :, :], axis=-1)
        d[np.diag_indices(n)] = np.inf
        if d.min() <= tol:
            i, j = np.unravel_index(np.argmin(d), d.shape)
            raise ValueError(f"{name}: points {min(i, j)} and {max(i, j)} coincide; distinct points are needed")
    if n >= 3:
        centred = uv - uv.mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        if sv[-1] <= 1e-9 * max(sv[0], 1e-300):
            raise ValueError(f"{name}: all points are collinear; a homography needs 4 points with no 3 on a line")


def dlt_collineation(src=None, dst=None, src_lines=None, dst_lines=None) -> np.ndarray:
    """Linear estimate of G with ``dst ∝ G src`` and ``src_lines ∝ G^T dst_lines``.

    Inputs are homogeneous 3-vectors (pixels with a 1 appended, sphere points,
    or lines), already conditioned by the caller. Each point contributes
    ``[dst]x G src = 0`` and each line ``[l*]x G^T l = 0`` (three rows of rank 2).
    Returns G with unit Frobenius norm; raises ValueError when the
    correspondences do not determine G (fewer than 4, or a degenerate layout),
    or determine a singular one (three of four points on a line).
    """
    rows = []
    if src is not None and len(src):
        src = np.asarray(src, float)
        dst = np.asarray(dst, float)
        # [dst]x (I3 kron src^T) vec(G), vec row-major
        Sx = skew(dst)
        rows.append(np.einsum("nij,njk->nik", Sx, np.einsum("jl,nk->njlk", np.eye(3), src).reshape(-1, 3, 9)))
    if src_lines is not None and len(src_lines):
        ls = np.asarray(src_lines, float)
        ld = np.asarray(dst_lines, float)
        Lx = skew(ls)
        # G^T l = (l^T kron I3) vec(G)
        GTl = np.einsum("ni,jk->njik", ld, np.eye(3)).reshape(-1, 3, 9)
        rows.append(np.einsum("nij,njk->nik", Lx, GTl))
    if not rows:
        raise ValueError("no correspondences given")
    A = np.concatenate(rows).reshape(-1, 9)
    n_corr = len(A) // 3
    if n_corr < 4:
        raise ValueError(f"a homography needs at least 4 point or line correspondences, got {n_corr}")
    A = A / np.maximum(np.linalg.norm(A, axis=1, keepdims=True), 1e-300)
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)  # A is (3N, 9): never form the (3N, 3N) U
    # Rank 8 is required: a second null direction means the layout is degenerate
    # (three of four points collinear, parallel lines, ...).
    if sv[7] < 1e-8 * sv[0]:
        raise ValueError(
            "the correspondences do not determine a homography (degenerate layout: "
            "collinear points or concurrent/parallel lines); use 4 features with no 3 collinear"
        )
    G = Vt[-1].reshape(3, 3)
    sv = np.linalg.svd(G, compute_uv=False)
    if sv[2] < 1e-9 * sv[0]:
        # A unique but singular fit: e.g. three of four points on one line.
        raise ValueError(
            "the correspondences give a singular homography (degenerate layout: three of four points "
            "collinear?); use 4 features with no 3 collinear"
        )
    return G / np.linalg.norm(G)


def estimate_collineation(
    x_star=None,
    x=None,
    lines_star=None,
    lines=None,
    ransac: bool = False,
    ransac_threshold_px: float = 2.0,
    seed: int | None = 0,
):
    """Collineation G with ``x ∝ G x*`` from pixel points and/or homogeneous image lines.

    Parameters
    ----------
    x_star, x : (N, 2) pixels in the desired and current images (plane points).
    lines_star, lines : (M, 3) homogeneous image lines of the plane, any scale/sign.
    ransac : bool
        Opt-in outlier rejection on the points with ``cv2.findHomography(RANSAC)``;
        the inliers are then refitted in float64. Lines are always used as given.

    Returns
    -------
    G : (3, 3), unit Frobenius norm, arbitrary sign (normalise it before use).
    inliers : (N,) bool mask of the points used.
    """
    have_points = x_star is not None and len(np.asarray(x_star)) > 0
    have_lines = lines_star is not None and len(np.asarray(lines_star)) > 0
    if have_points:
        x_star = as_points(x_star, 2, "desired points")
        x = as_points(x, 2, "current points")
        if x_star.shape != x.shape:
            raise ValueError(f"desired and current points differ in shape: {x_star.shape} vs {x.shape}")
    else:
        x_star = x = np.zeros((0, 2))
    if have_lines:
        lines_star = as_points(lines_star, 3, "desired lines")
        lines = as_points(lines, 3, "current lines")
        if lines_star.shape != lines.shape:
            raise ValueError(f"desired and current lines differ in shape: {lines_star.shape} vs {lines.shape}")
        if np.any(np.linalg.norm(lines_star[:, :2], axis=1) < 1e-12) or np.any(np.linalg.norm(lines[:, :2], axis=1) < 1e-12):
            raise ValueError("a line with a = b = 0 (the line at infinity) cannot be used")
    else:
        lines_star = lines = np.zeros((0, 3))
    n_corr = len(x_star) + len(lines_star)
    if n_corr < 4:
        raise ValueError(f"a homography needs at least 4 point or line correspondences, got {n_corr}")
    if len(x_star) >= 2:
        check_not_degenerate(x_star, "desired points")
        check_not_degenerate(x, "current points")

    inliers = np.ones(len(x_star), dtype=bool)
    if ransac and len(x_star) >= 4:
        if seed is not None:
            cv2.setRNGSeed(int(seed))  # RANSAC draws from OpenCV's RNG: seed it for bit-identical runs
        _, mask = cv2.findHomography(x_star, x, cv2.RANSAC, float(ransac_threshold_px))
        if mask is None:
            raise ValueError("RANSAC found no homography consistent with 4 of the points")
        inliers = mask.ravel().astype(bool)
        if inliers.sum() + len(lines_star) < 4:
            raise ValueError("RANSAC kept fewer than 4 inliers; the points do not fit one plane")

    anchor_s = x_star[inliers] if inliers.sum() >= 2 else _line_feet(lines_star)
    anchor_d = x[inliers] if inliers.sum() >= 2 else _line_feet(lines)
    Ts, Td = conditioning_transform(anchor_s), conditioning_transform(anchor_d)
    src = homogeneous(x_star[inliers]) @ Ts.T
    dst = homogeneous(x[inliers]) @ Td.T
    # Lines transform contravariantly: l' = T^-T l.
    ls = lines_star @ np.linalg.inv(Ts)
    ld = lines @ np.linalg.inv(Td)
    Gc = dlt_collineation(src, dst, ls, ld)
    G = np.linalg.solve(Td, Gc @ Ts)
    return G / np.linalg.norm(G), inliers


def normalise_euclidean_homography(H, src, dst) -> np.ndarray:
    """Exact scale and sign of a Euclidean homography known up to a factor.

    ``H = R + t n^T`` has middle singular value 1 (docs/math.md
    §Scale normalisation), so ``H / sigma_2(H)`` has the exact scale. The sign is then
    the one that sends ``src`` towards ``dst`` with a *positive* factor
    (``(H src) . dst > 0``): for the pinhole camera this is ``(H m*)_3 > 0``, for
    the unified camera it keeps sphere points off their antipodes.

    Raises ValueError when the points disagree on the sign: some of them would
    have to lie behind the camera.
    """
    H = as_matrix(H, (3, 3), "H")
    sv = np.linalg.svd(H, compute_uv=False)
    if sv[1] <= 1e-12 * max(sv[0], 1e-300):
        raise ValueError("the homography is rank-deficient (sigma_2 = 0); it cannot be normalised")
    H = H / sv[1]
    s = np.einsum("ij,nj,ni->n", H, np.asarray(src, float), np.asarray(dst, float))
    if np.all(s < 0):
        H = -H
    elif not np.all(s > 0):
        raise ValueError(
            "the plane points disagree on the homography's sign: with this collineation some of them "
            "would lie behind the camera (wrong point correspondences or points off the plane?)"
        )
    return H


def normalise_collineation(G, K, x_star, x):
    """G0 at exact scale and sign: ``G0 = K H0 K^-1`` with H0 normalised (docs/math.md §Scale normalisation).

    ``x_star`` and ``x`` are the (N, 2) pixel plane points used to fix the sign.
    Returns ``(G0, H0)``. After this, ``det(G0 - Phi0) = 1``.
    """
    K = np.asarray(K, float)
    Kinv = np.linalg.inv(K)
    H = Kinv @ as_matrix(G, (3, 3), "G") @ K
    m_star = homogeneous(as_points(x_star, 2, "x_star")) @ Kinv.T
    m = homogeneous(as_points(x, 2, "x")) @ Kinv.T
    H0 = normalise_euclidean_homography(H, m_star, m)
    return K @ H0 @ Kinv, H0
