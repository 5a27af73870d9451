"""Image-space path planning for central catadioptric cameras (unified model).

Hadj-Abdelkader, Mezouar & Martinet, Sections III-IV, with the corrections of
docs/math.md §Central catadioptric cameras:

1. Pixels are lifted to the unit sphere (stable closed form). Plane points
   obey ``X_s ∝ H X*_s`` with a *positive* factor (eq. (14)); ``-H`` sends
   them to the antipodes, and ``x ∝ G x*`` does not hold on raw pixels.
2. A line conic gives the polar line of the principal point,
   ``l ∝ Omega_i O_i ∝ K^-T h`` (eqs. 7-8), hence the interpretation-plane
   normal ``h = K^T l / |K^T l|``, and ``h ∝ H^-T h*`` (eq. 15), i.e.
   ``l ∝ G^-T l*`` with ``G = K H K^-1`` (eq. 16). Points and lines enter one
   float64 DLT on the sphere (unit vectors are already well conditioned).
3. ``H0`` is scaled by its middle singular value, its sign fixed by the
   positive factor, and decomposed ``H0 = R0 + t0 n*^T`` (OpenCV with K = I)
   with the ambiguity removed on the sphere: every plane point at positive
   distance along n*, then the parallax of off-plane points, else a normal hint.
4. The path (18), ``H(t) = R0 exp(q [theta0]) + (1 - q) t0 n*^T`` (the
   :class:`~vs_env.planning.collineation.GeneralPath` in mirror coordinates).
   Points follow ``h_i(t) = H(t) X*_s,i + tau_i (1 - q) t0``, which equals
   ``X_i(t) / |X*_i|`` exactly, with ``tau_i = (d* - n*^T X*_i)/|X*_i|`` (zero on
   the plane; the off-plane term is docs/math.md's extension, not in the paper), and
   are reprojected with the camera model. Conics follow ``h(t) ∝ H(t)^-T h*``
   through eq. (6).
"""

from __future__ import annotations

import cv2
import numpy as np

from vs_env._checks import as_float, as_points
from vs_env.cameras import FOV_EPS, Camera, UnifiedCamera
from vs_env.geometry.decomposition import (
    Decomposition,
    accurate_decompositions,
    check_decompositions,
    parallax_coefficients_rays,
    svd_decompositions,
)
from vs_env.geometry.homography import dlt_collineation, normalise_euclidean_homography
from vs_env.geometry.se3 import project_to_so3
from vs_env.planning.collineation import GeneralPath, TranslationPath
from vs_env.planning.common import (
    CHECK_INSTANTS,
    MOTION_MODEL_PX,
    PlanningError,
    check_plan_inputs,
    check_plane_model,
)
from vs_env.planning.image_path import ImagePath, cofactor

__all__ = [
    "CatadioptricImagePath",
    "plan_catadioptric_path",
    "catadioptric_homography",
    "decompose_sphere_homography",
    "interpretation_normals",
]

#: RANSAC on sphere points: confidence of the adaptive stop and the iteration cap.
RANSAC_CONFIDENCE = 0.999
RANSAC_MAX_ITERS = 2000


def as_unified(camera: Camera) -> UnifiedCamera:
    """The camera as a :class:`UnifiedCamera` (a pinhole camera is the case xi = 0)."""
    if isinstance(camera, UnifiedCamera):
        return camera
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be a PinholeCamera or UnifiedCamera, got {type(camera).__name__}")
    return UnifiedCamera(camera.K, getattr(camera, "xi", 0.0), camera.width, camera.height)


def interpretation_normals(camera: Camera, conics, name: str = "conics") -> np.ndarray:
    """(M, 3) unit normals h of the lines' interpretation planes, from their image conics.

    ``h = K^T l / |K^T l|`` with l the polar line of the principal point (eq. (8));
    any scale and sign of the conics. Degenerate conics and undefined polar
    lines (h_z = 0) raise ValueError (see ``UnifiedCamera.check_line_conics``).
    """
    cam = as_unified(camera)
    C = cam.check_line_conics(conics, name)
    h = cam.polar_line(C) @ cam.K
    return h / np.linalg.norm(h, axis=1, keepdims=True)


def _normals_pair(cam, conics_star, conics):
    """Interpretation normals (h*, h) of matching desired and current conics; (0, 3) each if none."""
    if (conics_star is None) != (conics is None):
        raise ValueError("conics need both the desired and the initial (current) conics")
    if conics_star is None:
        return np.zeros((0, 3)), np.zeros((0, 3))
    h_star = interpretation_normals(cam, conics_star, "desired conics")
    h = interpretation_normals(cam, conics, "initial conics")
    if h_star.shape != h.shape:
        raise ValueError(f"desired and initial conics differ in number: {len(h_star)} vs {len(h)}")
    return h_star, h


def _sphere_dlt(Xs_star, Xs, h_star, h) -> np.ndarray:
    """H (unit Frobenius, any sign) with ``Xs ∝ H Xs_star`` and ``h ∝ H^-T h_star``."""
    n_corr = len(Xs_star) + len(h_star)
    if n_corr < 4:
        raise ValueError(
            f"a homography needs at least 4 reference-plane features (plane points or conics), got {n_corr}"
        )
    layout = (
        "on the sphere: 3 of 4 points on one great circle (a 3D plane through the mirror centre), "
        "or concurrent lines"
    )
    try:
        return dlt_collineation(Xs_star, Xs, h_star, h)
    except ValueError as exc:
        raise ValueError(f"{exc} ({layout})") from None


def _ransac_inliers(cam, Xs_star, Xs, x, threshold_px, seed):
    """Plane-point inliers of a 4-point RANSAC on the sphere, scored by reprojection in pixels."""
    n = len(Xs)
    rng = np.random.default_rng(seed)  # numpy's generator: bit-identical for a seed
    best = np.zeros(n, dtype=bool)
    needed, it = RANSAC_MAX_ITERS, 0
    while it < min(needed, RANSAC_MAX_ITERS):
        it += 1
        idx = rng.choice(n, 4, replace=False)
        try:
            H = dlt_collineation(Xs_star[idx], Xs[idx])
        except ValueError:
            continue
        s = np.einsum("ij,nj,ni->n", H, Xs_star[idx], Xs[idx])
        H = H * (1.0 if np.sum(s > 0) >= 2 else -1.0)
        uv, D, rho = cam._image_of(Xs_star @ H.T)
        err = np.where(D > FOV_EPS * rho, np.linalg.norm(uv - x, axis=1), np.inf)
        inl = err < threshold_px
        if inl.sum() > best.sum():
            best = inl
            w = inl.mean()
            needed = int(np.ceil(np.log(1.0 - RANSAC_CONFIDENCE) / np.log(max(1.0 - w**4, 1e-12)))) if w < 1 else 0
    return best


def _estimate_sphere_homography(cam, Xs_star, Xs, x, h_star, h, ransac, threshold_px, seed):
    threshold_px = as_float(threshold_px, "ransac_threshold_px", lo=0.0, lo_open=True)
    """(H unit Frobenius, point inlier mask) from sphere points and line normals."""
    inliers = np.ones(len(x), dtype=bool)
    if ransac and len(x) >= 4:
        inliers = _ransac_inliers(cam, Xs_star, Xs, x, float(threshold_px), seed)
        if inliers.sum() + len(h) < 4:
            raise ValueError("RANSAC kept fewer than 4 inliers; the points do not fit one plane")
    return _sphere_dlt(Xs_star[inliers], Xs[inliers], h_star, h), inliers


def catadioptric_homography(
    camera: Camera,
    x_star=None,
    x=None,
    conics_star=None,
    conics=None,
    *,
    ransac: bool = False,
    ransac_threshold_px: float = 2.0,
    seed: int = 0,
):
    """The collineation G = K H K^-1 of the reference plane, from plane points and/or line conics.

    Points are lifted to the sphere and give ``[X_s]x H X*_s = 0`` (eq. (14)); conics
    give ``[h*]x H^T h = 0`` from ``h ∝ H^-T h*`` (eqs. (15)-(16) on the polar
    lines). At least 4 features in all. ``ransac`` rejects outlier points with a
    seeded 4-point RANSAC on the sphere (reprojection error in pixels), then refits.

    Returns ``(G, inliers)``: G with unit Frobenius norm and arbitrary sign
    (normalise ``K^-1 G K`` before use), and the (N,) inlier mask of the points.
    """
    cam = as_unified(camera)
    x_star = np.zeros((0, 2)) if x_star is None else as_points(x_star, 2, "desired points")
    x = np.zeros((0, 2)) if x is None else as_points(x, 2, "current points")
    if x_star.shape != x.shape:
        raise ValueError(f"desired and current points differ in shape: {x_star.shape} vs {x.shape}")
    h_star, h = _normals_pair(cam, conics_star, conics)
    Xs_star = cam.lift(x_star) if len(x_star) else np.zeros((0, 3))
    Xs = cam.lift(x) if len(x) else np.zeros((0, 3))
    H, inliers = _estimate_sphere_homography(cam, Xs_star, Xs, x, h_star, h, ransac, ransac_threshold_px, seed)
    G = cam.K @ H @ cam.K_inv
    return G / np.linalg.norm(G), inliers


def decompose_sphere_homography(H0, Xs_star_plane=None, Xs_star_off=None, Xs_off=None, normal_hint=(0.0, 0.0, 1.0)):
    """The decomposition ``H0 = R0 + t0 n*^T`` that fits the sphere points.

    ``cv2.decomposeHomographyMat(H0, I)`` gives four solutions. On the sphere the
    visibility test is ``n*^T X*_s > 0`` for every plane point (``n*^T X* = d* > 0``;
    with the positive factor it also holds in the current view, OpenCV's
    pixel-based filter cannot see points with Z < 0). The last two-fold
    ambiguity is removed by off-plane points (``X_s(0)``, ``H0 X*_s`` and t0
    coplanar: ``det[X_s, H0 X*_s, t0] = 0``), else by the normal closest to
    ``normal_hint`` (also the rule with conics only).
    """
    H0 = np.asarray(H0, float)
    _, Rs, ts, ns = cv2.decomposeHomographyMat(H0, np.eye(3))
    sols = [Decomposition(np.asarray(R, float), np.asarray(t, float).ravel(), np.asarray(n, float).ravel()) for R, t, n in zip(Rs, ts, ns)]
    rotation = [Decomposition(project_to_so3(H0), np.zeros(3), np.zeros(3))]
    if len(sols) > 1:
        sols = accurate_decompositions(H0, sols)
        check_decompositions(H0, sols)
    else:
        # OpenCV's rotation branch returns R = H0 (not orthonormal on noisy images) and drops a
        # small translation; the SVD method keeps it, and an exact rotation gets R = polar(H0).
        sols = svd_decompositions(H0)
        if sols is None:
            sols = rotation
        else:
            check_decompositions(H0, sols)
            if Xs_star_plane is not None and len(Xs_star_plane) and not any(
                np.all(np.asarray(Xs_star_plane) @ c.n > 0) for c in sols
            ):
                sols = rotation  # the small translation's plane is noise: plan the rotation, polar(H0)
    hint = np.asarray(normal_hint, float)
    hint = hint / np.linalg.norm(hint)
    if max(np.linalg.norm(s.t) for s in sols) < 1e-12:
        # No translation: H0 = R0 and the normal is arbitrary (it only scales the unobservable
        # depths). Keep the hint if the plane points face it, else their mean direction.
        n = hint
        if Xs_star_plane is not None and len(Xs_star_plane) and not np.all(np.asarray(Xs_star_plane) @ hint > 0):
            n = np.mean(Xs_star_plane, axis=0)
            n = n / np.linalg.norm(n)
        return Decomposition(sols[0].R, np.zeros(3), n)
    cands = sols
    if Xs_star_plane is not None and len(Xs_star_plane):
        cands = [s for s in sols if np.all(np.asarray(Xs_star_plane) @ s.n > 0)]
        if not cands:
            raise ValueError(
                "no decomposition of the homography puts every plane point in front of the plane's normal: "
                "the correspondences are inconsistent, or K-hat/xi-hat is too far from the truth"
            )
    if len(cands) == 1:
        return cands[0]
    if Xs_star_off is not None and len(Xs_star_off):
        a = np.asarray(Xs_off, float)
        b = np.asarray(Xs_star_off, float) @ H0.T
        b = b / np.linalg.norm(b, axis=1, keepdims=True)
        res = [np.abs(np.cross(a, b) @ (c.t / np.linalg.norm(c.t))).sum() for c in cands]
        return cands[int(np.argmin(res))]
    return cands[int(np.argmax([c.n @ hint for c in cands]))]


def sphere_epipoles(H0, Xs_star_off, Xs_off):
    """Unit directions of t0 (B, 3) from the parallax of off-plane points, and the spread sigma_2/sigma_1.

    Each off-plane point's great circle through ``X_s(0)`` and ``H0 X*_s`` contains t0: t0 is
    the null vector of the stacked unit circle normals (B, n, 3), n >= 2, every one with
    parallax (the caller drops the others). The circles coincide, and t0 is undetermined,
    where the spread is below 1e-10.
    """
    c = np.cross(Xs_off, Xs_star_off @ np.swapaxes(H0, 1, 2))
    _, sv, Vt = np.linalg.svd(c / np.linalg.norm(c, axis=2, keepdims=True))
    return Vt[:, -1], sv[:, 1] / sv[:, 0]


def _epipole_on_sphere(H0, Xs_star_off, Xs_off):
    """Unit direction of t0 from the parallax of off-plane points, or None (:func:`sphere_epipoles` at B = 1).

    Needs two points whose circle normal exceeds 1e-9 (with parallax).
    """
    if len(Xs_off) < 2:
        return None
    nrm = np.linalg.norm(np.cross(Xs_off, Xs_star_off @ H0.T), axis=1)
    keep = nrm > 1e-9
    if keep.sum() < 2:
        return None
    d, spread = sphere_epipoles(H0[None], Xs_star_off[keep][None], Xs_off[keep][None])
    return None if spread[0] < 1e-10 else d[0]


class CatadioptricImagePath(ImagePath):
    """Image path of a central catadioptric camera (module docstring for the formulas).

    Attributes: ``x_star``, ``x0``, ``tau`` (``(d* - n*^T X*_i)/|X*_i|``), ``on_plane``,
    ``n_star``, ``t0`` (b0/d* used for the off-plane term, mirror frame),
    ``motion``, ``timing``, ``camera`` (the assumed camera), ``xi``,
    ``Xs_star`` (desired sphere points), ``h_star`` (desired line normals or None),
    ``dist_star_over_d`` (``|X*_i|/d*``) and ``depth_fallback`` (points whose
    off-plane distance estimate was non-positive and fell back to the plane's).
    """

    def __init__(self, camera, path: GeneralPath, timing, x_star, x0, tau, on_plane, t0=None, h_star=None):
        self._init_common(camera, path, timing, x_star, x0, tau, on_plane)  # path in mirror coordinates: G(q) is H(q)
        self._cam = as_unified(camera)
        self.xi = self._cam.xi
        self.t0 = np.asarray(path.t0 if t0 is None else t0, float)
        self.Xs_star = self._cam.lift(self.x_star)
        self._rays_one, self.dist_star_over_d = self._one(self.Xs_star, self.t0, self.xi)  # |X*_i| / d*
        self.h_star = None if h_star is None else np.asarray(h_star, float)

    # -- internals ---------------------------------------------------------------------

    def _h(self, q):
        """(T, N, 3): ``h_i = H(q) X*_s,i + tau_i (1 - q) t0 = X_i(t)/|X*_i|``."""
        return np.swapaxes(self._rays_one._rays(np.asarray(q, float)[None])[0], 1, 2)

    def _line_normals(self, q):
        if self.h_star is None:
            raise ValueError("this path was planned without conics; pass initial_conics= and desired_conics=")
        return np.einsum("tij,mj->tmi", cofactor(self._path.G(q)), self.h_star)  # ∝ H^-T h*

    # -- public ------------------------------------------------------------------------

    def points(self, t):
        """Planned pixels: (N, 2) or (T, N, 2), by reprojecting ``h_i(t)`` with the unified model."""
        return self._evaluate(t, velocities=False, depths=False)[0]

    def point_velocities(self, t):
        """d/dt of :meth:`points` per unit of normalised time.

        ``x' = K_2x2 dm/dh h'`` with ``h' = q' (H'(q) X*_s - tau t0)`` and
        ``dm/dh = ([I_2 | 0] - m (e_3 + xi h/|h|)^T) / (h_z + xi |h|)``;
        it equals ``camera.interaction_matrix(x, Z) T_plan`` for the planned twist.
        """
        return self._evaluate(t, depths=False)[1]

    def sphere_points(self, t):
        """Planned unit-sphere points X_s,i(t), (N, 3) or (T, N, 3)."""
        _, q, _, scalar = self._q(t)
        h = self._h(q)
        return self._out(h / np.linalg.norm(h, axis=-1, keepdims=True), scalar)

    def alphas(self, t):
        """The positive factor of ``X_s(t) ∝ h(t)``: ``alpha_i = |X_i(t)| / |X*_i|``, (N,) or (T, N)."""
        _, q, _, scalar = self._q(t)
        return self._out(np.linalg.norm(self._h(q), axis=-1), scalar)

    def depth_ratios(self, t):
        """Estimated ``rho_i(t) = Z_i(t)/d*`` (negative for points behind the mirror plane), (N,) or (T, N)."""
        return self._evaluate(t, velocities=False)[2]

    def distance_ratios(self, t):
        """Estimated ``|X_i(t)|/d*``, (N,) or (T, N): for ``interaction_matrix(uv, distance=...)``."""
        return self._evaluate(t, velocities=False, depths=False, distances=True)[3]

    def homography(self, t):
        """Euclidean H(t) of eq. (18), exact scale, (3, 3) or (T, 3, 3); H(1) = I."""
        _, q, _, scalar = self._q(t)
        return self._out(self._path.G(q), scalar)

    def collineation(self, t):
        """G(t) = K H(t) K^-1 (the polar lines' collineation, eq. (16)), (3, 3) or (T, 3, 3)."""
        _, q, _, scalar = self._q(t)
        K, Kinv = self._cam.K, self._cam.K_inv
        return self._out(K @ self._path.G(q) @ Kinv, scalar)

    def collineation_velocity(self, t):
        """dG/dt per unit of normalised time, (3, 3) or (T, 3, 3)."""
        _, q, dq, scalar = self._q(t)
        K, Kinv = self._cam.K, self._cam.K_inv
        return self._out(dq[:, None, None] * (K @ self._path.dG_dq(q) @ Kinv), scalar)

    def conics(self, t):
        """Planned line conics ``Omega_i(t)`` of eq. (6) with ``h(t) ∝ H(t)^-T h*``: (M, 3, 3) or (T, M, 3, 3)."""
        _, q, _, scalar = self._q(t)
        h = self._line_normals(q)
        T, M = h.shape[:2]
        return self._out(self._cam.line_conic(h.reshape(-1, 3)).reshape(T, M, 3, 3), scalar)

    def polar_lines(self, t):
        """Planned polar lines ``l(t) ∝ K^-T h(t) ∝ G(t)^-T l*``, unit norm: (M, 3) or (T, M, 3)."""
        _, q, _, scalar = self._q(t)
        l = self._line_normals(q) @ self._cam.K_inv
        return self._out(l / np.linalg.norm(l, axis=-1, keepdims=True), scalar)


def plan_catadioptric_path(
    x0,
    xs,
    camera,
    on_plane,
    motion,
    timing,
    *,
    initial_conics=None,
    desired_conics=None,
    ransac=False,
    ransac_threshold_px=2.0,
    normal_hint=(0.0, 0.0, 1.0),
) -> CatadioptricImagePath:
    """Plan point and conic trajectories for a central catadioptric camera (called by ``plan_image_path``).

    ``x0``, ``xs``: (N, 2) pixels at t = 0 and t = 1; ``on_plane``: (N,) bool;
    the conics (M, 3, 3), any scale and sign, image lines of the reference
    plane. ``motion`` "general" decomposes H0; "rotation" takes H0 (from every
    point) as R0; "translation" splits ``H0 = I + t0 n*^T`` (Prop. 2's root).
    Raises ValueError for bad input and PlanningError when a planned point
    would leave the mirror's field of view (``Z + xi |X| <= 0``) or a planned
    line would pass through the camera centre.
    """
    cam = as_unified(camera)
    x0, xs, on_plane = check_plan_inputs(camera, x0, xs, on_plane, motion, timing)
    hint = _unit(normal_hint)
    have_conics = initial_conics is not None or desired_conics is not None
    h_star, h0 = _normals_pair(cam, desired_conics, initial_conics)

    if motion == "rotation":
        # Under a pure rotation every point, on the plane or not, moves by H0 = R0.
        on_plane = np.ones(len(x0), dtype=bool)
    Xs_star, Xs0 = cam.lift(xs), cam.lift(x0)
    P = on_plane.copy()
    if P.sum() + len(h_star) < 4:
        raise ValueError(
            f"at least 4 reference-plane features are needed (points with on_plane=True, or conics), got "
            f"{int(P.sum()) + len(h_star)}; the catadioptric planner has no 3-point virtual plane"
        )
    H, inl = _estimate_sphere_homography(cam, Xs_star[P], Xs0[P], x0[P], h_star, h0, ransac, ransac_threshold_px, 0)
    # Plane points rejected as outliers are planned as off-plane points.
    P[np.flatnonzero(P)[~inl]] = False
    O = ~P
    # Exact scale and the sign that keeps sphere points off their antipodes (docs/math.md §Central catadioptric cameras);
    # conics only: det H0 = d/d* > 0 (both cameras on the plane's front side).
    if P.any():
        H0 = normalise_euclidean_homography(H, Xs_star[P], Xs0[P])
        # The plan starts at H0 X*_s: refuse a planar model that the plane points contradict.
        H_checked = check_plane_model(lambda M: _transfer_of(cam, M), H0, xs[P], x0[P], np.flatnonzero(P), motion)
        if H_checked is not H0:
            H0 = normalise_euclidean_homography(H_checked, Xs_star[P], Xs0[P])
    else:
        H0 = H / np.linalg.svd(H, compute_uv=False)[1]
        H0 = H0 * np.sign(np.linalg.det(H0))

    if motion == "rotation":
        path = GeneralPath(project_to_so3(H0), np.zeros(3), hint, np.eye(3))
        path.motion = "rotation"
    else:
        if np.linalg.det(H0) <= 0:
            raise ValueError(
                "the initial camera is behind the reference plane (det H0 = d/d* <= 0); "
                "the planner needs both cameras on the same side of the plane"
            )
        if motion == "translation":
            tp = TranslationPath(H0, np.eye(3), Xs_star[P] if P.any() else np.array([[0.0, 0.0, 1.0]]))
            path = GeneralPath(np.eye(3), tp.t0, tp.n_star, np.eye(3))
            path.motion = "translation"
        else:
            dec = decompose_sphere_homography(
                H0, Xs_star[P], Xs_star[O] if O.any() else None, Xs0[O] if O.any() else None, hint
            )
            path = GeneralPath(dec.R, dec.t, dec.n, np.eye(3))

    if motion != "general" and P.any():
        # The exact rotation (polar part of H0) or rank-1 translation keeps the path's end at the
        # desired image; it must still start at the initial image of the plane points.
        miss = float(np.linalg.norm(_transfer_of(cam, path.G(np.zeros(1))[0])(xs[P]) - x0[P], axis=1).max())
        if not miss <= MOTION_MODEL_PX:
            other = "rotated" if motion == "translation" else "translated"
            raise ValueError(
                f"the images are not related by a pure {motion}: the best pure-{motion} homography misses the "
                f"initial plane points by {miss:.1f} px (> MOTION_MODEL_PX = {MOTION_MODEL_PX} px); "
                f"the camera {other}: use motion='general'"
            )

    tau = np.zeros(len(x0))
    t0 = path.t0
    if O.any() and np.linalg.norm(t0) > 1e-12:
        # The epipole from the declared off-plane points only: RANSAC's rejects are likely
        # mismatches, whose parallax would pull it off (they still get their own tau).
        E = O & ~on_plane
        d = _epipole_on_sphere(H0, Xs_star[E], Xs0[E])
        if d is not None:
            # Direction from the images' parallax, scale and sign from the decomposition, so that
            # tau keeps its meaning (d* - n*^T X*)/|X*| used by the depth ratios. The length is the
            # pinhole planner's, |K t| = |K-hat t0|, so that xi = 0 gives its plan.
            Kd, Kt = cam.K @ d, cam.K @ t0
            t0 = np.sign(Kd @ Kt) * d * np.linalg.norm(Kt) / np.linalg.norm(Kd)
        tau[O] = parallax_coefficients_rays((Xs_star[O] @ H0.T)[None], t0[None], Xs0[O][None])[0]
        # The cross products are blind to the antipode: check the positive factor.
        s = np.einsum("ij,ij->i", Xs_star[O] @ H0.T + tau[O, None] * t0, Xs0[O])
        if np.any(s <= 0):
            bad = np.flatnonzero(O)[s <= 0].tolist()
            raise PlanningError(f"off-plane points {bad} do not fit the plan: their initial image is the antipode of the planned one")

    image_path = CatadioptricImagePath(
        camera, path, timing, xs, x0, tau, P, t0=t0,
        h_star=h_star if have_conics else None,
    )
    _check_visible(image_path)
    return image_path


def _transfer_of(cam, H):
    """The pixel map of the sphere homography H (positive factor); inf where the image is out of view."""

    def transfer(uv):
        uv, D, rho = cam._image_of(cam.lift(uv) @ H.T)
        return np.where((D > FOV_EPS * rho)[:, None], uv, np.inf)

    return transfer


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"normal_hint must be a finite non-zero 3-vector, got {v!r}")
    return v / np.linalg.norm(v)


def _check_visible(path: CatadioptricImagePath) -> None:
    """PlanningError if a planned point leaves the field of view or a planned line hits the centre."""
    t = np.linspace(0.0, 1.0, CHECK_INSTANTS)
    _, q, _, _ = path._q(t)
    h = path._h(q)
    rho = np.linalg.norm(h, axis=-1)
    ok = np.isfinite(rho) & (rho > 0) & (h[..., 2] + path.xi * rho > FOV_EPS * rho)
    if not ok.all():
        ti, pi = np.argwhere(~ok)[0]
        where = "behind the camera (Z <= 0)" if path.xi == 0 else f"out of the mirror's field of view (Z + xi |X| <= 0, xi = {path.xi})"
        raise PlanningError(
            f"the planned path takes point {pi} {where} at t = {t[ti]:.3f}; "
            "the images admit no plan that keeps it visible, or K-hat/xi-hat is inconsistent with them"
        )
    if path.h_star is not None:
        hl = np.linalg.norm(path._line_normals(q), axis=-1)
        if np.any(hl <= 1e-12 * np.max(hl)):
            ti, li = np.argwhere(hl <= 1e-12 * np.max(hl))[0]
            raise PlanningError(f"the planned path passes the camera centre through line {li} at t = {t[ti]:.3f}")
