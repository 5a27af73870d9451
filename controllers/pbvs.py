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

On a batch, the law runs sub-env by sub-env (:meth:`twist`: the homography
fit and its decomposition are OpenCV calls on one sub-env's points, with its
own previous normal); the smooth start and saturation are stacked.
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env.geometry import (
    decompose_collineation,
    fundamental_matrix,
    log_so3,
    normalise_collineation,
    project_to_so3,
    virtual_plane_collineation,
)

from controllers.base import ServoAgent
from controllers.contexts import EpisodeContext
from controllers.law_inputs import point_features, visible_mask

__all__ = ["PBVS", "homography_pose", "decompose_with_normal"]

#: Reference-plane points needed for the homography.
MIN_PLANE_POINTS = 4


def homography_pose(camera, x_star, x, on_plane=None, normal_hint=(0.0, 0.0, 1.0)):
    """``(R, t, n)`` with ``K^-1 G K = R + t n^T`` from desired/current pixels, ``t = b/d*``.

    ``on_plane`` (N,) selects the reference-plane points (default: all). Raises
    ValueError with fewer than 4 plane points or a degenerate layout.
    """
    x_star = np.asarray(x_star, float)
    x = np.asarray(x, float)
    P = np.ones(len(x), bool) if on_plane is None else np.asarray(on_plane, bool)
    if P.sum() >= MIN_PLANE_POINTS:
        # OpenCV's least-squares fit (float32 inside, ~1e-7 relative) is 5x faster than the float64 DLT
        # and far more precise than a servo loop needs; the float64 DLT is for the planner's oracles.
        G, _ = cv2.findHomography(x_star[P], x[P], 0)
        if G is None or not np.all(np.isfinite(G)):
            raise ValueError("the plane points do not determine a homography (collinear or coincident points?)")
    elif P.sum() == 3 and len(x) >= 8:
        # The seed's Section 8.3: the plane through 3 points, from a fundamental matrix of all points.
        F, _ = fundamental_matrix(x_star, x)
        G, _ = virtual_plane_collineation(F, x_star[P], x[P])
    else:
        raise ValueError(
            f"PBVS needs at least {MIN_PLANE_POINTS} visible reference-plane points for the homography "
            f"(or 3 and at least 8 points in all), got {int(P.sum())} of {len(x)}"
        )
    G0, H0 = normalise_collineation(G, camera.K, x_star[P], x[P])
    if _near_rotation(H0):
        # OpenCV's decomposeHomographyMat returns (R, t = 0, n = 0) for a nearly orthogonal H,
        # which its own visibility filter then rejects; near convergence H -> I always gets here.
        return decompose_with_normal(H0, normal_hint)
    O = ~P
    dec, _ = decompose_collineation(
        G0, camera.K, x_star[P], x[P],
        x_star[O] if O.sum() >= 2 else None, x[O] if O.sum() >= 2 else None,
        normal_hint,
    )
    return dec.R, dec.t, dec.n


def _near_rotation(H: np.ndarray, tol: float = 1e-2) -> bool:
    sv = np.linalg.svd(H, compute_uv=False)
    return bool(sv[0] - sv[2] < tol)


def decompose_with_normal(H, n_star):
    """``(R, t, n*)`` with ``H = R + t n*^T`` for a known plane normal n* (in F*).

    Every vector u orthogonal to n* satisfies ``H u = R u``, so two of them fix
    R (completed by their cross product and projected onto SO(3)), and then
    ``t = H n* - R n*``. Exact when n* is the true normal; PBVS uses it with the
    previous step's normal where the general decomposition is ill-posed (H
    close to a rotation, where n* is not observable and barely matters).
    """
    n = np.asarray(n_star, float)
    n = n / np.linalg.norm(n)
    u1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u1 /= np.linalg.norm(u1)
    u2 = np.cross(n, u1)
    a1, a2 = H @ u1, H @ u2
    R = project_to_so3(np.column_stack([a1, a2, np.cross(a1, a2)]) @ np.vstack([u1, u2, n]))
    return R, H @ n - R @ n, n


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

    def twist(self, ctx: EpisodeContext, obs: dict) -> np.ndarray:
        if getattr(ctx.camera, "xi", 0.0) != 0.0:
            raise ValueError("PBVS decomposes a pixel homography: it needs a pinhole assumed camera (xi = 0)")
        s = point_features(obs, "features")
        n = len(s)
        s_star = point_features(obs, "desired", n)
        vis = visible_mask(obs, n)
        plane = np.ones(n, bool) if ctx.on_plane is None else ctx.on_plane
        if plane.shape != (n,):
            raise ValueError(f"info['on_plane'] must hold one flag per point ({n}), got shape {plane.shape}")
        hint = ctx.memory.get("normal", (0.0, 0.0, 1.0))
        R, t, nrm = homography_pose(ctx.camera, s_star[vis], s[vis], plane[vis], hint)
        ctx.memory["normal"] = nrm
        b = ctx.d_star_hat * t
        theta_u = log_so3(R)  # = -log(c*R_c): the rotation that brings F onto F*
        lam = self.lam(float(max(np.max(np.abs(b)), np.max(np.abs(theta_u)))))
        return lam * np.concatenate([b, theta_u])
