"""Active self-calibration of an eye-in-hand camera from the motions it commands.

A camera that rotates about its own centre sees the scene through the
infinite homography, whatever the scene is (Hartley 1994; Agapito, Hayman &
Reid 2001): a point seen at pixel ``x_0`` before the rotation is seen at

    x_k ~ H_k x_0,        H_k = K M_k K^-1,        M_k = R_0k^T,

where ``R_0k`` is the orientation of camera k in camera 0's frame (the
product of the commanded rotations, ``exp([w_1] dt) ... exp([w_k] dt)``), so
``X_k = R_0k^T X_0``. Scaled to ``det H_k = 1`` (``det M_k = 1``), the
relation ``H_k K = K M_k`` is linear in the entries of K: :func:`intrinsics_from_rotations`
solves it by least squares over every frame (docs/math.md §Self-calibration
from commanded rotations). Two rotation axes fix the four intrinsics; one
leaves a one-parameter family.

A commanded translation ``b`` (camera frame, no rotation) then gives each
point's depth from its parallax, ``m_1 = (Z m_0 - b) / (Z - b_z)``
(:func:`depths_from_translation`), the plane through the points gives its
distance ``d_c`` in the current camera, and ``d* = d_c / det H`` with H the
normalised Euclidean homography from the desired to the current image
(:func:`desired_plane_distance`; docs/math.md §Self-calibration from commanded rotations).
The translation is chosen parallel to the target's plane
(:func:`translation_along_plane`): its normal in the current camera comes from
the homography to the desired image, decomposed with the K just estimated
(:func:`plane_normal_candidates`), so the leg cannot carry the camera to the plane.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.optimize import least_squares

from vs_env._checks import as_matrix, as_points
from vs_env.geometry import normalise_collineation

__all__ = [
    "intrinsics_from_rotations",
    "intrinsics_from_images",
    "refine_intrinsics",
    "rotation_reprojection",
    "frame_homographies",
    "depths_from_translation",
    "plane_from_points",
    "desired_plane_distance",
    "plane_normal_candidates",
    "translation_along_plane",
]

#: Unknowns of K, in this order (the skew is given, not estimated).
K_PARAMETERS = ("fx", "fy", "cx", "cy")


def _basis(skew: float):
    # K(k) = E0 + sum_j k_j E_j: the affine map from (fx, fy, cx, cy) to K.
    E0 = np.zeros((3, 3))
    E0[0, 1], E0[2, 2] = skew, 1.0
    E = np.zeros((4, 3, 3))
    E[0, 0, 0] = E[1, 1, 1] = E[2, 0, 2] = E[3, 1, 2] = 1.0
    return E0, E


def intrinsics_from_rotations(homographies, rotations, skew: float = 0.0) -> np.ndarray:
    """K (3, 3) from ``H_k K = K M_k`` over k frames, by linear least squares.

    ``homographies`` (k, 3, 3) map frame-0 pixels to frame-k pixels, at any
    scale and sign; each is rescaled to ``det H = 1`` (the determinant of
    ``K M K^-1``). ``rotations`` (k, 3, 3) are the matching ``M_k``
    (``X_k = M_k X_0``). The unknowns are ``(fx, fy, cx, cy)``; the skew is
    the given one (0 for the env's cameras). Raises ValueError on bad
    shapes, non-rotations, a singular H, or rotations about fewer than two
    axes (the system is then rank-deficient).
    """
    H = np.asarray(homographies, float)
    M = np.asarray(rotations, float)
    if H.ndim == 2:
        H, M = H[None], M[None] if M.ndim == 2 else M
    if H.ndim != 3 or H.shape[1:] != (3, 3):
        raise ValueError(f"homographies must be (k, 3, 3), got shape {np.shape(homographies)}")
    if M.shape != H.shape:
        raise ValueError(f"rotations must be (k, 3, 3) like the homographies {H.shape}, got shape {np.shape(rotations)}")
    if not (np.isfinite(H).all() and np.isfinite(M).all()):
        raise ValueError("homographies and rotations must be finite")
    eye = np.broadcast_to(np.eye(3), M.shape)
    if not np.allclose(M @ M.transpose(0, 2, 1), eye, atol=1e-9) or np.any(np.linalg.det(M) < 0):
        raise ValueError("rotations must be rotation matrices (orthonormal, det +1)")
    if not np.isfinite(skew):
        raise ValueError(f"skew must be finite, got {skew!r}")
    det = np.linalg.det(H)
    if np.any(np.abs(det) <= 1e-12 * np.linalg.norm(H, axis=(1, 2)) ** 3):
        raise ValueError("a homography is singular: the points did not determine it")
    Hn = H / np.cbrt(det)[:, None, None]
    E0, E = _basis(float(skew))
    # Residual H K - K M = A k + b, one 9-row block per frame.
    A = (np.einsum("kab,jbc->kjac", Hn, E) - np.einsum("jab,kbc->kjac", E, M)).transpose(0, 2, 3, 1).reshape(-1, 4)
    b = (Hn @ E0 - E0 @ M).reshape(-1)
    sv = np.linalg.svd(A, compute_uv=False)
    # One axis leaves a null direction (measured 1.5e-5 of the largest, float32 homographies); two give about 0.5.
    if not sv[-1] > 1e-3 * sv[0]:
        raise ValueError("the rotations do not determine K: rotate about at least two different axes")
    k, *_ = np.linalg.lstsq(A, -b, rcond=None)
    K = E0 + np.tensordot(k, E, axes=1)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"the estimated focal lengths are not positive ({K[0, 0]:.4g}, {K[1, 1]:.4g}): "
                         "the images are not related by the given rotations")
    return K


def frame_homographies(x0, frames) -> np.ndarray:
    """(k, 3, 3) homographies ``x_k ~ H_k x_0`` from (N, 2) pixels ``x0`` to each of ``frames`` (k, N, 2).

    OpenCV's least-squares fit (``cv2.findHomography``, method 0) of at least
    4 points; an exact fit for 4. Raises ValueError when a fit fails.
    """
    x0 = as_points(x0, 2, "x0", min_count=4)
    F = np.asarray(frames, float)
    if F.ndim != 3 or F.shape[1:] != x0.shape:
        raise ValueError(f"frames must be (k, {len(x0)}, 2) like x0, got shape {np.shape(frames)}")
    if not np.isfinite(F).all():
        raise ValueError("frames has NaN or inf values; every feature must be measured")
    out = np.empty((len(F), 3, 3))
    for i, xk in enumerate(F):
        G, _ = cv2.findHomography(x0, xk, 0)
        if G is None or not np.isfinite(G).all():
            raise ValueError(f"frame {i}: the points do not determine a homography (collinear or coincident points?)")
        out[i] = G
    return out


def intrinsics_from_images(x0, frames, rotations, skew: float = 0.0) -> np.ndarray:
    """K from the pixels ``x0`` (N, 2) of frame 0 and ``frames`` (k, N, 2) seen after rotations ``M_k``.

    :func:`frame_homographies` then :func:`intrinsics_from_rotations`.
    """
    return intrinsics_from_rotations(frame_homographies(x0, frames), rotations, skew)


def rotation_reprojection(K, x0, rotations) -> np.ndarray:
    """(k, N, 2) pixels ``pi(K M_k K^-1 [x0; 1])``: where frame-0 pixels x0 (N, 2) go under the rotations M_k."""
    m0 = np.column_stack([x0, np.ones(len(x0))]) @ np.linalg.inv(K).T
    p = np.einsum("kab,nb->kna", K @ np.asarray(rotations, float), m0)
    return p[..., :2] / p[..., 2:]


def _k_vector(K):
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


def refine_intrinsics(K0, x0, frames, rotations, skew: float = 0.0):
    """Maximum-likelihood K from frames seen after known rotations: ``(K, C)``.

    Minimises the reprojection error of every frame, frame 0 included, over the
    four intrinsics and the N true frame-0 pixels (2N nuisance unknowns):

        sum_i |x0_i - p_i|^2 + sum_k sum_i |x_ki - pi(K M_k K^-1 [p_i; 1])|^2,

    from ``K0`` (the linear estimate of :func:`intrinsics_from_images`), with
    scipy's Levenberg-Marquardt. Under independent Gaussian pixel noise of
    standard deviation sigma, the estimate's first-order covariance is
    ``sigma^2 C`` with ``C`` (4, 4) the (fx, fy, cx, cy) block of
    ``(J^T J)^-1`` at the solution (docs/math.md §Self-calibration from
    commanded rotations).
    """
    K0 = as_matrix(K0, (3, 3), "K0")
    x0 = as_points(x0, 2, "x0", min_count=4)
    F = np.asarray(frames, float)
    M = np.asarray(rotations, float)
    if F.ndim != 3 or F.shape[1:] != x0.shape or M.shape != (len(F), 3, 3):
        raise ValueError(f"frames must be (k, {len(x0)}, 2) and rotations (k, 3, 3), got {F.shape} and {M.shape}")
    if not (np.isfinite(F).all() and np.isfinite(M).all()):
        raise ValueError("frames and rotations must be finite")
    E0, E = _basis(float(skew))
    n = len(x0)
    scale = max(float(K0[0, 0]), 1.0)  # unknowns in units of the focal length: a well-scaled problem

    def residuals(z):
        K = E0 + np.tensordot(z[:4] * scale, E, axes=1)
        p = z[4:].reshape(n, 2) * scale
        return np.concatenate([(x0 - p).ravel(), (F - rotation_reprojection(K, p, M)).ravel()])

    z0 = np.concatenate([_k_vector(K0), x0.ravel()]) / scale
    sol = least_squares(residuals, z0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    if not np.all(np.isfinite(sol.x)):
        raise ValueError("the reprojection refinement diverged")
    K = E0 + np.tensordot(sol.x[:4] * scale, E, axes=1)
    J = sol.jac / scale  # d residual / d unknown in pixels
    C = np.linalg.pinv(J.T @ J)[:4, :4]
    return K, C


def depths_from_translation(K, x0, x1, b) -> np.ndarray:
    """(N,) depths Z_i in camera 0 of points seen at ``x0`` then at ``x1`` after the camera moved by ``b``.

    The camera translates by ``b`` (3,) in its own frame without rotating, so
    ``X_1 = X_0 - b`` and ``m_1 (Z - b_z) = Z m_0 - b``: per point, two
    equations ``Z (m_1 - m_0) = b_z m_1 - b_xy`` in the one unknown Z, solved by
    least squares. Raises ValueError for a zero translation or a point
    without parallax.
    """
    K = as_matrix(K, (3, 3), "K")
    x0 = as_points(x0, 2, "x0")
    x1 = as_points(x1, 2, "x1")
    if x1.shape != x0.shape:
        raise ValueError(f"x1 must be {x0.shape} like x0, got {x1.shape}")
    b = as_matrix(b, (3,), "b")
    if not np.linalg.norm(b) > 0:
        raise ValueError("b must be a non-zero translation: a point's depth needs parallax")
    Kinv = np.linalg.inv(K)
    m0 = (np.column_stack([x0, np.ones(len(x0))]) @ Kinv.T)[:, :2]
    m1 = (np.column_stack([x1, np.ones(len(x1))]) @ Kinv.T)[:, :2]
    a = m1 - m0
    rhs = b[2] * m1 - b[:2]
    den = np.sum(a * a, axis=1)
    if not np.all(den > 1e-24):
        raise ValueError("a point did not move in the image: no parallax, its depth is not observable")
    return np.sum(a * rhs, axis=1) / den


def plane_from_points(P) -> tuple[np.ndarray, float]:
    """``(n, d)`` with ``n^T X = d`` and ``d > 0`` for (N >= 3, 3) points X in a camera frame (least squares)."""
    P = as_points(P, 3, "P", min_count=3)
    c = P.mean(axis=0)
    _, sv, vt = np.linalg.svd(P - c)
    if not sv[1] > 1e-12 * max(sv[0], 1e-300):
        raise ValueError("the points are collinear: they do not fix a plane")
    n = vt[2]
    d = float(n @ c)
    return (n, d) if d > 0 else (-n, -d)


def desired_plane_distance(K, d_current: float, x_star, x) -> float:
    """d* from the current plane distance ``d_current`` and the plane points' pixels in both images.

    With ``H = R + t n*^T`` the normalised Euclidean homography from the
    desired to the current view (``t = b/d*``), the current plane distance is
    ``d = d* + (R n*)^T b = d* det H``: ``d* = d / det H``.
    """
    if not (np.isfinite(d_current) and d_current > 0):
        raise ValueError(f"d_current must be a positive distance, got {d_current!r}")
    x_star = as_points(x_star, 2, "x_star", min_count=4)
    x = as_points(x, 2, "x", min_count=4)
    G, _ = cv2.findHomography(x_star, x, 0)
    if G is None or not np.isfinite(G).all():
        raise ValueError("the plane points do not determine a homography (collinear or coincident points?)")
    _, H0 = normalise_collineation(G, K, x_star, x)
    det = float(np.linalg.det(H0))
    if not det > 0:
        raise ValueError(f"the normalised homography has det {det:.3g} <= 0: the plane is not in front of both views")
    return float(d_current) / det


def plane_normal_candidates(K, x, x_star) -> np.ndarray:
    """(m, 3) unit normals, in the current camera, of the plane seen at pixels ``x`` now and ``x_star`` in the desired view.

    The plane-induced homography ``x_star ~ G x`` (OpenCV's least-squares
    fit) is ``K (R + t n^T / d) K^-1`` with ``n`` the plane's normal in the
    current camera (Malis & Vargas 2007, as implemented by OpenCV's
    ``decomposeHomographyMat``). The decomposition has up to four solutions,
    two of them the other two with ``(t, n)`` negated. Signed so that the
    rays ``m = K^-1 [x; 1]`` have ``sum n^T m > 0``, a normal is kept when the
    points are in front of the plane's side in both views: ``n^T m > 0`` for
    every ray now and ``(R n)^T m* > 0`` in the desired view (a point at depth
    Z has ``n^T m = d / Z``). When none passes (a plane through a camera
    centre), all are returned. Up to sign each normal appears once. Raises ValueError when no homography fits.
    """
    K = as_matrix(K, (3, 3), "K")
    x = as_points(x, 2, "x", min_count=4)
    x_star = as_points(x_star, 2, "x_star", min_count=4)
    if x_star.shape != x.shape:
        raise ValueError(f"x_star must be {x.shape} like x, got {x_star.shape}")
    G, _ = cv2.findHomography(x, x_star, 0)
    if G is None or not np.isfinite(G).all() or not abs(np.linalg.det(G)) > 1e-12 * np.linalg.norm(G) ** 3:
        raise ValueError("the plane points do not determine a homography (collinear or coincident points?)")
    _, rotations, _, normals = cv2.decomposeHomographyMat(G, K)
    Kinv = np.linalg.inv(K)
    m = np.column_stack([x, np.ones(len(x))]) @ Kinv.T
    m_star = np.column_stack([x_star, np.ones(len(x_star))]) @ Kinv.T
    kept, every = [], []
    for R, n in zip(rotations, normals):
        n = np.asarray(n, float).ravel()
        n = n / np.linalg.norm(n)
        c = m @ n
        sign = 1.0 if c.sum() >= 0 else -1.0
        n, c = sign * n, sign * c
        c_star = m_star @ (np.asarray(R, float) @ n)  # the normal in the desired camera: R n
        if not any(abs(float(n @ u)) > 1 - 1e-9 for u in every):
            every.append(n)  # the same normal up to sign once
        if np.all(c > 0) and np.all(c_star > 0) and not any(abs(float(n @ u)) > 1 - 1e-9 for u in kept):
            kept.append(n)
    return np.array(kept if kept else every)


def translation_along_plane(normals, lateral_weight: float = 0.1) -> np.ndarray:
    """Unit translation ``b`` (3,) most nearly parallel to the plane(s) of ``normals`` (m, 3), preferably lateral.

    ``b`` minimises ``sum_j (n_j^T b)^2 + w b_z^2`` over unit vectors (``w`` =
    ``lateral_weight``): the eigenvector of the smallest eigenvalue of
    ``sum_j n_j n_j^T + w e_z e_z^T``. A move along the plane keeps the
    camera's distance to it (``d`` changes by ``-n^T b``); the ``b_z`` term
    prefers the image-plane directions, whose parallax is largest. With one
    normal this is the lateral direction along the plane, ``e_z x n``
    normalised; with two candidates (the decomposition's ambiguity), nearly
    their common direction ``n_1 x n_2``. A fronto-parallel plane leaves every
    lateral direction: the x axis is returned. The sign is the caller's.
    """
    N = np.asarray(normals, float)
    if N.ndim != 2 or N.shape[1] != 3 or len(N) == 0 or not np.isfinite(N).all():
        raise ValueError(f"normals must be a finite (m >= 1, 3) array, got shape {np.shape(normals)}")
    if not (np.isfinite(lateral_weight) and lateral_weight > 0):
        raise ValueError(f"lateral_weight must be > 0, got {lateral_weight!r}")
    A = N.T @ N
    A[2, 2] += lateral_weight
    w, V = np.linalg.eigh(A)
    if w[1] - w[0] <= 1e-9 * w[2]:
        return np.array([1.0, 0.0, 0.0])  # no preferred direction among the lateral ones
    b = V[:, 0]
    return b / np.linalg.norm(b)
