"""Batched catadioptric planner: B unified-camera episodes planned at once (Hadj-Abdelkader, Mezouar & Martinet).

The scalar :func:`vs_env.planning.catadioptric.plan_catadioptric_path` is the specification
(docs/math.md §Central catadioptric cameras); this module runs its steps over a leading
episode axis B with the shared batched kernels, each the scalar code's own at B = 1:

1. Pixels lifted to the unit sphere by the camera's own :meth:`UnifiedCamera.lift`, applied
   to the normalised points ``K-hat^-1 x`` of each row (a unified camera with K = I: one
   call for the whole batch); line conics to their interpretation normals ``h ∝ K^T l``
   (eqs. (7)-(8)) by :func:`~vs_env.planning.catadioptric.interpretation_normals`, one call
   per distinct K-hat.
2. ``H`` from ``[X_s]x H X*_s = 0`` and ``[h*]x H^T h = 0`` (eqs. (14)-(16)) by
   :func:`~vs_env.geometry.homography.dlt_collineations`; exact scale and the sign of the
   positive factor (:func:`~vs_env.geometry.homography.normalise_euclidean_homographies`);
   the planar-model check of :func:`~vs_env.planning.common.plane_model_distances`.
3. ``H0 = R0 + t0 n*^T`` by the SVD method (:func:`~vs_env.geometry.decomposition.svd_decompositions_batch`),
   disambiguated on the sphere as :func:`~vs_env.planning.catadioptric.decompose_sphere_homography`
   (:func:`choose_sphere_decompositions`); Prop. 1 takes ``R0 = polar(H0)``, Prop. 2 the rank-1
   split of :func:`~vs_env.planning.collineation.translation_basis`.
4. The path (18) as Prop. 3's basis in mirror coordinates, off-plane points by the sphere
   epipole (:func:`~vs_env.planning.catadioptric.sphere_epipoles`) and tau
   (:func:`~vs_env.geometry.decomposition.parallax_coefficients_rays`), evaluated by
   :class:`~vs_env.planning.image_path.RayPaths` (the scalar path's evaluator) with the unified
   projection; conics through eq. (6).

Rows it cannot decide as the scalar planner does go to the scalar planner (``fallback_rows``):
a conic the camera's checks refuse, a DLT near its rank thresholds, a planar model that
misses a plane point by more than ``PLANE_MODEL_PX`` (the scalar planner refines or refuses),
an exact rotation or vanishing translation, a visibility test or choice within rounding of
its boundary, OpenCV's decomposition (the scalar planner's) losing digits
(``opencv_decomposition_error`` above ``OPENCV_ERROR_GUARD``), an off-plane point without
parallax, a point within rounding of the field of view's edge.
"""

from __future__ import annotations

import numpy as np

from vs_env.cameras import FOV_EPS, UnifiedCamera
from vs_env.geometry.decomposition import (
    DECISION_GUARD,
    OPENCV_ERROR_GUARD,
    opencv_decomposition_error,
    parallax_coefficients_rays,
    svd_decompositions_batch,
)
from vs_env.geometry.homography import RANK_DEFICIENT, SIGN_DISAGREES, dlt_collineations, normalise_euclidean_homographies
from vs_env.geometry.projective import homogeneous
from vs_env.geometry.se3 import project_to_so3
from vs_env.planning.batch_rows import BatchPaths, LiveRows, check_batch_inputs, nan_rows
from vs_env.planning.catadioptric import interpretation_normals, plan_catadioptric_path, sphere_epipoles
from vs_env.planning.collineation import general_basis, translation_basis
from vs_env.planning.common import CHECK_INSTANTS, MOTION_MODEL_PX, PLANE_MODEL_PX, PlanningError, plane_model_distances
from vs_env.planning.image_path import cofactor, desired_scale

__all__ = ["plan_catadioptric_paths_batch", "BatchCatadioptricPath", "choose_sphere_decompositions"]

#: DLT guards (the scalar thresholds are 1e-8 and 1e-9): rows nearer are left to the scalar planner.
_DLT_RANK_GUARD, _SINGULAR_GUARD = 1e-6, 1e-7


class BatchCatadioptricPath(BatchPaths):
    """B planned unified-camera paths on one grid of instants (as :class:`~vs_env.planning.batch.BatchImagePath`).

    Attributes: ``ok``, ``errors``/``reasons``, ``fallback_rows``, ``tau``, ``t0`` (B, 3, mirror
    frame), ``n_star``, ``dist_star_over_d`` (``scale``), ``depth_fallback``, ``xi`` (B,),
    ``h_star`` (B, M, 3) or None. ``e0 = K t0`` (the pinhole batch's convention). Every
    evaluation returns a leading (B, T) axis; rows not ok are NaN.
    """

    _origin = "t0"

    def __init__(self, motion, timing, K, xi, rows, x_star, Xs_star, h_star, errors):
        B, N = x_star.shape[:2]
        self.motion = motion
        self._from_rows(B, N, rows, errors)
        self.x_star, self.h_star = x_star, h_star
        self._Kinv = np.linalg.inv(K)
        self._init_rays("general", timing, self.Hk, self.angle, Xs_star, self.tau, self.t0, np.full(B, xi), K, self.scale)

    dist_star_over_d = property(lambda self: self.scale)
    e0 = property(lambda self: np.einsum("bij,bj->bi", self.K, self.t0))

    def homography(self, t):
        """Euclidean H(t) of eq. (18), (B, T, 3, 3)."""
        return self.euclidean(t)

    def _line_normals(self, t):
        if self.h_star is None:
            raise ValueError("this batch was planned without conics; pass initial_conics= and desired_conics=")
        return np.einsum("btij,bmj->btmi", cofactor(np.nan_to_num(self.euclidean(t))), self.h_star)  # ∝ H^-T h*

    def conics(self, t):
        """Planned line conics ``Omega_i(t)`` of eq. (6), (B, T, M, 3, 3): the camera's ``line_conic`` in K = I, then ``K^-T Omega K^-1``."""
        h = self._line_normals(t)
        B, T, M = h.shape[:3]
        h = np.where(self.ok[:, None, None, None], h, 1.0)
        Om = UnifiedCamera(np.eye(3), float(self.xi[0])).line_conic(h.reshape(-1, 3)).reshape(B, T, M, 3, 3)
        KiT = np.swapaxes(self._Kinv, 1, 2)[:, None, None]
        C = KiT @ Om @ self._Kinv[:, None, None]
        C[~self.ok] = np.nan
        return C


def _lift(xi, Kinv, uv):
    """(B, n, 3) sphere points of pixels (B, n, 2): the camera's lift of ``K^-1 x`` under K = I."""
    B, n = uv.shape[:2]
    if n == 0:
        return np.zeros((B, 0, 3))
    m = homogeneous(uv) @ np.swapaxes(Kinv, 1, 2)
    return UnifiedCamera(np.eye(3), xi).lift(m[..., :2].reshape(-1, 2)).reshape(B, n, 3)


def _pixels(xi, K, P):
    """(B, ..., 2) unified projection of (B, ..., 3) points and D, |P| (the camera's ``_image_of`` under K = I, then K)."""
    m, D, rho = UnifiedCamera(np.eye(3), xi)._image_of(P)
    K2 = K[:, :2, :2].reshape((len(K),) + (1,) * (m.ndim - 2) + (2, 2))
    c = K[:, :2, 2].reshape((len(K),) + (1,) * (m.ndim - 2) + (2,))
    return np.einsum("b...ij,b...j->b...i", K2, m) + c, D, rho


def _conic_normals(xi, K, C, name):
    """Interpretation normals (L, M, 3) of the conics, per distinct K-hat; rows the camera refuses are deferred."""
    L, M = C.shape[:2]
    h = np.zeros((L, M, 3))
    bad = np.zeros(L, bool)
    keys, inverse = np.unique(K.reshape(L, 9), axis=0, return_inverse=True)
    for g in range(len(keys)):
        rows = np.flatnonzero(inverse.ravel() == g)
        cam = UnifiedCamera(keys[g].reshape(3, 3), xi)
        try:
            h[rows] = interpretation_normals(cam, C[rows].reshape(-1, 3, 3), name).reshape(len(rows), M, 3)
        except ValueError:
            for r in rows:  # find the rows: the scalar planner refuses them in its words
                try:
                    h[r] = interpretation_normals(cam, C[r], name)
                except ValueError:
                    bad[r] = True
    return h, bad


def choose_sphere_decompositions(H0, Xs_plane, Xs_star_off, Xs_off, hint, measure_opencv=True):
    """Batched :func:`~vs_env.planning.catadioptric.decompose_sphere_homography`: ``(R0, t0, n*, defer, none_visible)``.

    The four SVD solutions; the visibility test on the sphere, ``n*^T X*_s > 0`` for every plane
    point (``Xs_plane`` (B, n, 3), n may be 0: conics only); the parallax residual
    ``sum |det[X_s, H0 X*_s, t]|`` (argmin) with off-plane points, else the normal closest to
    the hint. ``none_visible`` flags rows with no visible solution (the scalar planner refuses
    them). Deferred: an exact rotation or vanishing translation (the scalar planner's special
    cases), OpenCV's rotation branch or lossy formulas, a choice within rounding of its boundary.
    """
    B = len(H0)
    R, t, n, gap = svd_decompositions_batch(H0)
    S = np.abs(np.swapaxes(H0, 1, 2) @ H0 - np.eye(3)).max(axis=(1, 2))
    defer = (gap < 1e-9) | (np.linalg.norm(t, axis=2).max(axis=1) < 1e-9) | (S < 2e-3)
    if measure_opencv:
        defer |= ~(opencv_decomposition_error(H0, R, t, n) <= OPENCV_ERROR_GUARD)
    if Xs_plane.shape[1]:
        d = np.einsum("bnj,bkj->bkn", Xs_plane, n)
        defer |= (np.abs(d) < 1e-9).any(axis=(1, 2))
        cand = (d > 0).all(axis=2)
    else:
        cand = np.ones((B, 4), bool)
    none_visible = ~cand.any(axis=1)
    score = np.where(cand, n @ hint, -np.inf)
    if Xs_off.shape[1]:
        b = Xs_star_off @ np.swapaxes(H0, 1, 2)
        b = b / np.linalg.norm(b, axis=2, keepdims=True)
        tu = t / np.linalg.norm(t, axis=2, keepdims=True)
        score = np.where(cand, -np.abs(np.einsum("bnj,bkj->bkn", np.cross(Xs_off, b), tu)).sum(axis=2), -np.inf)
    srt = np.sort(score, axis=1)
    with np.errstate(invalid="ignore"):
        defer |= (cand.sum(axis=1) > 1) & (np.abs(srt[:, -1] - srt[:, -2]) <= DECISION_GUARD * np.maximum(np.abs(srt[:, -1]), 1e-300))
    k = score.argmax(axis=1)
    rows = np.arange(B)
    return R[rows, k], t[rows, k], n[rows, k], defer, none_visible


def plan_catadioptric_paths_batch(
    initial,
    desired,
    K_hat,
    xi: float,
    on_plane=None,
    motion: str = "general",
    timing: str = "min_acceleration",
    *,
    initial_conics=None,
    desired_conics=None,
    normal_hint=(0.0, 0.0, 1.0),
) -> BatchCatadioptricPath:
    """Plan B unified-camera episodes at once; row b equals ``plan_catadioptric_path`` on episode b with ``UnifiedCamera(K_hat[b], xi)``.

    That is ``plan_image_path``'s plan for xi > 0 or with conics; ``plan_image_paths_batch``
    dispatches the same way (xi = 0 without conics: the pinhole planner).

    Parameters as :func:`vs_env.planning.batch.plan_image_paths_batch`, plus ``xi`` (the
    assumed mirror parameter in [0, 1], one for the batch) and the line conics
    ``initial_conics``/``desired_conics`` (B, M, 3, 3) in place of lines. There is no
    virtual plane here (the scalar planner has none either) and no ``agreement_px``: rows
    that the batch cannot reproduce to rounding go to the scalar planner (module docstring),
    and the rest agree with it to the tolerance stated in docs/planner.md.
    """
    x0, xs, K, on_plane, hint = check_batch_inputs(initial, desired, K_hat, on_plane, motion, timing, normal_hint)
    xi = UnifiedCamera(np.eye(3), xi).xi  # the camera's own check of xi
    B, N = x0.shape[:2]
    if (initial_conics is None) != (desired_conics is None):
        raise ValueError("conics need both the desired and the initial (current) conics")
    have_conics = initial_conics is not None
    C0 = np.asarray(initial_conics, float) if have_conics else np.zeros((B, 0, 3, 3))
    Cs = np.asarray(desired_conics, float) if have_conics else np.zeros((B, 0, 3, 3))
    if C0.shape != Cs.shape or C0.ndim != 4 or C0.shape[0] != B or C0.shape[2:] != (3, 3):
        raise ValueError(f"initial and desired conics must both have shape (B, M, 3, 3) with B = {B}: {C0.shape} vs {Cs.shape}")
    scalar_on_plane = on_plane
    if motion == "rotation":
        on_plane = np.ones(N, bool)  # under a pure rotation every point moves by H0 = R0
    P, O = on_plane, ~on_plane
    M = C0.shape[1]
    if P.sum() + M < 4:
        raise ValueError(
            f"at least 4 reference-plane features are needed (points with on_plane=True, or conics), got "
            f"{int(P.sum()) + M}; the catadioptric planner has no 3-point virtual plane")

    live = LiveRows(B)
    live["x0"], live["xs"], live["K"], live["C0"], live["Cs"] = x0, xs, K, C0, Cs
    nan_rows(live["x0"], "initial points", live)
    nan_rows(live["xs"], "desired points", live)
    live.defer(~np.isfinite(live["C0"]).all(axis=(1, 2, 3)) | ~np.isfinite(live["Cs"]).all(axis=(1, 2, 3))
               | (np.abs(live["x0"]) > 1e100).any(axis=(1, 2)) | (np.abs(live["xs"]) > 1e100).any(axis=(1, 2)))
    if len(live) and M:
        live["hs"], bad_s = _conic_normals(xi, live["K"], live["Cs"], "desired conics")
        live["h0"], bad_0 = _conic_normals(xi, live["K"], live["C0"], "initial conics")
        live.defer(bad_s | bad_0)
    if len(live):
        live["Kinv"] = np.linalg.inv(live["K"])
        live["Xs"], live["X0"] = _lift(xi, live["Kinv"], live["xs"]), _lift(xi, live["Kinv"], live["x0"])
        one = lambda a: a if a.shape[1] else None  # noqa: E731
        H, rank, regular = dlt_collineations(one(live["Xs"][:, P]), one(live["X0"][:, P]),
                                             live["hs"] if M else None, live["h0"] if M else None)
        live["H"] = H
        live.defer(~(rank >= _DLT_RANK_GUARD) | ~(regular >= _SINGULAR_GUARD))
    if len(live) and P.any():
        live["H0"], live["status"] = normalise_euclidean_homographies(live["H"], live["Xs"][:, P], live["X0"][:, P])
        live.fail(live["status"] == 1, RANK_DEFICIENT)
        live.fail(live["status"] == 2, SIGN_DISAGREES)
        if len(live):
            def transfer(uv):
                uvp, D, rho = _pixels(xi, live["K"], _lift(xi, live["Kinv"], uv) @ np.swapaxes(live["H0"], 1, 2))
                return np.where((D > FOV_EPS * rho)[..., None], uvp, np.inf)

            d = plane_model_distances(transfer, live["xs"][:, P], live["x0"][:, P])
            live.defer(~(d.max(axis=1) <= PLANE_MODEL_PX * (1.0 - 1e-6)))  # the scalar planner refines or refuses
    elif len(live):
        H = live["H"] / np.linalg.svd(live["H"], compute_uv=False)[:, 1, None, None]
        live["H0"] = H * np.sign(np.linalg.det(H))[:, None, None]
    if len(live) and motion != "rotation":
        live.fail(np.linalg.det(live["H0"]) <= 0, "the initial camera is behind the reference plane (det H0 = d/d* <= 0); "
                  "the planner needs both cameras on the same side of the plane")
    if len(live):
        _path(live, motion, xi, P, O, hint)
    if len(live):
        tau = np.zeros((len(live), N))
        tau[:, O] = live["tau_O"]
        live["tau"] = tau
        live["scale"], live["depth_fallback"] = desired_scale(live["Xs"], tau, live["n_star"])
    errors = list(live.errors)
    path = BatchCatadioptricPath(motion, timing, K, xi, live, xs, _lift(xi, np.linalg.inv(K), xs), None, errors)
    if M:
        hs_all = np.full((B, M, 3), np.nan)
        if len(live):
            hs_all[live.idx] = live["hs"]
        path.h_star = hs_all
    defer = np.zeros(B, bool)
    defer[np.asarray(live.fallback, int)] = True
    _check_visible(path, live.idx, defer, errors, M)

    path.fallback_rows = np.flatnonzero(defer)
    for r in path.fallback_rows:
        kw = {"initial_conics": C0[r], "desired_conics": Cs[r]} if M else {}
        try:
            p = plan_catadioptric_path(x0[r], xs[r], UnifiedCamera(K[r], xi), scalar_on_plane, motion, timing,
                                       normal_hint=normal_hint, **kw)
        except ValueError as exc:  # PlanningError included
            errors[r] = exc
            continue
        path._set_row(r, p)
        if M:
            path.h_star[r] = p.h_star
    path.errors = errors
    path._refuse(np.array([e is not None for e in errors]))
    return path


def _path(live, motion, xi, P, O, hint):
    """The path basis of each live row (Props 1-3 in mirror coordinates), the motion-model check and the off-plane points."""
    L = len(live)
    if motion == "rotation":
        live["R0"], live["t0"], live["n_star"] = project_to_so3(live["H0"]), np.zeros((L, 3)), np.broadcast_to(hint, (L, 3)).copy()
    elif motion == "translation":
        m_plane = live["Xs"][:, P] if P.any() else np.broadcast_to([0.0, 0.0, 1.0], (L, 1, 3))
        eye = np.broadcast_to(np.eye(3), (L, 3, 3))
        _, t0, n, edge = translation_basis(live["H0"], eye, eye, m_plane)
        live["R0"], live["t0"], live["n_star"] = eye.copy(), t0, n
        live.defer(edge)
    else:
        R0, t0, n, defer, none = choose_sphere_decompositions(live["H0"], live["Xs"][:, P], live["Xs"][:, O],
                                                              live["X0"][:, O], hint)
        live["R0"], live["t0"], live["n_star"] = R0, t0, n
        live.defer(defer)
        live.fail(none[~defer],
                  "no decomposition of the homography puts every plane point in front of the plane's normal: "
                  "the correspondences are inconsistent, or K-hat/xi-hat is too far from the truth")
    if not len(live):
        return
    live["Hk"], live["angle"] = general_basis(live["R0"], live["t0"], live["n_star"])
    if motion != "general" and P.any():
        G0 = live["Hk"][:, 0] + live["Hk"][:, 3]  # H(0)
        uv, D, rho = _pixels(xi, live["K"], live["Xs"][:, P] @ np.swapaxes(G0, 1, 2))
        uv = np.where((D > FOV_EPS * rho)[..., None], uv, np.inf)
        miss = np.linalg.norm(uv - live["x0"][:, P], axis=2).max(axis=1)
        other = "rotated" if motion == "translation" else "translated"
        live.fail(~(miss <= MOTION_MODEL_PX), lambda j: (
            f"the images are not related by a pure {motion}: the best pure-{motion} homography misses the "
            f"initial plane points by {miss[j]:.1f} px (> MOTION_MODEL_PX = {MOTION_MODEL_PX} px); "
            f"the camera {other}: use motion='general'"))
    live["tau_O"] = np.zeros((len(live), int(O.sum())))
    if not len(live) or not O.any():
        return
    live.defer(np.abs(np.linalg.norm(live["t0"], axis=1) - 1e-12) < 1e-13)
    moving = lambda: np.linalg.norm(live["t0"], axis=1) > 1e-12  # noqa: E731
    transfer = lambda: live["Xs"][:, O] @ np.swapaxes(live["H0"], 1, 2)  # noqa: E731
    if len(live) and O.sum() >= 2:
        # A point without parallax is dropped by the scalar planner (a row-dependent count): left to it.
        circle = np.linalg.norm(np.cross(live["X0"][:, O], transfer()), axis=2)
        live.defer(moving() & (circle <= 1e-6).any(axis=1))
        if len(live):
            live["d"], live["spread"] = sphere_epipoles(live["H0"], live["Xs"][:, O], live["X0"][:, O])
            live.defer(moving() & (live["spread"] >= 1e-12) & (live["spread"] < 1e-8))
        if len(live):
            # Direction from the parallax, scale and sign from the decomposition (|K d| scaled to |K t0|:
            # xi = 0 gives the pinhole planner's plan). The path keeps the decomposition's t0.
            d, t0 = live["d"], live["t0"]
            Kd, Kt = np.einsum("bij,bj->bi", live["K"], d), np.einsum("bij,bj->bi", live["K"], t0)
            scaled = (np.sign(np.einsum("bi,bi->b", Kd, Kt)) * np.linalg.norm(Kt, axis=1) / np.linalg.norm(Kd, axis=1))[:, None] * d
            live["t0"] = np.where((moving() & (live["spread"] >= 1e-10))[:, None], scaled, t0)
    if not len(live):
        return
    go = moving()
    tau = np.where(go[:, None], parallax_coefficients_rays(transfer(), live["t0"], live["X0"][:, O]), 0.0)
    live["tau_O"] = tau
    # The cross products are blind to the antipode: check the positive factor.
    s = np.einsum("bnj,bnj->bn", transfer() + tau[..., None] * live["t0"][:, None, :], live["X0"][:, O])
    live.defer(go & (np.abs(s) < 1e-9).any(axis=1))
    s = np.einsum("bnj,bnj->bn", transfer() + live["tau_O"][..., None] * live["t0"][:, None, :], live["X0"][:, O])
    idx = np.flatnonzero(O)
    live.fail(moving() & (s <= 0).any(axis=1), lambda j: (
        f"off-plane points {idx[s[j] <= 0].tolist()} do not fit the plan: their initial image is the antipode of the planned one"),
        PlanningError)


def _check_visible(path, rows, defer, errors, M):
    """As the scalar ``_check_visible``: every planned point inside the field of view, no line through the centre."""
    rows = rows[~defer[rows]]
    if not len(rows):
        return
    t = np.linspace(0.0, 1.0, CHECK_INSTANTS)
    q, _ = path._instants(t)
    h = path._rays(q[rows], rows=rows)  # (b, T, 3, N)
    xi = path.xi[0]
    rho = np.sqrt(np.einsum("btcn,btcn->btn", h, h))
    margin = (h[:, :, 2] + xi * rho - FOV_EPS * rho) / np.where(rho > 0, rho, 1.0)
    ok = np.isfinite(rho) & (rho > 0) & (margin > 0)
    defer[rows[(np.abs(margin) < 1e-9).any(axis=(1, 2))]] = True
    where = "behind the camera (Z <= 0)" if xi == 0 else f"out of the mirror's field of view (Z + xi |X| <= 0, xi = {xi})"
    for k in np.flatnonzero(~ok.all(axis=(1, 2))):
        if defer[rows[k]]:
            continue
        ti, pi = np.argwhere(~ok[k])[0]
        errors[rows[k]] = PlanningError(
            f"the planned path takes point {pi} {where} at t = {t[ti]:.3f}; "
            "the images admit no plan that keeps it visible, or K-hat/xi-hat is inconsistent with them")
    if M:
        sub = path._line_normals(t)[rows]
        hl = np.linalg.norm(sub, axis=-1)
        top = hl.max(axis=(1, 2))
        defer[rows[(np.abs(hl - 1e-12 * top[:, None, None]) < 1e-3 * 1e-12 * top[:, None, None]).any(axis=(1, 2))]] = True
        for k in np.flatnonzero((hl <= 1e-12 * top[:, None, None]).any(axis=(1, 2))):
            if errors[rows[k]] is None and not defer[rows[k]]:
                ti, li = np.argwhere(hl[k] <= 1e-12 * top[k])[0]
                errors[rows[k]] = PlanningError(f"the planned path passes the camera centre through line {li} at t = {t[ti]:.3f}")
