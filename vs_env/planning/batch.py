"""Batched pinhole planner: B episodes planned at once, no per-episode Python loop in the hot parts.

The scalar pipeline of :func:`vs_env.planning.plan_image_path` is the specification, and this
module only orchestrates it over a leading episode axis B; every formula lives once, next to
its scalar use, which is its case B = 1:

1. G0 from the plane points (and plane lines) by the float64 normalised DLT
   (:func:`~vs_env.geometry.homography.estimate_collineations`; Hartley & Zisserman, Alg. 4.2),
   and the planar-model check of :func:`~vs_env.planning.common.plane_model_distances`.
2. Scale and sign of G0 with K-hat (:func:`~vs_env.geometry.homography.normalise_euclidean_homographies`,
   docs/math.md §Scale normalisation).
3. The collineation path (:mod:`vs_env.planning.collineation`): Prop. 1 (:func:`rotation_basis`),
   Prop. 2 (:func:`translation_basis`) or Prop. 3 (:func:`general_basis` after
   :func:`~vs_env.geometry.decomposition.choose_decompositions`: the four ``H0 = R + t n^T`` by the
   SVD method of Ma, Soatto, Kosecka & Sastry, Alg. 5.2, the visibility filter, the parallax test
   and the normal hint; docs/math.md §Proposition 3).
4. Off-plane points: the epipole from their parallax and their tau_i (Mezouar & Chaumette, eq. (28);
   :func:`~vs_env.geometry.decomposition.epipoles_from_parallax`, docs/math.md §Image trajectories).

The paths are evaluated by :class:`~vs_env.planning.image_path.RayPaths`, the evaluator of the
scalar paths too.

Rows the batch hands to ``plan_image_path`` itself (``BatchImagePath.fallback_rows``; they
are then evaluated with the others):

- the 3-point virtual plane (``target="nonplanar9"``, Section 8.3: a fundamental matrix and a
  nonlinear refinement per episode): every row;
- rows whose planar model misses a plane point by more than ``PLANE_MODEL_PX`` (the scalar
  planner refines the fit or refuses it);
- rows the batched arithmetic cannot decide as the scalar planner does: near its DLT rank
  thresholds, an exact rotation under Prop. 3, a parallax test or normal hint at its
  decision boundary, an off-plane point without parallax, a point within rounding of the
  camera plane;
- rows where the two planners' roundings would part by more than ``agreement_px``. Two
  things decide it: a probe (the same plan from G0 moved by a relative 1e-12 gives the
  plan's amplification of G0's rounding) and the accuracy of the OpenCV decomposition the
  scalar planner uses (:func:`~vs_env.geometry.decomposition.opencv_decomposition_error`).

In a vector env, ``agreement_px=float("inf")`` skips the probe and keeps nearly every row in
the batch; the default 1e-9 px is the contract the oracle test holds the batch to.

A row the scalar planner refuses (ValueError or PlanningError) comes out with
``ok[b] = False`` and the refusal's message in ``reasons[b]``; its trajectories are NaN.
The unified camera has its sibling entry, :func:`vs_env.planning.catadioptric_batch.plan_catadioptric_paths_batch`.
"""

from __future__ import annotations

import numpy as np

from vs_env.geometry.decomposition import choose_decompositions, choose_lines_only_decompositions, epipoles_from_parallax, parallax_coefficients_batch, parallax_transfer
from vs_env.geometry.homography import (
    RANK_DEFICIENT,
    SIGN_DISAGREES,
    coincide_message,
    collinear_message,
    degenerate_layouts,
    estimate_collineations,
    normalise_euclidean_homographies,
)
from vs_env.geometry.projective import homogeneous
from vs_env.planning.batch_rows import FAIL, OK, BatchPaths, LiveRows, as_batch, check_batch_inputs, nan_rows, row_status
from vs_env.planning.collineation import basis_coefficients, general_basis, rotation_basis, rotation_refusal, translation_basis
from vs_env.planning.common import CHECK_INSTANTS, MOTION_MODEL_PX, MOTIONS, PLANE_MODEL_PX, plane_model_distances
from vs_env.planning.image_path import desired_scale, planned_lines

__all__ = ["plan_image_paths_batch", "BatchImagePath", "MOTIONS"]

#: The probe's relative step on G0 (one fixed sign pattern), and the relative rounding of G0
#: that it stands for, per proposition: the estimated disagreement of a row is its probe
#: response scaled by rounding / step.
_PROBE_STEP = 1e-12
_PROBE_SIGNS = np.array([[1.0, -1.0, 1.0], [-1.0, -1.0, 1.0], [1.0, 1.0, -1.0]])
_ROUNDING = {"general": 1e-15, "rotation": 1e-15, "translation": 3e-14}  # Prop. 2 adds a cubic's root (measured)
#: The estimate of the disagreement misses by up to ~10x on random scenes (measured): a row is
#: kept in the batch when the estimate is below agreement_px / _SAFETY.
_SAFETY = 3.0
#: Rows whose DLT rank ratio sigma_8/sigma_1 falls below this are left to the scalar planner:
#: its own threshold is 1e-8, and the batched estimate of the ratio is only trusted well above it.
_DLT_RANK_GUARD = 1e-6
#: The same for the regularity sigma_3/sigma_1 of G0 (the scalar threshold is 1e-9).
_SINGULAR_GUARD = 1e-7


class BatchImagePath(BatchPaths):
    """B planned image paths, evaluated together on one grid of instants.

    Attributes
    ----------
    ok : (B,) bool, the rows that have a plan.
    errors : list of B exceptions or None: the scalar planner's refusal (ValueError, or
        PlanningError for a path behind the camera) of each row not ok; ``reasons`` their messages.
    fallback_rows : (F,) int, the rows planned by the scalar ``plan_image_path``.
    tau, Z_star_over_d, depth_fallback : (B, N) per-point parallax coefficient, ``Z*_i/d*``
        and the flag of points whose ``Z*_i/d*`` fell back to the plane (as ``ImagePath``).
    e0, n_star : (B, 3) epipole at the scale ``K t0`` and estimated plane normal in F*.

    Every evaluation takes instants t of shape (T,) (shared) or (B, T), in [0, 1], and
    returns a leading (B, T) axis; rows not ok are NaN.
    """

    _origin = "e0"

    def __init__(self, motion, timing, K, rows, x_star, lines_star, errors):
        B, N = x_star.shape[:2]
        self.motion = motion
        self._from_rows(B, N, rows, errors)
        self.x_star, self.lines_star = x_star, lines_star
        Kinv = np.linalg.inv(K)
        m_star = homogeneous(x_star) @ np.swapaxes(Kinv, 1, 2)
        t0 = np.einsum("bij,bj->bi", Kinv, self.e0)
        self._init_rays(motion, timing, self.Hk, self.angle, m_star, self.tau, t0, np.zeros(B), K, self.scale, pixel_basis=True)

    @property
    def Z_star_over_d(self):
        return self.scale

    @property
    def batch_size(self) -> int:
        return len(self.ok)

    @property
    def n_points(self) -> int:
        return self.x_star.shape[1]

    def _subset(self, rows):
        """The same paths, rows ``rows`` only (for checks on part of the batch)."""
        sub = object.__new__(BatchImagePath)
        sub.__dict__.update(self.__dict__)
        for name in ("ok", "Hk", "x_star", "tau", "e0", "n_star", "scale", "depth_fallback", "angle", "_P", "xi", "K"):
            setattr(sub, name, getattr(self, name)[rows])
        return sub

    def _alpha_lower_bound(self):
        """(B,) a lower bound of every alpha_i(q), q in [0, 1], from the bounds of the coefficients.

        ``alpha = sum_k f_k(q) P_k,z`` with ``f = (1, a, b, 1 - q)``: ``a = sin(q th)/th`` lies in
        ``[0, a_max]`` and ``b = (1 - cos(q th))/th^2`` in ``[0, b_max]`` for th <= pi (Prop. 1
        has no ``1 - q`` term; Prop. 2's alpha is linear in q: its bound is exact).
        """
        Pz = self._P[:, :, 2]  # (B, 4, N)
        if self.basis == "translation":
            return np.minimum(Pz[:, 0], Pz[:, 0] + Pz[:, 1]).min(axis=1)
        th = self.angle
        with np.errstate(invalid="ignore", divide="ignore"):
            a_max = np.where(th > np.pi / 2, 1.0 / th, np.where(th > 1e-12, np.sin(th) / np.where(th > 0, th, 1.0), 1.0))
            b_max = np.where(th > 1e-12, 2.0 * (np.sin(0.5 * th) / np.where(th > 0, th, 1.0)) ** 2, 0.5)
        low = Pz[:, 0] + np.minimum(Pz[:, 1], 0.0) * a_max[:, None] + np.minimum(Pz[:, 2], 0.0) * b_max[:, None]
        if self.basis == "general":
            low = low + np.minimum(Pz[:, 3], 0.0)
        return np.where(np.isfinite(low), low, -np.inf).min(axis=1)

    def lines(self, t):
        """Planned lines ``l(t) ∝ G(t)^-T l*``: (B, T, M, 3), unit (a, b) with the sign of ``normalise_lines``."""
        if self.lines_star is None:
            raise ValueError("this batch was planned without lines; pass initial_lines= and desired_lines=")
        G = self.collineation(t)
        bad = ~self.ok
        G[bad] = np.eye(3)  # normalised below, then set to NaN
        out = planned_lines(G, self.lines_star)
        out[bad] = np.nan
        return out


# ---------------------------------------------------------------------------------------
# the planner
# ---------------------------------------------------------------------------------------


def _degenerate(name, live, key):
    """Batched ``check_not_degenerate``: coincident points, then all points collinear (the scalar's order)."""
    coincide, pair, _ = degenerate_layouts(live[key])
    live.fail(coincide, lambda j: coincide_message(name, pair[j].tolist()))
    _, _, collinear = degenerate_layouts(live[key])
    live.fail(collinear, collinear_message(name))


def _plan_front(x0, xs, K, l0, ls, on_plane):
    """Checks of the data, the DLT and the planar model on B rows; returns the LiveRows still planned."""
    B = len(x0)
    M_lines = l0.shape[1]
    n_pts = int(on_plane.sum())
    P, O = on_plane, ~on_plane
    live = LiveRows(B)
    live["x0"], live["xs"], live["K"], live["l0"], live["ls"] = x0, xs, K, l0, ls
    nan_rows(live["x0"], "initial points", live)
    nan_rows(live["xs"], "desired points", live)
    if M_lines:
        nan_rows(live["l0"], "initial lines", live)
        nan_rows(live["ls"], "desired lines", live)
        at_inf = (np.linalg.norm(live["ls"][..., :2], axis=2) < 1e-12).any(axis=1) | (
            np.linalg.norm(live["l0"][..., :2], axis=2) < 1e-12).any(axis=1)
        live.fail(at_inf, "a line with a = b = 0 (the line at infinity) cannot be used")
    # Absurd magnitudes would overflow the batched arithmetic: the scalar planner says what it makes of them.
    huge = lambda k: (np.abs(live[k]) > 1e100).any(axis=(1, 2))  # noqa: E731
    live.defer(huge("x0") | huge("xs") | huge("l0") | huge("ls"))
    live["xs_P"], live["x0_P"] = live["xs"][:, P], live["x0"][:, P]
    if n_pts >= 2:
        _degenerate("desired points", live, "xs_P")
        _degenerate("current points", live, "x0_P")
    if len(live):
        G, rank, regular = estimate_collineations(live["xs_P"], live["x0_P"], live["ls"], live["l0"])
        live["G0"] = G
        # Near the scalar planner's rank thresholds it refuses in its own words; overflow (NaN) likewise.
        live.defer(~(rank >= _DLT_RANK_GUARD) | ~(regular >= _SINGULAR_GUARD) | ~np.isfinite(G).all(axis=(1, 2)))
    if len(live) and n_pts:
        def transfer(uv):
            h = homogeneous(uv) @ np.swapaxes(live["G0"], 1, 2)
            return h[..., :2] / h[..., 2:3]

        # The scalar planner refines a fit that misses by up to 3x PLANE_MODEL_PX, or refuses it.
        d = plane_model_distances(transfer, live["xs_P"], live["x0_P"])
        live.defer(d.max(axis=1) > PLANE_MODEL_PX * (1.0 - 1e-6))
    if len(live):
        live["Kinv"] = np.linalg.inv(live["K"])
        KinvT = np.swapaxes(live["Kinv"], 1, 2)
        live["ms"], live["m0"] = homogeneous(live["xs"]) @ KinvT, homogeneous(live["x0"]) @ KinvT
        live["ms_P"], live["m0_P"] = live["ms"][:, P], live["m0"][:, P]
        live["xs_O"], live["x0_O"] = live["xs"][:, O], live["x0"][:, O]
    return live


def _normalise_general(live, n_pts):
    """Exact scale and sign of H0 = K^-1 G0 K (docs/math.md §Scale normalisation), det H0 > 0."""
    H = live["Kinv"] @ live["G0"] @ live["K"]
    if n_pts:
        live["H0"], live["status"] = normalise_euclidean_homographies(H, live["ms_P"], live["m0_P"])
        live.fail(live["status"] == 1, RANK_DEFICIENT)
        live.fail(live["status"] == 2, SIGN_DISAGREES)
    else:
        H = H / np.linalg.svd(H, compute_uv=False)[:, 1, None, None]
        live["H0"] = H * np.sign(np.linalg.det(H))[:, None, None]
    live["G0"] = live["K"] @ live["H0"] @ live["Kinv"]
    live.fail(np.linalg.det(live["H0"]) <= 0,
              "the initial camera is behind the reference plane (det H0 = d/d* <= 0): the plane's "
              "points are seen from its back side; Prop. 3 needs both cameras on the same side")


def _start_check(live, motion, n_pts):
    """Props 1 and 2 keep only the exact part of G0: the path must still start at the initial plane points.

    ``live["Gstart"]`` is the path's G(0): A (Prop. 1) or I + Phi (Prop. 2).
    """
    if not n_pts or not len(live):
        return
    h = homogeneous(live["xs_P"]) @ np.swapaxes(live["Gstart"], 1, 2)
    miss = np.linalg.norm(h[..., :2] / h[..., 2:3] - live["x0_P"], axis=2).max(axis=1)
    other = "rotated" if motion == "translation" else "translated"
    live.fail(~(miss <= MOTION_MODEL_PX), lambda j: (
        f"the images are not related by a pure {motion}: the best pure-{motion} collineation "
        f"misses the initial plane points by {miss[j]:.1f} px (> MOTION_MODEL_PX = {MOTION_MODEL_PX} px); "
        f"the camera {other}: use motion='general'"))


def _plan_back(live, on_plane, motion, hint, N, probe=False):
    """From G0 to the ray basis: normalisation, decomposition or Props 1/2, off-plane points."""
    P, O = on_plane, ~on_plane
    n_pts, n_off = int(P.sum()), int(O.sum())
    if len(live) and motion == "general":
        _normalise_general(live, n_pts)
        if len(live):
            if n_pts:
                R0, t0, n, defer, cv_err = choose_decompositions(
                    live["H0"], live["G0"], live["K"], live["ms_P"], live["m0_P"], live["xs_O"], live["x0_O"], hint,
                    measure_opencv=not probe)
            else:
                R0, t0, n, defer, cv_err = choose_lines_only_decompositions(live["H0"], hint, measure_opencv=not probe)
            live["R0"], live["t0"], live["n_star"], live["cv_err"] = R0, t0, n, cv_err
            live.defer(defer)
        if len(live):
            live["Hk"], live["angle"] = general_basis(live["R0"], live["t0"], live["n_star"])
            live["e0"] = np.einsum("bij,bj->bi", live["K"], live["t0"])
    elif len(live) and motion == "rotation":
        Gk, live["angle"], _, live["status"], live["dev"] = rotation_basis(live["G0"])
        live["Hk"], live["Gstart"] = live["Kinv"][:, None] @ Gk @ live["K"][:, None], Gk[:, 0]
        live["e0"], live["n_star"] = np.zeros((len(live), 3)), np.broadcast_to(hint, (len(live), 3)).copy()
        for code in (1, 2, 3):
            live.fail(live["status"] == code, lambda j, c=code: rotation_refusal(c, float(live["dev"][j]), float(live["angle"][j])))
        _start_check(live, motion, n_pts)
    elif len(live):
        m_plane = live["ms_P"] if n_pts else np.broadcast_to([0.0, 0.0, 1.0], (len(live), 1, 3))
        Gk, t0, n, edge = translation_basis(live["G0"], live["K"], live["Kinv"], m_plane)
        live["Hk"], live["angle"] = live["Kinv"][:, None] @ Gk @ live["K"][:, None], np.zeros(len(live))
        live["e0"], live["n_star"], live["Gstart"] = np.einsum("bij,bj->bi", live["K"], t0), n, Gk[:, 0] + Gk[:, 1]
        live.defer(edge)  # a root at the edge of the scalar planner's merge threshold: let it decide
        _start_check(live, motion, n_pts)
    if len(live):
        live["tau_O"] = np.zeros((len(live), n_off))
        if n_off:
            _off_plane(live, motion, n_off)
    if len(live):
        tau = np.zeros((len(live), N))
        tau[:, O] = live["tau_O"]
        live["tau"] = tau
        live["scale"], live["depth_fallback"] = desired_scale(live["ms"], tau, live["n_star"])
    return live


def _off_plane(live, motion, n_off):
    """Epipole from the parallax (``epipole_from_parallax``) and tau_i (``parallax_coefficients``), batched.

    The epipole's direction comes from the images and its length and sign from K-hat t0, so
    that tau keeps its meaning ``(d* - n*^T X*)/Z*`` (docs/math.md §Image trajectories).
    """
    L = len(live)
    F0 = basis_coefficients(motion, live["angle"], np.zeros((L, 1)))[:, 0]
    live["G0p"] = np.einsum("bk,bkij->bij", F0, live["K"][:, None] @ live["Hk"] @ live["Kinv"][:, None])  # G(0)
    live["has_e"], live["e_img"] = np.zeros(L, bool), np.zeros((L, 3))
    if n_off >= 2:
        # A point without parallax is dropped by the scalar planner (a row-dependent count): left to it.
        live.defer((parallax_transfer(live["G0p"], live["xs_O"], live["x0_O"]) <= 1e-4).any(axis=1))
        if not len(live):
            return
        live["e_img"], spread = epipoles_from_parallax(live["G0p"], live["xs_O"], live["x0_O"])
        live["has_e"] = spread >= 1e-10  # all parallax lines coincide: the epipole is undetermined
        ns = np.linalg.norm(live["e0"], axis=1)
        live.defer(((spread >= 1e-12) & (spread < 1e-8)) | (np.abs(ns - 1e-12) < 1e-13))
        if not len(live):
            return
    e_scale, e_img = live["e0"], live["e_img"]
    ns = np.linalg.norm(e_scale, axis=1)
    use = live["has_e"] & (ns > 1e-12)
    sign = np.where(np.einsum("bi,bi->b", e_img, e_scale) >= 0, 1.0, -1.0)
    scaled = sign[:, None] * e_img * (ns / np.where(use, np.linalg.norm(e_img, axis=1), 1.0))[:, None]
    live["e0"] = e0 = np.where(use[:, None], scaled, e_scale)
    tau = parallax_coefficients_batch(live["G0p"], e0, live["xs_O"], live["x0_O"])
    live["tau_O"] = np.where((np.linalg.norm(e0, axis=1) > 0)[:, None], tau, 0.0)


def plan_image_paths_batch(
    initial,
    desired,
    K_hat,
    on_plane=None,
    motion: str = "general",
    timing: str = "min_acceleration",
    *,
    initial_lines=None,
    desired_lines=None,
    normal_hint=(0.0, 0.0, 1.0),
    agreement_px: float = 1e-9,
    xi=None,
    initial_conics=None,
    desired_conics=None,
):
    """Plan B episodes at once; row b equals ``plan_image_path`` on episode b.

    With ``xi`` > 0 (the assumed unified camera's mirror parameter) or conics, the rows are
    those of ``plan_image_path(..., UnifiedCamera(K_hat[b], xi))`` and the call goes to
    :func:`~vs_env.planning.catadioptric_batch.plan_catadioptric_paths_batch` (which returns
    a :class:`~vs_env.planning.catadioptric_batch.BatchCatadioptricPath`; ``agreement_px``
    and lines do not apply there). Otherwise, the pinhole planner:

    Parameters
    ----------
    initial, desired : (B, N, 2) pixels at t = 0 and t = 1.
    K_hat : (3, 3) or (B, 3, 3), the ASSUMED intrinsics.
    on_plane : (N,) bool shared by the batch, None = every point on the reference plane.
        At least 4 plane features (points, or points and lines) are needed; exactly 3 plane
        points with >= 8 points in all is the virtual plane (Section 8.3), planned row by row
        by the scalar planner.
    motion : "general" (Prop. 3) | "rotation" (Prop. 1) | "translation" (Prop. 2).
    timing : "min_acceleration" | "min_energy".
    initial_lines, desired_lines : (B, M, 3) homogeneous image lines of the plane (both or neither).
    normal_hint : (3,), as in ``plan_image_path``.
    agreement_px : the agreement with ``plan_image_path`` to keep a row in the batch (px for
        points and velocities per 1000 px/unit time, relative for depth ratios). Rows whose
        estimated disagreement is larger are planned by the scalar planner.
        ``float("inf")`` keeps every row the batch can decide.

    Returns
    -------
    BatchImagePath, with ``ok`` (B,), ``errors``/``reasons`` (the scalar planner's refusal of
    each row not ok: ValueError, or PlanningError for a path behind the camera) and
    ``fallback_rows``. Raises ValueError for input that is wrong for the whole batch (shapes,
    K-hat, choices, too few plane features).
    """
    if (xi is not None and xi != 0.0) or initial_conics is not None or desired_conics is not None:
        from vs_env.planning.catadioptric_batch import plan_catadioptric_paths_batch

        if initial_lines is not None or desired_lines is not None:
            raise ValueError("a unified camera takes line conics (initial_conics=, desired_conics=), not lines")
        return plan_catadioptric_paths_batch(initial, desired, K_hat, 0.0 if xi is None else xi, on_plane, motion, timing,
                                             initial_conics=initial_conics, desired_conics=desired_conics,
                                             normal_hint=normal_hint)
    x0, xs, K, on_plane, hint = check_batch_inputs(initial, desired, K_hat, on_plane, motion, timing, normal_hint)
    B, N = x0.shape[:2]
    have_lines = initial_lines is not None or desired_lines is not None
    if have_lines and (initial_lines is None or desired_lines is None):
        raise ValueError("lines need both initial_lines and desired_lines")
    l0 = as_batch(initial_lines, 3, "initial lines") if have_lines else np.zeros((B, 0, 3))
    ls = as_batch(desired_lines, 3, "desired lines") if have_lines else np.zeros((B, 0, 3))
    if l0.shape != ls.shape or l0.shape[0] != B:
        raise ValueError(f"initial and desired lines must both have shape (B, M, 3) with B = {B}: {l0.shape} vs {ls.shape}")
    M_lines = l0.shape[1]
    agreement_px = float(agreement_px)
    if not agreement_px > 0:
        raise ValueError(f"agreement_px must be positive (px), got {agreement_px}")

    scalar_on_plane = on_plane
    if motion == "rotation":
        on_plane = np.ones(N, dtype=bool)  # a rotation moves every point by the infinite homography
    n_pts = int(on_plane.sum())
    virtual = n_pts == 3 and M_lines == 0 and N >= 8 and motion != "rotation"
    if n_pts + M_lines < 4 and not virtual:
        raise ValueError(
            f"at least 4 reference-plane features are needed (points with on_plane=True, or lines), got {n_pts + M_lines}; "
            "with exactly 3 plane points and >= 8 points in all, the 3 define a virtual plane"
        )
    lines_star = ls if M_lines else None
    if virtual:
        # The 3-point virtual plane (a fundamental matrix and a nonlinear refinement per episode):
        # every row goes to the scalar planner, then joins the batch's evaluator.
        path = BatchImagePath(motion, timing, K, LiveRows(0), xs, lines_star, [None] * B)
        return _fallback(path, np.arange(B), x0, xs, K, l0, ls, scalar_on_plane, motion, timing, normal_hint, [None] * B)

    front = _plan_front(x0, xs, K, l0, ls, on_plane)
    # A probe: the same plan from a G0 moved by a relative _PROBE_STEP measures how much each
    # row's plan amplifies the rounding of G0 (which differs between the batched and the scalar
    # arithmetic). Rows whose estimated disagreement with the scalar planner exceeds
    # agreement_px, and rows whose decisions the probe flips, are left to the scalar planner.
    measure = np.isfinite(agreement_px)  # an unbounded agreement needs no probe
    probe = front.copy()
    if measure and len(probe):
        # One fixed direction for every row: a row's plan depends on its own data only.
        probe["G0"] = probe["G0"] * (1.0 + _PROBE_STEP * _PROBE_SIGNS)
    main = _plan_back(front, on_plane, motion, hint, N)
    probe = _plan_back(probe, on_plane, motion, hint, N, probe=True) if measure else main

    status_main, status_probe = row_status(main, B), row_status(probe, B)
    errors = [main.errors[b] if status_main[b] == FAIL and status_probe[b] == FAIL else None for b in range(B)]
    both = (status_main == OK) & (status_probe == OK)
    defer = ~both & ~((status_main == FAIL) & (status_probe == FAIL))
    path = BatchImagePath(motion, timing, K, main, xs, lines_star, errors)
    path.estimated_disagreement = np.full(B, np.nan)
    if measure and both.any():
        t = np.linspace(0.0, 1.0, 11)
        a = path.evaluate(t)
        b = BatchImagePath(motion, timing, K, probe, xs, lines_star, errors).evaluate(t)
        cv_err = np.zeros(B)
        if "cv_err" in main:
            cv_err[main.idx] = main["cv_err"]
        with np.errstate(invalid="ignore"):
            v_scale = np.maximum(np.abs(a[1]).max(axis=(1, 2, 3)) / 1e3, 1.0)
            sens_px = np.maximum(np.abs(a[0] - b[0]).max(axis=(1, 2, 3)),
                                 np.abs(a[1] - b[1]).max(axis=(1, 2, 3)) / v_scale) / _PROBE_STEP
            sens_rho = (np.abs(a[2] - b[2]) / np.abs(a[2])).max(axis=(1, 2)) / _PROBE_STEP
            px_scale = np.abs(a[0]).max(axis=(1, 2, 3))
            rounding = np.maximum(cv_err, _ROUNDING[motion])
            # Estimated disagreement: the rounding of G0 through the plan's sensitivity, and the
            # scalar planner's own decomposition error along its path.
            est_px = np.maximum(sens_px * rounding, cv_err * px_scale)
            est_rho = np.maximum(sens_rho * rounding, cv_err)
        agree = (est_px <= agreement_px / _SAFETY) & (est_rho <= agreement_px / _SAFETY)
        defer |= both & ~agree
        path.estimated_disagreement = np.where(both & agree, np.maximum(est_px, est_rho), np.nan)
    if both.any():
        _check_in_front(path, both & ~defer, defer, errors)
    return _fallback(path, np.flatnonzero(defer), x0, xs, K, l0, ls, scalar_on_plane, motion, timing, normal_hint, errors)


def _check_in_front(path, checked, defer, errors):
    """As the scalar planner: no planned point may cross the camera plane (CHECK_INSTANTS instants).

    Rows whose alpha_i(q) is certainly positive on [0, 1] need no sampling; a point within
    rounding of the camera plane is left to the scalar planner (``defer`` is updated).
    """
    from vs_env.planning.common import PlanningError

    t_check = np.linspace(0.0, 1.0, CHECK_INSTANTS)
    checked = checked & ~(path._alpha_lower_bound() > 1e-6)
    rows_c = np.flatnonzero(checked)
    if not len(rows_c):
        return
    alpha = path._subset(rows_c).alphas(t_check)
    with np.errstate(invalid="ignore"):
        low = alpha.min(axis=(1, 2))
    near = np.abs(low) <= 1e-9
    defer[rows_c[near]] = True
    bad = ~near & ~(alpha > 0).all(axis=(1, 2))
    for k in np.flatnonzero(bad):
        ti, pi = np.argwhere(~(alpha[k] > 0))[0]
        errors[rows_c[k]] = PlanningError(
            f"the planned path takes point {pi} behind the camera (Z <= 0) at t = {t_check[ti]:.3f}; "
            "the decomposition or K-hat is inconsistent with the images")


def _fallback(path, rows, x0, xs, K, l0, ls, on_plane, motion, timing, normal_hint, errors):
    """Plan ``rows`` with ``plan_image_path`` and put them in the batch; then refuse every row with an error."""
    from vs_env.cameras import PinholeCamera
    from vs_env.planning import PlanningError, plan_image_path

    path.fallback_rows = np.asarray(rows, int)
    for r in rows:
        kw = {"initial_lines": l0[r], "desired_lines": ls[r]} if l0.shape[1] else {}
        try:
            p = plan_image_path(x0[r], xs[r], PinholeCamera(K[r]), on_plane=on_plane, motion=motion,
                                timing=timing, normal_hint=normal_hint, **kw)
        except (PlanningError, ValueError) as exc:
            errors[r] = exc
            continue
        path._set_row(r, p)
    path.errors = errors
    path._refuse(np.array([e is not None for e in errors]))
    return path
