"""Position-based visual servoing on the pose decomposed from the homography.

At every step the collineation ``x ∝ G x*`` of the reference-plane points is
estimated from the current and desired pixels (``cv2.findHomography``), normalised with
K-hat (docs/math.md §Scale normalisation: ``H = K^-1 G K / sigma_2``, sign
from ``(H m*)_3 > 0``) and decomposed, ``H = R + (b/d*) n*^T`` (docs/math.md
§Proposition 3; OpenCV's convention). ``(R, b)`` is the pose of the desired
frame F* in the current frame F (``X = R X* + b``), with ``b = d-hat* t``.

The control law regulates ``s = (c*t_c, theta u)``, the current camera pose in
F* (Chaumette & Hutchinson, "Visual servo control I", 2006, Section V-A):

    v = -lambda c*R_c^T c*t_c = lambda b,        w = -lambda theta u = lambda log(R),

because ``c*R_c = R^T`` and ``c*t_c = -R^T b``. The camera centre then moves on
a straight line in F*, while the image points may leave the field of view:
the classic trade-off with IBVS.

Decomposition ambiguity: with plane points only, two decompositions fit the
images. The first step keeps the one whose normal n* is closest to the
optical axis of the desired camera; later steps keep the one closest to the
previous step's normal, so the estimate does not jump between the two
branches. Off-plane points, when there are any (``on_plane`` in the reset
info), decide by parallax instead.

Near convergence H is nearly a rotation; OpenCV then returns ``t = 0, n = 0``,
which its own visibility filter rejects, so :func:`decompose_with_normal`
takes over with the previous normal. A target with only 3 reference-plane
points and at least 8 points in all (``nonplanar9``) uses the virtual plane
through the 3 (seed, Section 8.3), from a fundamental matrix.

On a batch, the law is stacked (:meth:`PBVS.twists`, :func:`homography_poses`): the
sub-envs that see the same points are one group, whose homographies are fitted by
OpenCV one by one (it has no batched fit) and normalised and decomposed together
(:func:`~vs_env.geometry.decomposition.choose_decompositions`, the SVD method with the
visibility filter, the parallax test and one normal hint per sub-env); rows the batched
choice cannot decide as OpenCV's decomposition would (a tie within rounding, a point within
rounding of a camera plane, an inaccurate OpenCV solution) are decomposed by
:func:`~vs_env.geometry.decompose_collineation` itself.
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env.geometry import decompose_collineation, fundamental_matrix, homogeneous, log_so3, virtual_plane_collineation
from vs_env.geometry.decomposition import DECOMPOSITION_RTOL, choose_decompositions, decompose_with_normals
from vs_env.geometry.homography import RANK_DEFICIENT, SIGN_DISAGREES, normalise_euclidean_homographies

from controllers.base import ServoAgent
from controllers.contexts import ContextStack
from controllers.law_inputs import points, visible

__all__ = ["PBVS", "homography_poses", "homography_pose", "decompose_with_normal"]

#: Reference-plane points needed for the homography.
MIN_PLANE_POINTS = 4
#: Below this gap ``sigma_1 - sigma_3`` of H the normal is unobservable and the previous one is used.
NEAR_ROTATION = 1e-2


def homography_poses(K, x_star, x, on_plane=None, normal_hints=(0.0, 0.0, 1.0)):
    """``(R, t, n)`` of B image pairs, ``K^-1 G K = R + t n^T`` with ``t = b/d*``: (B, 3, 3), (B, 3), (B, 3).

    K (3, 3) or (B, 3, 3); x_star, x (B, N, 2) desired/current pixels; ``on_plane`` (N,)
    selects the reference-plane points, shared by the batch (default: all);
    ``normal_hints`` (3,) or (B, 3), the normal each row's ambiguity is resolved toward.
    Raises ValueError with fewer than 4 plane points or a degenerate layout in any row.
    """
    x_star, x = np.asarray(x_star, float), np.asarray(x, float)
    B, N = x.shape[:2]
    K = np.broadcast_to(np.asarray(K, float), (B, 3, 3))
    hints = np.broadcast_to(np.asarray(normal_hints, float), (B, 3))
    hints = hints / np.linalg.norm(hints, axis=1, keepdims=True)
    P = np.ones(N, bool) if on_plane is None else np.asarray(on_plane, bool)
    O = ~P
    n_plane = int(P.sum())
    G = np.empty((B, 3, 3))
    if n_plane >= MIN_PLANE_POINTS:
        xs_P, x_P = np.ascontiguousarray(x_star[:, P]), np.ascontiguousarray(x[:, P])
        for b in range(B):  # OpenCV has no batched fit
            # OpenCV's least-squares fit (float32 inside, ~1e-7 relative) is 5x faster than the float64 DLT
            # and far more precise than a servo loop needs; the float64 DLT is for the planner's oracles.
            Gb, _ = cv2.findHomography(xs_P[b], x_P[b], 0)
            G[b] = np.nan if Gb is None else Gb
        if not np.isfinite(G).all():
            raise ValueError("the plane points do not determine a homography (collinear or coincident points?)")
    elif n_plane == 3 and N >= 8:
        for b in range(B):
            # The seed's Section 8.3: the plane through 3 points, from a fundamental matrix of all points.
            F, _ = fundamental_matrix(x_star[b], x[b])
            G[b], _ = virtual_plane_collineation(F, x_star[b, P], x[b, P])
    else:
        raise ValueError(
            f"PBVS needs at least {MIN_PLANE_POINTS} visible reference-plane points for the homography "
            f"(or 3 and at least 8 points in all), got {n_plane} of {N}"
        )
    # Scale and sign (docs/math.md §Scale normalisation), as normalise_collineation row by row.
    Kinv = np.linalg.inv(K)
    KinvT = np.swapaxes(Kinv, 1, 2)
    m_star, m = homogeneous(x_star[:, P]) @ KinvT, homogeneous(x[:, P]) @ KinvT
    H0, status = normalise_euclidean_homographies(Kinv @ G @ K, m_star, m)
    if status.any():
        raise ValueError(RANK_DEFICIENT if (status == 1).any() else SIGN_DISAGREES)
    G0 = K @ H0 @ Kinv
    R, t, n = np.empty((B, 3, 3)), np.empty((B, 3)), np.empty((B, 3))
    sv = np.linalg.svd(H0, compute_uv=False)
    # OpenCV's decomposeHomographyMat returns (R, t = 0, n = 0) for a nearly orthogonal H, which its own
    # visibility filter then rejects; near convergence H -> I always gets here.
    near = sv[:, 0] - sv[:, 2] < NEAR_ROTATION
    if near.any():
        R[near], t[near], n[near] = decompose_with_normals(H0[near], hints[near])
    far = np.flatnonzero(~near)
    if len(far):
        k = int(O.sum()) if O.sum() >= 2 else 0  # the parallax test needs two off-plane points
        xs_off, x_off = x_star[far][:, O][:, :k], x[far][:, O][:, :k]
        Rf, tf, nf, defer, _ = choose_decompositions(H0[far], G0[far], K[far], m_star[far], m[far], xs_off, x_off,
                                                     hints[far], rtol=DECOMPOSITION_RTOL)
        for j in np.flatnonzero(defer):
            # A choice within rounding of its threshold, or an inaccurate solution: OpenCV's decomposition
            # decides, as it did row by row.
            b = far[j]
            dec, _ = decompose_collineation(G0[b], K[b], x_star[b, P], x[b, P], xs_off[j] if k else None,
                                            x_off[j] if k else None, hints[b])
            Rf[j], tf[j], nf[j] = dec.R, dec.t, dec.n
        R[far], t[far], n[far] = Rf, tf, nf
    return R, t, n


def homography_pose(camera, x_star, x, on_plane=None, normal_hint=(0.0, 0.0, 1.0)):
    """``(R, t, n)`` with ``K^-1 G K = R + t n^T`` from desired/current pixels, ``t = b/d*`` (:func:`homography_poses` at B = 1).

    ``on_plane`` (N,) selects the reference-plane points (default: all). Raises
    ValueError with fewer than 4 plane points or a degenerate layout.
    """
    R, t, n = homography_poses(camera.K, np.asarray(x_star, float)[None], np.asarray(x, float)[None], on_plane,
                               np.asarray(normal_hint, float)[None])
    return R[0], t[0], n[0]


def decompose_with_normal(H, n_star):
    """``(R, t, n*)`` with ``H = R + t n*^T`` for a known plane normal n* (:func:`~vs_env.geometry.decomposition.decompose_with_normals` at B = 1)."""
    R, t, n = decompose_with_normals(np.asarray(H, float)[None], np.asarray(n_star, float)[None])
    return R[0], t[0], n[0]


class PBVS(ServoAgent):
    """PBVS on ``(c*t_c, theta u)`` from the homography decomposed with K-hat and d-hat*.

    Parameters
    ----------
    gain, gain_zero, gain_slope, saturate, smooth_start, camera, d_star_hat :
        see :class:`~controllers.base.ServoAgent`; the adaptive gain reads the
        infinity norm of ``(b, theta u)`` in metres and radians.

    Needs at least 4 visible reference-plane points (all points when the
    reset info has no ``on_plane`` mask) and a pinhole assumed camera;
    otherwise ``act`` raises ValueError.
    """

    name = "pbvs"

    def twists(self, stack: ContextStack, obs: dict) -> np.ndarray:
        if not stack.all_pinhole:
            raise ValueError("PBVS decomposes a pixel homography: it needs a pinhole assumed camera (xi = 0)")
        s = points(obs, "features")
        B, n = s.shape[:2]
        s_star = points(obs, "desired", n)
        vis = visible(obs, n)
        plane, hints = self._episode_arrays(stack, n)
        R, t = np.empty((B, 3, 3)), np.empty((B, 3))
        # One group per layout of visible and visible plane points (one group when every point is seen).
        layout = np.concatenate([vis, vis & plane], axis=1)
        if (layout == layout[0]).all():
            groups = [(slice(None), vis[0])]
        else:
            patterns, inverse = np.unique(layout, axis=0, return_inverse=True)
            groups = [(np.flatnonzero(inverse.reshape(-1) == g), patterns[g, :n]) for g in range(len(patterns))]
        for rows, cols in groups:
            R[rows], t[rows], stack.pbvs_normal[rows] = homography_poses(
                stack.K[rows], s_star[rows][:, cols], s[rows][:, cols], _row0(plane, rows)[cols], hints[rows])
        b = stack.d_star_hat[:, None] * t
        theta_u = log_so3(R)  # = -log(c*R_c): the rotation that brings F onto F*
        lam = self.lam(np.maximum(np.abs(b).max(axis=1), np.abs(theta_u).max(axis=1)))
        return lam[:, None] * np.concatenate([b, theta_u], axis=1)

    @staticmethod
    def _episode_arrays(stack: ContextStack, n: int):
        """(B, N) on-plane masks and (B, 3) normal hints: the previous step's normal, the optical axis at a start."""
        B = len(stack)
        if getattr(stack, "pbvs_plane", None) is None or stack.pbvs_plane.shape != (B, n):
            stack.pbvs_plane, stack.pbvs_normal = np.ones((B, n), bool), np.zeros((B, 3))
            started = np.arange(B)
        else:
            started = np.flatnonzero(stack.steps == 0)
        for i in started:  # once per episode: the rows whose context (target) is new
            on_plane = stack.contexts[i].on_plane
            plane = np.ones(n, bool) if on_plane is None else on_plane
            if plane.shape != (n,):
                raise ValueError(f"info['on_plane'] must hold one flag per point ({n}), got shape {plane.shape}")
            stack.pbvs_plane[i] = plane
            stack.pbvs_normal[i] = (0.0, 0.0, 1.0)
        return stack.pbvs_plane, stack.pbvs_normal.copy()


def _row0(a, rows):
    """The first selected row of a (B, ...) array (every row of a layout group has the same plane mask)."""
    return a[0] if isinstance(rows, slice) else a[rows[0]]
