"""Homography decomposition, disambiguation, and the epipole from parallax.

``H0 = R0 + t0 n*^T`` with ``t0 = b0/d*`` (docs/math.md §Proposition 3). OpenCV's
``decomposeHomographyMat(G, K)`` uses exactly this convention and returns four
solutions. Two are removed by the visibility filter, which must be given
``K^-1``-normalised points. The last ambiguity is removed by the parallax of
off-plane points when there are some: the true epipole ``e0 ∝ K t0`` is the
point where the lines through ``x_j(0)`` and ``G0 x*_j`` meet. With plane points
only, the ambiguity is genuine and a normal hint decides.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from vs_env.geometry.homography import conditioning_transforms
from vs_env.geometry.projective import homogeneous
from vs_env.geometry.se3 import project_to_so3

#: The parallax test decides between the two decompositions only when the loser's
#: collinearity residual is this many times the winner's (exact data: ~1e10 times; on the
#: nearly planar nonplanar9 with 0.1-0.5 px noise, wrong choices won by factors of 2 to 10).
PARALLAX_DECISIVE = 20.0

#: OpenCV's solutions are used when they reproduce H and are rotations to this relative
#: accuracy (on the benchmark suites they do to 5e-13 at worst); otherwise the SVD method's
#: are, if better.
DECOMPOSITION_RTOL = 1e-10

__all__ = [
    "Decomposition",
    "accurate_decompositions",
    "check_decompositions",
    "decompose_collineation",
    "choose_decompositions",
    "choose_lines_only_decompositions",
    "decompose_with_normals",
    "svd_decompositions",
    "svd_decompositions_batch",
    "epipole_from_parallax",
    "epipoles_from_parallax",
    "parallax_transfer",
    "parallax_coefficients",
    "parallax_coefficients_batch",
    "parallax_coefficients_rays",
]


@dataclass(frozen=True)
class Decomposition:
    """One solution ``H = R + t n^T``: R = R0 (pose of F* in F), t = b0/d*, n = n* (in F*)."""

    R: np.ndarray
    t: np.ndarray
    n: np.ndarray
    visibility_fallback: bool = False


def epipoles_from_parallax(G0, x_star_off, x_off):
    """Epipoles of a batch from the parallax of off-plane points: ``(e, spread)``.

    For an off-plane point j, ``x_j(0)``, ``G0 x*_j`` and ``e0`` are collinear (Mezouar &
    Chaumette, eq. (28)), so e0 is the common point of the lines ``x_j × G0 x*_j``: the
    null vector of their stack, in Hartley-conditioned coordinates. G0 (B, 3, 3), the points
    (B, n, 2) with n >= 2, every one with parallax (the caller drops the others). Returns e
    (B, 3) with unit norm and ``spread = sigma_2/sigma_1`` of the stack (1 for n = 2): the
    lines coincide, and e is undetermined, below 1e-10.
    """
    h = homogeneous(x_star_off) @ np.swapaxes(G0, 1, 2)
    transferred = h[..., :2] / h[..., 2:3]
    T = conditioning_transforms(np.concatenate([x_off, transferred], axis=1))
    a = homogeneous(x_off) @ np.swapaxes(T, 1, 2)
    b = h @ np.swapaxes(T, 1, 2)
    lines = np.cross(a, b)
    lines /= np.linalg.norm(lines, axis=2, keepdims=True)
    _, sv, Vt = np.linalg.svd(lines)
    spread = sv[:, 1] / sv[:, 0] if lines.shape[1] >= 3 else np.ones(len(lines))
    e = np.linalg.solve(T, Vt[:, -1][..., None])[..., 0]
    return e / np.linalg.norm(e, axis=1, keepdims=True), spread


def parallax_transfer(G0, x_star_off, x_off) -> np.ndarray:
    """(B, n) pixel distance between ``x_j(0)`` and the transfer ``G0 x*_j``: an off-plane point's parallax."""
    h = homogeneous(x_star_off) @ np.swapaxes(G0, 1, 2)
    return np.linalg.norm(h[..., :2] / h[..., 2:3] - x_off, axis=-1)


def epipole_from_parallax(G0, x_star_off, x_off, min_parallax_px: float = 1e-6):
    """Epipole e0 (homogeneous, unit norm) in the current image, or None (:func:`epipoles_from_parallax` at B = 1).

    Needs two off-plane points with parallax (more than ``min_parallax_px``); returns None
    otherwise (no translation, or every point on the plane), or when every parallax line
    coincides.
    """
    x_star_off = np.asarray(x_star_off, float).reshape(-1, 2)
    x_off = np.asarray(x_off, float).reshape(-1, 2)
    if len(x_off) < 2:
        return None
    G0 = np.asarray(G0, float)[None]
    keep = parallax_transfer(G0, x_star_off[None], x_off[None])[0] > min_parallax_px
    if keep.sum() < 2:
        return None
    e, spread = epipoles_from_parallax(G0, x_star_off[keep][None], x_off[keep][None])
    return None if spread[0] < 1e-10 else e[0]


def parallax_coefficients_rays(transferred, e0, x) -> np.ndarray:
    """(B, n) tau_i with ``alpha_i x_i = transferred_i + tau_i e0`` for rays (B, n, 3) (pixels made homogeneous, or sphere points).

    ``tau = -(a . c)/(c . c)`` with ``a = transferred × x`` and ``c = e0 × x``: the
    least-squares solution of ``a + tau c = 0`` (docs/math.md §Image trajectories of points).
    The paper's ``sign(-a_1/c_1) |a|/|c|`` reads the sign off the first component only and
    flips for points on the epipole's image row; this form does not. Points whose ray is
    the epipole's (c = 0) carry no parallax and get tau = 0.
    """
    a = np.cross(transferred, x)
    c = np.cross(np.asarray(e0, float)[:, None, :], x)
    cc = np.einsum("bij,bij->bi", c, c)
    return np.where(cc > 1e-300, -np.einsum("bij,bij->bi", a, c) / np.where(cc > 1e-300, cc, 1.0), 0.0)


def parallax_coefficients_batch(G0, e0, x_star, x) -> np.ndarray:
    """(B, n) tau_i such that ``alpha_i x_i(0) = G0 x*_i + tau_i e0`` for pixels (:func:`parallax_coefficients_rays`).

    Points of the plane get tau = 0 up to noise.
    """
    xs, xc = homogeneous(x_star), homogeneous(x)
    return parallax_coefficients_rays(xs @ np.swapaxes(G0, 1, 2), e0, xc)


def parallax_coefficients(G0, e0, x_star, x) -> np.ndarray:
    """tau_i of one image pair (:func:`parallax_coefficients_batch` at B = 1)."""
    return parallax_coefficients_batch(np.asarray(G0, float)[None], np.asarray(e0, float)[None],
                                       np.asarray(x_star, float).reshape(1, -1, 2), np.asarray(x, float).reshape(1, -1, 2))[0]


def svd_decompositions_batch(H):
    """The four ``H = R + t n^T`` of B normalised H by the SVD method: R (B, 4, 3, 3), t, n (B, 4, 3), gap (B,).

    Ma, Soatto, Kosecka & Sastry, *An Invitation to 3-D Vision*, Alg. 5.2: with
    ``H^T H = V diag(s1^2, 1, s3^2) V^T``,
    ``u_{1,2} = (sqrt(1 - s3^2) v1 +- sqrt(s1^2 - 1) v3) / sqrt(s1^2 - s3^2)``,
    ``R = [H v2, H u, (H v2) x (H u)] [v2, u, v2 x u]^T``, ``n = v2 x u``,
    ``t = (H - R) n``, and the opposites (t, n) -> (-t, -n). ``gap = s1^2 - s3^2`` is zero
    for a rotation, where n is unobservable (the solutions are then meaningless).
    """
    H = np.asarray(H, float)
    w, V = np.linalg.eigh(np.swapaxes(H, 1, 2) @ H)  # ascending: s3^2, 1, s1^2
    s3, s1 = w[:, 0], w[:, 2]
    gap = s1 - s3
    v1, v2, v3 = V[:, :, 2], V[:, :, 1], V[:, :, 0]
    a = np.sqrt(np.maximum(1.0 - s3, 0.0))[:, None]
    b = np.sqrt(np.maximum(s1 - 1.0, 0.0))[:, None]
    root = np.sqrt(np.where(gap > 0, gap, 1.0))[:, None]
    Hv2 = np.einsum("bij,bj->bi", H, v2)
    Rs, ts, ns = [], [], []
    for sign in (1.0, -1.0):
        u = (a * v1 + sign * b * v3) / root
        Hu = np.einsum("bij,bj->bi", H, u)
        n = np.cross(v2, u)
        R = np.stack([Hv2, Hu, np.cross(Hv2, Hu)], axis=2) @ np.swapaxes(np.stack([v2, u, n], axis=2), 1, 2)
        t = np.einsum("bij,bj->bi", H - R, n)
        Rs += [R, R]
        ts += [t, -t]
        ns += [n, -n]
    return np.stack(Rs, 1), np.stack(ts, 1), np.stack(ns, 1), gap


def svd_decompositions(H):
    """The four ``H = R + t n^T`` of one normalised H (:func:`svd_decompositions_batch` at B = 1), or None for a rotation.

    Used where OpenCV's threshold treats a small translation as none; it stays accurate
    there because the eigenvectors of ``H^T H`` are separated by gaps of order |t|.
    """
    R, t, n, gap = svd_decompositions_batch(np.asarray(H, float)[None])
    if gap[0] < 1e-12:
        return None
    return [Decomposition(R[0, k], t[0, k], n[0, k]) for k in range(4)]


def accurate_decompositions(H, sols):
    """OpenCV's four solutions of ``H = R + t n^T``, or the SVD method's where those are inaccurate.

    OpenCV's analytic formulas reproduce H to ~1e-15 almost always, but can leave R off
    SO(3) by 1e-8 or return NaN for a valid H (seen with R0 = I and t0 parallel to the
    image plane). Past ``DECOMPOSITION_RTOL`` the SVD method's solutions
    (:func:`svd_decompositions`) replace them when they are better.
    """
    if _decomposition_error(H, sols) <= DECOMPOSITION_RTOL:
        return sols
    svd_sols = svd_decompositions(H)
    if svd_sols is not None and _decomposition_error(H, svd_sols) < _decomposition_error(H, sols):
        return svd_sols
    return sols


def check_decompositions(H, sols) -> None:
    """ValueError unless the solutions reproduce H with rotations R to ``DECOMPOSITION_RTOL``.

    Every H at exact scale has an exact decomposition, but a badly conditioned one (from
    images that no rigid motion of a plane relates, e.g. noise of the order of the focal
    length) loses it in rounding; a path built on an R off SO(3) would not end at the
    desired image.
    """
    err = _decomposition_error(H, sols)
    if err > DECOMPOSITION_RTOL:
        sv = np.linalg.svd(H, compute_uv=False)
        raise ValueError(
            f"the collineation has no accurate decomposition H = R + t n^T (relative error {err:.2g}; singular "
            f"values of H {sv[0]:.3g}, {sv[1]:.3g}, {sv[2]:.3g}): the images are not those of a plane moved "
            "rigidly (wrong correspondences, or noise comparable to the focal length?)"
        )


def _decomposition_error(H, sols) -> float:
    """Worst of ``|R^T R - I|`` and ``|R + t n^T - H| / |H|`` over the solutions (inf for NaN): :func:`decomposition_errors` at B = 1."""
    R4 = np.array([c.R for c in sols], float)[None]
    t4 = np.array([c.t for c in sols], float)[None]
    n4 = np.array([c.n for c in sols], float)[None]
    return float(decomposition_errors(np.asarray(H, float)[None], R4, t4, n4)[0])


def _collinearity_residual(e, G0, x_star_off, x_off) -> float:
    """Sum of |det[x_j, G0 x*_j, e]| with unit vectors: zero for the true epipole."""
    a = homogeneous(x_off)
    b = homogeneous(x_star_off) @ G0.T
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    e = e / np.linalg.norm(e)
    return float(np.abs(np.cross(a, b) @ e).sum())


def decompose_collineation(
    G0,
    K,
    x_star_plane,
    x_plane,
    x_star_off=None,
    x_off=None,
    normal_hint=(0.0, 0.0, 1.0),
):
    """The decomposition of a normalised G0 that fits the images.

    Steps (docs/math.md §Proposition 3):

    1. ``cv2.decomposeHomographyMat(G0, K)``: four solutions.
    2. ``cv2.filterHomographyDecompByVisibleRefpoints`` with K^-1-normalised
       plane points keeps the one or two with every point in front of both
       cameras (it always keeps the true one).
    3. With off-plane points, the parallax test: keep the solution whose
       epipole ``K t`` best makes every ``x_j(0)``, ``G0 x*_j`` and the epipole
       collinear, if it wins by ``PARALLAX_DECISIVE``.
    4. Otherwise (no off-plane points, or an undecided test) the ambiguity is genuine; keep the solution whose normal n* is
       closest to ``normal_hint`` (default: the optical axis of the desired
       camera, which usually faces the target).

    Returns ``(chosen, candidates)``: the chosen :class:`Decomposition` and the
    list of those the visibility filter kept. If the filter keeps none (a
    wrong K-hat can put a few plane points behind a camera for every
    solution), the solutions with the fewest violations are kept and the
    chosen one has ``visibility_fallback = True``. Near a pure rotation OpenCV returns
    a single solution with R = H and t = n = 0; its four are then recomputed by the
    SVD method (:func:`svd_decompositions`), and for an exact rotation
    ``R = polar(H)``, t = 0 and n = ``normal_hint`` (unobservable).
    """
    G0 = np.asarray(G0, float)
    K = np.asarray(K, float)
    Kinv = np.linalg.inv(K)
    _, Rs, ts, ns = cv2.decomposeHomographyMat(G0, K)
    sols = [Decomposition(np.asarray(R, float), np.asarray(t, float).ravel(), np.asarray(n, float).ravel()) for R, t, n in zip(Rs, ts, ns)]
    m_star = (homogeneous(np.asarray(x_star_plane, float)) @ Kinv.T)[:, :2]
    m = (homogeneous(np.asarray(x_plane, float)) @ Kinv.T)[:, :2]
    H = Kinv @ G0 @ K
    if len(sols) == 1:
        # OpenCV's "rotation" branch: when H is within its threshold of a rotation it returns
        # R = H (not orthonormal), t = 0 and n = 0, dropping a small translation.
        sols = svd_decompositions(H)
        if sols is None:  # an exact rotation: n is unobservable, take the hint
            hint = np.asarray(normal_hint, float)
            d = Decomposition(project_to_so3(H), np.zeros(3), hint / np.linalg.norm(hint))
            return d, [d]
    else:
        sols = accurate_decompositions(H, sols)
    check_decompositions(H, sols)
    Rs, ns = [c.R for c in sols], [c.n.reshape(3, 1) for c in sols]
    keep = cv2.filterHomographyDecompByVisibleRefpoints(
        Rs,
        ns,
        m_star.reshape(-1, 1, 2).astype(np.float32),  # OpenCV requires CV_32FC2; a sign test
        m.reshape(-1, 1, 2).astype(np.float32),
    )
    visibility_fallback = keep is None or len(keep) == 0
    if visibility_fallback:
        # Under a wrong K-hat the estimated plane can put a few points behind a camera for every
        # solution. The end points of the plan stay exact whatever solution is used, so degrade
        # gracefully: keep the solutions that violate visibility for the fewest points.
        mh_star, mh = homogeneous(m_star), homogeneous(m)
        bad = [int(np.sum(mh_star @ s.n <= 0) + np.sum(mh @ (s.R @ s.n) <= 0)) for s in sols]
        keep = [i for i, b in enumerate(bad) if b == min(bad)]
    cands = [sols[int(i)] for i in np.asarray(keep).ravel()]
    if visibility_fallback:
        cands = [replace(c, visibility_fallback=True) for c in cands]
    if len(cands) == 1:
        return cands[0], cands
    # With no translation the candidates differ only by the arbitrary normal.
    if max(np.linalg.norm(c.t) for c in cands) < 1e-12:
        return cands[0], cands
    hint = np.asarray(normal_hint, float)
    hint = hint / np.linalg.norm(hint)
    if x_star_off is not None and len(x_star_off) >= 1:
        res = np.array([_collinearity_residual(K @ c.t, G0, np.asarray(x_star_off, float), np.asarray(x_off, float)) for c in cands])
        best = int(np.argmin(res))
        # Noisy images of a small parallax can make the test a coin toss: trust it only when
        # it is decisive, otherwise fall back to the normal hint.
        if np.sort(res)[1] > PARALLAX_DECISIVE * res[best]:
            return cands[best], cands
    return cands[int(np.argmax([c.n @ hint for c in cands]))], cands


# -- the batched choice (the batched planner's twin of decompose_collineation) ---------------------
#
# The scalar planner decomposes with OpenCV (the project's library for it); the batch uses the SVD
# method above over B and the same choice rules. Rows the two could decide differently (an exact
# rotation, a choice within rounding of a threshold, an OpenCV decomposition that loses digits) are
# flagged ``defer`` for the scalar planner.

#: Rows whose OpenCV decomposition (in the scalar planner) would be accurate to less than
#: this are left to the scalar planner (see opencv_decomposition_error).
OPENCV_ERROR_GUARD = 1e-11
#: Rows whose parallax residual ratio or normal-hint margin lie this close to the scalar
#: planner's decision boundaries are left to it, so that rounding never flips a choice.
DECISION_GUARD = 1e-6


def opencv_decomposition_error(H, R4, t4, n4):
    """``max |R^T R - I|`` (and the distance to the nearest accurate solution) of the solutions OpenCV would return.

    ``cv2.decomposeHomographyMat`` is the analytic method of Malis & Vargas (INRIA RR-6303,
    2007), which builds n* from the minors of ``S = H^T H - I`` (on the row or column of the
    largest |S_ii|) and ``R = H (I - (2/v) t_e n^T)``. In some configurations it loses
    several digits, and the scalar plan carries that error along its path. Recomputing its
    formulas measures the loss. H (B, 3, 3) normalised, (R4, t4, n4) the accurate solutions;
    returns (B,), inf where the formulas give NaN.
    """
    S = np.swapaxes(H, 1, 2) @ H - np.eye(3)
    others = ((1, 2), (0, 2), (0, 1))

    def neg_minor(i, j):
        (r1, r2), (c1, c2) = others[i], others[j]
        return S[:, r1, c2] * S[:, r2, c1] - S[:, r1, c1] * S[:, r2, c2]

    with np.errstate(invalid="ignore", divide="ignore"):
        M00, M11, M22 = neg_minor(0, 0), neg_minor(1, 1), neg_minor(2, 2)
        r00, r11, r22 = np.sqrt(M00), np.sqrt(M11), np.sqrt(M22)
        e12 = np.where(neg_minor(1, 2) >= 0, 1.0, -1.0)
        e02 = np.where(neg_minor(0, 2) >= 0, 1.0, -1.0)
        e01 = np.where(neg_minor(0, 1) >= 0, 1.0, -1.0)
        k = np.argmax(np.abs(np.diagonal(S, axis1=1, axis2=2)), axis=1)
        S01, S02, S12 = S[:, 0, 1], S[:, 0, 2], S[:, 1, 2]
        # The two normals before normalisation, on the largest diagonal entry (one column per case).
        na_cases = np.stack([
            np.stack([S[:, 0, 0], S01 + r22, S02 + e12 * r11], 1),
            np.stack([S01 + r22, S[:, 1, 1], S12 - e02 * r00], 1),
            np.stack([S02 + e01 * r11, S12 + r00, S[:, 2, 2]], 1)], 1)
        nb_cases = np.stack([
            np.stack([S[:, 0, 0], S01 - r22, S02 - e12 * r11], 1),
            np.stack([S01 - r22, S[:, 1, 1], S12 + e02 * r00], 1),
            np.stack([S02 - e01 * r11, S12 - r00, S[:, 2, 2]], 1)], 1)
        rows = np.arange(len(H))
        na, nb = na_cases[rows, k], nb_cases[rows, k]
        na = na / np.linalg.norm(na, axis=1, keepdims=True)
        nb = nb / np.linalg.norm(nb, axis=1, keepdims=True)
        trS = np.trace(S, axis1=1, axis2=2)
        v = 2.0 * np.sqrt(1.0 + trS - M00 - M11 - M22)
        eps = np.where(S[rows, k, k] >= 0, 1.0, -1.0)[:, None]
        r = np.sqrt(2.0 + trS + v)[:, None]
        n_t = np.sqrt(2.0 + trS - v)[:, None]
        worst = np.zeros(len(H))
        for te, n in ((0.5 * n_t * (eps * r * nb - n_t * na), na), (0.5 * n_t * (eps * r * na - n_t * nb), nb)):
            R = H @ (np.eye(3) - (2.0 / v)[:, None, None] * te[:, :, None] * n[:, None, :])
            R = R * np.sign(np.linalg.det(R))[:, None, None]
            t = np.einsum("bij,bj->bi", R, te)
            dist = (np.abs(R[:, None] - R4).max(axis=(2, 3)) + np.abs(t[:, None] - t4).max(axis=2)
                    + np.abs(n[:, None] - n4).max(axis=2))
            worst = np.maximum(worst, np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2)))
            worst = np.maximum(worst, dist.min(axis=1))
    return np.where(np.isfinite(worst), worst, np.inf)


def _opencv_guard(H, R4, t4, n4, measure):
    """(cv_err, rotation-branch proximity): OpenCV's rotation branch (max |S| < 0.001) hands the scalar planner the SVD method."""
    S = np.abs(np.swapaxes(H, 1, 2) @ H - np.eye(3)).max(axis=(1, 2))
    cv_err = np.where(S >= 1e-3, opencv_decomposition_error(H, R4, t4, n4), 0.0) if measure else np.zeros(len(H))
    return cv_err, S


def choose_decompositions(H, G0, K, m_star, m, x_star_off, x_off, hint, measure_opencv=True, rtol=None):
    """Batched :func:`decompose_collineation`: ``(R0, t0, n*, defer, cv_err)`` per row, (B, 3, 3), (B, 3) x 2, (B,) x 2.

    H (B, 3, 3) normalised, G0 = K H K^-1, m_star/m (B, n, 3) K^-1-normalised plane points,
    x_star_off/x_off (B, k, 2) off-plane pixels (k may be 0), hint (3,) unit, or (B, 3) unit: one
    normal hint per row (PBVS hints each sub-env with its previous normal). The four SVD
    solutions (:func:`svd_decompositions_batch`); the visibility filter of
    ``cv2.filterHomographyDecompByVisibleRefpoints`` (``n^T m* > 0`` and ``(R n)^T m > 0``,
    points rounded to float32 as the scalar planner hands them to OpenCV), else the fewest
    violations; the parallax test when decisive (``PARALLAX_DECISIVE``); the normal hint.
    With ``rtol``, rows whose four solutions miss H or SO(3) by more than ``rtol``
    (:func:`decomposition_errors`) are flagged ``defer`` too.
    """
    R, t, n, gap = svd_decompositions_batch(H)
    # An exact rotation (n unobservable) or a vanishing translation: the scalar planner's
    # special cases pick a candidate by its order, which is OpenCV's.
    defer = (gap < 1e-9) | (np.linalg.norm(t, axis=2).max(axis=1) < 1e-9)
    ms = m_star[..., :2].astype(np.float32).astype(float)
    m0 = m[..., :2].astype(np.float32).astype(float)
    Rn = np.einsum("bkij,bkj->bki", R, n)
    d_prev = np.einsum("bnj,bkj->bkn", ms, n[..., :2]) + n[..., 2:3]
    d_curr = np.einsum("bnj,bkj->bkn", m0, Rn[..., :2]) + Rn[..., 2:3]
    defer |= (np.abs(d_prev) < 1e-9).any(axis=(1, 2)) | (np.abs(d_curr) < 1e-9).any(axis=(1, 2))
    visible = (d_prev > 0).all(axis=2) & (d_curr > 0).all(axis=2)  # (B, 4)
    bad = (np.einsum("bnj,bkj->bkn", m_star, n) <= 0).sum(axis=2) + (np.einsum("bnj,bkj->bkn", m, Rn) <= 0).sum(axis=2)
    cand = np.where(~visible.any(axis=1)[:, None], bad == bad.min(axis=1, keepdims=True), visible)
    hint_dot = np.where(cand, _hint_dots(n, hint), -np.inf)
    choice = hint_dot.argmax(axis=1)
    srt = np.sort(hint_dot, axis=1)
    tie = (cand.sum(axis=1) > 1) & (np.abs(srt[:, -1] - srt[:, -2]) < DECISION_GUARD)
    if x_off.shape[1]:
        e = np.einsum("bij,bkj->bki", K, t)
        e = e / np.linalg.norm(e, axis=2, keepdims=True)
        a = homogeneous(x_off)
        bb = homogeneous(x_star_off) @ np.swapaxes(G0, 1, 2)
        a = a / np.linalg.norm(a, axis=2, keepdims=True)
        bb = bb / np.linalg.norm(bb, axis=2, keepdims=True)
        res = np.where(cand, np.abs(np.einsum("bnj,bkj->bkn", np.cross(a, bb), e)).sum(axis=2), np.inf)
        rs = np.sort(res, axis=1)
        multi = cand.sum(axis=1) > 1
        decisive = multi & (rs[:, 1] > PARALLAX_DECISIVE * rs[:, 0])
        # Within rounding of the decision threshold the scalar planner decides.
        defer |= multi & (np.abs(rs[:, 1] - PARALLAX_DECISIVE * rs[:, 0]) <= DECISION_GUARD * rs[:, 1])
        choice = np.where(decisive, res.argmin(axis=1), choice)
        tie &= ~decisive
    cv_err, _ = _opencv_guard(H, R, t, n, measure_opencv)
    defer |= tie | (cv_err > OPENCV_ERROR_GUARD)
    if rtol is not None:
        defer |= decomposition_errors(H, R, t, n) > rtol
    rows = np.arange(len(H))
    return R[rows, choice], t[rows, choice], n[rows, choice], defer, cv_err


def choose_lines_only_decompositions(H, hint, measure_opencv=True):
    """Lines only (no plane point to test visibility): the solution with n* closest to the hint; as :func:`choose_decompositions`."""
    R, t, n, gap = svd_decompositions_batch(H)
    dots = _hint_dots(n, hint)
    srt = np.sort(dots, axis=1)
    cv_err, S = _opencv_guard(H, R, t, n, measure_opencv)
    # OpenCV's rotation branch gives the scalar planner R = H, t = n = 0 near S = 0.001: left to it.
    defer = (gap < 1e-9) | (S < 2e-3) | (np.abs(srt[:, -1] - srt[:, -2]) < DECISION_GUARD) | (cv_err > OPENCV_ERROR_GUARD)
    k = dots.argmax(axis=1)
    rows = np.arange(len(H))
    return R[rows, k], t[rows, k], n[rows, k], defer, cv_err


def _hint_dots(n, hint):
    """(B, 4) ``n_k . hint`` for the candidates n (B, 4, 3) and one hint (3,) or one per row (B, 3)."""
    hint = np.asarray(hint, float)
    return n @ hint if hint.ndim == 1 else np.einsum("bkj,bj->bk", n, hint)


def decompose_with_normals(H, n_star):
    """``(R, t, n*)`` of B homographies ``H = R + t n*^T`` with known plane normals n* (B, 3) (in F*).

    Every vector u orthogonal to n* satisfies ``H u = R u``, so two of them fix R
    (completed by their cross product and projected onto SO(3)), and then
    ``t = H n* - R n*``. Exact when n* is the true normal; PBVS uses it with the previous
    step's normal where the general decomposition is ill-posed (H close to a rotation, where
    n* is not observable and barely matters).
    """
    H = np.asarray(H, float)
    n = np.asarray(n_star, float)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    helper = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u1 = np.cross(n, helper)
    u1 = u1 / np.linalg.norm(u1, axis=1, keepdims=True)
    u2 = np.cross(n, u1)
    a1, a2 = np.einsum("bij,bj->bi", H, u1), np.einsum("bij,bj->bi", H, u2)
    R = project_to_so3(np.stack([a1, a2, np.cross(a1, a2)], axis=2) @ np.stack([u1, u2, n], axis=1))
    return R, np.einsum("bij,bj->bi", H, n) - np.einsum("bij,bj->bi", R, n), n


def decomposition_errors(H, R4, t4, n4):
    """(B,) worst ``|R^T R - I|`` and ``|R + t n^T - H| / |H|`` over the solutions (R4 (B, k, 3, 3), t4, n4 (B, k, 3))."""
    orth = np.abs(np.swapaxes(R4, 2, 3) @ R4 - np.eye(3)).max(axis=(1, 2, 3))
    fit = np.abs(R4 + t4[..., :, None] * n4[..., None, :] - H[:, None]).max(axis=(1, 2, 3)) / np.abs(H).max(axis=(1, 2))
    err = np.maximum(orth, fit)
    return np.where(np.isfinite(err), err, np.inf)
