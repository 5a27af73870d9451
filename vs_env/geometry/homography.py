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

from vs_env._checks import as_float, as_matrix, as_points
from vs_env.geometry.projective import homogeneous
from vs_env.geometry.se3 import skew

__all__ = [
    "conditioning_transform",
    "conditioning_transforms",
    "degenerate_layouts",
    "dlt_collineations",
    "normalise_euclidean_homographies",
    "dlt_collineation",
    "estimate_collineation",
    "normalise_euclidean_homography",
    "normalise_collineation",
    "check_not_degenerate",
]


def conditioning_transforms(uv: np.ndarray) -> np.ndarray:
    """Hartley's similarities T of a batch, (B, n, 2) -> (B, 3, 3): centroid to the origin, mean distance sqrt(2)."""
    uv = np.asarray(uv, dtype=float)
    c = uv.mean(axis=1)
    d = np.linalg.norm(uv - c[:, None, :], axis=-1).mean(axis=1)
    s = np.where(d > 0, np.sqrt(2.0) / np.where(d > 0, d, 1.0), 1.0)
    T = np.zeros((len(uv), 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, 0, 2], T[:, 1, 2] = -s * c[:, 0], -s * c[:, 1]
    T[:, 2, 2] = 1.0
    return T


def conditioning_transform(uv: np.ndarray) -> np.ndarray:
    """Hartley's similarity T of one point set (:func:`conditioning_transforms` at B = 1)."""
    return conditioning_transforms(np.asarray(uv, dtype=float)[None])[0]


def _line_feet(lines: np.ndarray) -> np.ndarray:
    """Foot of the perpendicular from the origin to each homogeneous line (..., 3) -> (..., 2) pixels."""
    a, b, c = lines[..., 0], lines[..., 1], lines[..., 2]
    n2 = a * a + b * b
    return np.stack([-a * c / n2, -b * c / n2], axis=-1)


def degenerate_layouts(uv: np.ndarray, scale=None):
    """Degenerate point layouts of a batch (B, n, 2): ``(coincide, pair, collinear)``.

    ``coincide`` (B,) flags two points closer than ``1e-9 max(scale, 1)`` (default scale:
    the spread of the points), ``pair`` (B, 2) the first such pair, ``collinear`` (B,)
    all points on one line (smallest singular value of the centred points below 1e-9 of
    the largest). Rows of fewer than 2 (3) points are never flagged.
    """
    uv = np.asarray(uv, dtype=float)
    B, n = uv.shape[:2]
    coincide, pair, collinear = np.zeros(B, bool), np.zeros((B, 2), int), np.zeros(B, bool)
    if n >= 2:
        spread = np.ptp(uv, axis=1).max(axis=1) if scale is None else np.broadcast_to(np.asarray(scale, float), (B,))
        tol = 1e-9 * np.maximum(spread, 1.0)
        d = np.linalg.norm(uv[:, :, None, :] - uv[:, None, :, :], axis=-1)
        d[:, np.arange(n), np.arange(n)] = np.inf
        flat = d.reshape(B, -1)
        amin = flat.argmin(axis=1)
        coincide = flat[np.arange(B), amin] <= tol
        i, k = np.unravel_index(amin, (n, n))
        pair = np.stack([np.minimum(i, k), np.maximum(i, k)], axis=1)
    if n >= 3:
        sv = np.linalg.svd(uv - uv.mean(axis=1, keepdims=True), compute_uv=False)
        collinear = sv[:, -1] <= 1e-9 * np.maximum(sv[:, 0], 1e-300)
    return coincide, pair, collinear


def coincide_message(name: str, pair) -> str:
    return f"{name}: points {pair[0]} and {pair[1]} coincide; distinct points are needed"


def collinear_message(name: str) -> str:
    return f"{name}: all points are collinear; a homography needs 4 points with no 3 on a line"


def check_not_degenerate(uv: np.ndarray, name: str, scale: float | None = None) -> None:
    """Raise ValueError for coincident points or all points on one line (:func:`degenerate_layouts` at B = 1).

    ``scale`` sets what "coincident" means (default: the spread of the points).
    """
    coincide, pair, collinear = degenerate_layouts(np.asarray(uv, dtype=float)[None], scale)
    if coincide[0]:
        raise ValueError(coincide_message(name, pair[0].tolist()))
    if collinear[0]:
        raise ValueError(collinear_message(name))


#: The DLT system must have rank 8 (sigma_8 >= DLT_RANK_RTOL sigma_1) and give a regular G
#: (sigma_3 >= SINGULAR_RTOL sigma_1).
DLT_RANK_RTOL = 1e-8
SINGULAR_RTOL = 1e-9

_DEGENERATE = (
    "the correspondences do not determine a homography (degenerate layout: "
    "collinear points or concurrent/parallel lines); use 4 features with no 3 collinear"
)
_SINGULAR = (
    "the correspondences give a singular homography (degenerate layout: three of four points "
    "collinear?); use 4 features with no 3 collinear"
)


def dlt_collineations(src=None, dst=None, src_lines=None, dst_lines=None):
    """Batched linear estimates of G with ``dst ∝ G src`` and ``src_lines ∝ G^T dst_lines``.

    Inputs (B, n, 3) and (B, m, 3), homogeneous, already conditioned. Each point gives the
    three rows of ``[dst]x (I3 kron src^T) vec(G) = 0``, each line those of
    ``[l*]x (l^T kron I3) vec(G) = 0`` (Hartley & Zisserman, Alg. 4.2, with lines); every
    row is scaled to unit norm. Returns ``(G, rank, regular)``: G (B, 3, 3) with unit
    Frobenius norm (the last right singular vector), ``rank = sigma_8/sigma_1`` of the
    system and ``regular = sigma_3/sigma_1`` of G. Rows that overflow give NaN ratios.
    """
    blocks = []
    if src is not None and np.shape(src)[1]:
        src, dst = np.asarray(src, float), np.asarray(dst, float)
        B, n = src.shape[:2]
        kron = np.einsum("jl,bnk->bnjlk", np.eye(3), src).reshape(B, n, 3, 9)
        blocks.append(np.einsum("bnij,bnjk->bnik", skew(dst), kron))
    if src_lines is not None and np.shape(src_lines)[1]:
        ls, ld = np.asarray(src_lines, float), np.asarray(dst_lines, float)
        B, m = ls.shape[:2]
        GTl = np.einsum("bni,jk->bnjik", ld, np.eye(3)).reshape(B, m, 3, 9)  # G^T l = (l^T kron I3) vec(G)
        blocks.append(np.einsum("bnij,bnjk->bnik", skew(ls), GTl))
    if not blocks:
        raise ValueError("no correspondences given")
    A = np.concatenate(blocks, axis=1).reshape(len(blocks[0]), -1, 9)
    n_corr = A.shape[1] // 3
    if n_corr < 4:
        raise ValueError(f"a homography needs at least 4 point or line correspondences, got {n_corr}")
    with np.errstate(over="ignore", invalid="ignore"):
        A = A / np.maximum(np.linalg.norm(A, axis=2, keepdims=True), 1e-300)
    finite = np.isfinite(A).all(axis=(1, 2))
    A = np.where(finite[:, None, None], A, 0.0)
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)  # (3N, 9) each: never form the (3N, 3N) U
    G = Vt[:, -1].reshape(-1, 3, 3)
    svg = np.linalg.svd(G, compute_uv=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        rank = np.where(finite, sv[:, 7] / sv[:, 0], np.nan)
        regular = np.where(finite, svg[:, 2] / svg[:, 0], np.nan)
    return G / np.linalg.norm(G, axis=(1, 2), keepdims=True), rank, regular


def dlt_collineation(src=None, dst=None, src_lines=None, dst_lines=None) -> np.ndarray:
    """One linear estimate (:func:`dlt_collineations` at B = 1); ValueError where G is not determined.

    Returns G with unit Frobenius norm; raises when the correspondences do not determine G
    (fewer than 4, or a degenerate layout: rank < 8) or determine a singular one (three of
    four points on a line).
    """
    one = lambda a: None if a is None or not len(a) else np.asarray(a, float)[None]  # noqa: E731
    G, rank, regular = dlt_collineations(one(src), one(dst), one(src_lines), one(dst_lines))
    # Rank 8 is required: a second null direction means the layout is degenerate.
    if not rank[0] >= DLT_RANK_RTOL:
        raise ValueError(_DEGENERATE)
    if not regular[0] >= SINGULAR_RTOL:
        raise ValueError(_SINGULAR)
    return G[0]


def estimate_collineations(xs, x0, ls=None, l0=None):
    """Batched float64 normalised DLT of the plane features (no RANSAC): ``(G, rank, regular)``.

    xs, x0 (B, n, 2) plane pixels (desired, current), ls, l0 (B, m, 3) plane lines. Hartley
    conditioning on the points (on the lines' feet with fewer than 2 points), lines
    transformed contravariantly ``l' = T^-T l``, then ``G = Td^-1 Gc Ts`` with unit
    Frobenius norm, any sign. ``rank`` and ``regular`` as :func:`dlt_collineations`.
    """
    n = xs.shape[1]
    m = 0 if ls is None else ls.shape[1]
    anchor_s, anchor_d = (xs, x0) if n >= 2 else (_line_feet(ls), _line_feet(l0))
    Ts, Td = conditioning_transforms(anchor_s), conditioning_transforms(anchor_d)
    src = homogeneous(xs) @ np.swapaxes(Ts, 1, 2)
    dst = homogeneous(x0) @ np.swapaxes(Td, 1, 2)
    lsc = ls @ np.linalg.inv(Ts) if m else None
    ldc = l0 @ np.linalg.inv(Td) if m else None
    Gc, rank, regular = dlt_collineations(src if n else None, dst if n else None, lsc, ldc)
    with np.errstate(invalid="ignore"):
        G = np.linalg.solve(Td, Gc @ Ts)
        G = G / np.linalg.norm(G, axis=(1, 2), keepdims=True)
    return G, rank, regular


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
    ransac_threshold_px = as_float(ransac_threshold_px, "ransac_threshold_px", lo=0.0, lo_open=True)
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

    G, rank, regular = estimate_collineations(x_star[inliers][None], x[inliers][None], lines_star[None], lines[None])
    if not rank[0] >= DLT_RANK_RTOL:
        raise ValueError(_DEGENERATE)
    if not regular[0] >= SINGULAR_RTOL:
        raise ValueError(_SINGULAR)
    return G[0], inliers


#: Refusals of :func:`normalise_euclidean_homographies` (status 1 and 2).
RANK_DEFICIENT = "the homography is rank-deficient (sigma_2 = 0); it cannot be normalised"
SIGN_DISAGREES = (
    "the plane points disagree on the homography's sign: with this collineation some of them "
    "would lie behind the camera (wrong point correspondences or points off the plane?)"
)


def normalise_euclidean_homographies(H, src, dst):
    """Exact scale and sign of B Euclidean homographies known up to a factor: ``(H, status)``.

    ``H = R + t n^T`` has middle singular value 1 (docs/math.md §Scale normalisation), so
    ``H / sigma_2(H)`` has the exact scale. The sign is the one that sends ``src`` (B, n, 3)
    towards ``dst`` with a *positive* factor, ``(H src) . dst > 0``: for the pinhole camera
    ``(H m*)_3 > 0``, for the unified camera it keeps sphere points off their antipodes.
    ``status`` (B,): 0 normalised, 1 rank-deficient (sigma_2 = 0), 2 the points disagree on
    the sign (some would lie behind the camera).
    """
    H = np.asarray(H, float)
    sv = np.linalg.svd(H, compute_uv=False)
    deficient = ~(sv[:, 1] > 1e-12 * np.maximum(sv[:, 0], 1e-300))
    with np.errstate(divide="ignore", invalid="ignore"):
        H = H / np.where(deficient, 1.0, sv[:, 1])[:, None, None]
    s = np.einsum("bij,bnj,bni->bn", H, np.asarray(src, float), np.asarray(dst, float))
    neg, pos = np.all(s < 0, axis=1), np.all(s > 0, axis=1)
    H = np.where(neg[:, None, None], -H, H)
    status = np.where(deficient, 1, np.where(neg | pos, 0, 2))
    return H, status


def normalise_euclidean_homography(H, src, dst) -> np.ndarray:
    """One homography's exact scale and sign (:func:`normalise_euclidean_homographies` at B = 1).

    Raises ValueError when H is rank-deficient or the points disagree on the sign: some of
    them would have to lie behind the camera.
    """
    H = as_matrix(H, (3, 3), "H")
    Hn, status = normalise_euclidean_homographies(H[None], np.asarray(src, float)[None], np.asarray(dst, float)[None])
    if status[0]:
        raise ValueError(RANK_DEFICIENT if status[0] == 1 else SIGN_DISAGREES)
    return Hn[0]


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
