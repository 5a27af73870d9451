"""Batched pinhole planner: B episodes planned at once, no per-episode Python loop in the hot parts.

The scalar pipeline of :func:`vs_env.planning.plan_image_path` is the specification; each
step here is its stacked form over a leading episode axis B:

1. G0 from the plane points (and plane lines) by the float64 normalised DLT (Hartley &
   Zisserman, Alg. 4.2): the same row-normalised ``[x]x G x* = 0`` system as the scalar
   planner, solved by a batched SVD.
2. Scale and sign of G0 with K-hat: ``H0 = K^-1 G0 K / sigma_2`` and ``(H0 m*)_3 > 0``
   (docs/math.md §Scale normalisation).
3. The collineation path: Prop. 1 (rotation), Prop. 2 (translation) or Prop. 3 (general:
   the four ``H0 = R + t n^T`` by the SVD method of Ma, Soatto, Kosecka & Sastry,
   *An Invitation to 3-D Vision*, Alg. 5.2, then the visibility filter, the parallax test
   of off-plane points and the normal hint; docs/math.md §Proposition 3).
4. Off-plane points: the epipole from their parallax and their tau_i (Mezouar & Chaumette,
   eq. (28); docs/math.md §Image trajectories).

Every path is kept as a basis ``G(q) = sum_k f_k(q) G_k`` of four matrices per episode,
so that the image trajectories are one stacked product per instant grid:

- Prop. 3: ``G_k = K R0 [I, [r], [r]^2, R0^T t0 n*^T] K^-1`` with ``[r] = log(R0^T)``,
  ``f = (1, sin(q th)/th, (1 - cos(q th))/th^2, 1 - q)`` (Rodrigues; th = |r|);
- Prop. 1: ``G_k = A [I, g, g^2, g^3]``, ``f = (1, sin(q phi)/phi, (1 - cos(q phi))/phi^2, 0)``
  and ``dG/dq = A Gamma(q) g`` exactly as the scalar path writes it;
- Prop. 2: ``G_k = (I, Phi, 0, 0)``, ``f = (1, 1 - q, 0, 0)``.

The off-plane term ``tau_i (1 - q) e0`` rides on the ``1 - q`` basis vector.

Rows the batch hands to ``plan_image_path`` itself (``BatchImagePath.fallback_rows``; they
are then evaluated with the others):

- rows the batched arithmetic cannot decide as the scalar planner does: near its DLT rank
  thresholds, an exact rotation under Prop. 3, a parallax test or normal hint at its
  decision boundary, an off-plane point without parallax, a point within rounding of the
  camera plane;
- rows where the two planners' roundings would part by more than ``agreement_px``. Two
  things decide it: a probe (the same plan from G0 moved by a relative 1e-12 gives the
  plan's amplification of G0's rounding) and the accuracy of the OpenCV decomposition the
  scalar planner uses (Malis & Vargas' analytic formulas, recomputed here, lose up to
  four digits in some configurations, where the batch's SVD method does not).

In a vector env, ``agreement_px=float("inf")`` skips the probe and keeps nearly every row in
the batch (measured: within 2e-9 px of the scalar planner on random scenes with noise and a
wrong K-hat); the default 1e-9 px is the contract the oracle test holds the batch to. The
reference can be evaluated once per reset on the whole grid, or per step at each episode's
own instant with ``evaluate(t[:, None])``.

A row the scalar planner refuses (ValueError or PlanningError) comes out with
``ok[b] = False`` and the refusal's message in ``reasons[b]``; its trajectories are NaN.
The 3-point virtual plane (``nonplanar9``, Section 8.3: a fundamental matrix and a
nonlinear refinement per episode) is not batched: it raises ValueError.
"""

from __future__ import annotations

import numpy as np

from vs_env._checks import check_choice
from vs_env.geometry.decomposition import PARALLAX_DECISIVE
from vs_env.geometry.se3 import log_so3, skew
from vs_env.planning.collineation import MOTION_MODEL_TOL, PROP1_MARGIN_DEG
from vs_env.planning.common import MOTION_MODEL_PX
from vs_env.planning.timing import TIMING_LAWS, check_instants, timing_law

__all__ = ["plan_image_paths_batch", "BatchImagePath", "MOTIONS"]

MOTIONS = ("general", "rotation", "translation")

#: The planned path is checked on this many instants for points crossing the camera plane, as the scalar planner.
_CHECK_INSTANTS = 201
#: Rows x instants x points per evaluation chunk: the chunk's temporaries stay in the cache.
_CHUNK = 16384
#: The probe's relative step on G0 (one fixed sign pattern), and the relative rounding of G0
#: that it stands for, per proposition: the estimated disagreement of a row is its probe
#: response scaled by rounding / step.
_PROBE_STEP = 1e-12
_PROBE_SIGNS = np.array([[1.0, -1.0, 1.0], [-1.0, -1.0, 1.0], [1.0, 1.0, -1.0]])
_ROUNDING = {"general": 1e-15, "rotation": 1e-15, "translation": 3e-14}  # Prop. 2 adds a cubic's root (measured)
#: The estimate of the disagreement misses by up to ~10x on random scenes (measured): a row is
#: kept in the batch when the estimate is below agreement_px / _SAFETY.
_SAFETY = 3.0
#: Rows whose OpenCV decomposition (in the scalar planner) would be accurate to less than
#: this are left to the scalar planner, whatever agreement_px (see _opencv_decomposition_error).
_OPENCV_ERROR_GUARD = 1e-11
#: Rows whose DLT rank ratio sigma_8/sigma_1 falls below this are left to the scalar planner:
#: its own threshold is 1e-8, and the batched estimate of the ratio is only trusted well above it.
_DLT_RANK_GUARD = 1e-6
#: Rows whose parallax residual ratio or normal-hint margin lie this close to the scalar
#: planner's decision boundaries are left to it, so that rounding never flips a choice.
_DECISION_GUARD = 1e-6


class BatchImagePath:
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

    def __init__(self, motion, timing, ok, errors, fallback_rows, Gk, x_star, tau, e0, n_star,
                 Z_star_over_d, depth_fallback, angle, lines_star):
        self.motion, self.timing = motion, timing
        self.ok, self.errors = ok, errors
        self.fallback_rows = fallback_rows
        self.Gk = Gk  # (B, 4, 3, 3) basis of G(q)
        self.x_star = x_star
        self.tau, self.e0, self.n_star = tau, e0, n_star
        self.Z_star_over_d, self.depth_fallback = Z_star_over_d, depth_fallback
        self.angle = angle  # (B,) theta = |log R0^T| (Prop. 3) or phi (Prop. 1)
        self.lines_star = lines_star
        self._P = self._points_basis(Gk, x_star, e0, tau)

    @property
    def reasons(self) -> list:
        """The refusal message of each row not ok, None for the rows that have a plan."""
        return [None if e is None else str(e) for e in self.errors]

    def _refuse(self, rows) -> None:
        rows = np.asarray(rows, bool)
        self.ok = self.ok & ~rows
        for name in ("Gk", "tau", "e0", "n_star", "Z_star_over_d", "angle", "_P"):
            getattr(self, name)[rows] = np.nan

    def _set_row(self, b, Gk, angle, e0, n_star, tau, Z_star_over_d, depth_fallback) -> None:
        self.Gk[b], self.angle[b], self.e0[b], self.n_star[b] = Gk, angle, e0, n_star
        self.tau[b], self.Z_star_over_d[b], self.depth_fallback[b] = tau, Z_star_over_d, depth_fallback
        self._P[b] = self._points_basis(Gk[None], self.x_star[b:b + 1], e0[None], tau[None])[0]
        self.ok[b] = True

    def _points_basis(self, Gk, x_star, e0, tau):
        """P[b, k, c, i] = (G_k x*_i)_c, plus tau_i e0 on the (1 - q) slot."""
        hs = np.concatenate([x_star, np.ones(x_star.shape[:-1] + (1,))], axis=-1)
        P = np.einsum("bkcj,bij->bkci", Gk, hs)
        slot = {"general": 3, "translation": 1, "rotation": None}[self.motion]
        if slot is not None:
            P[:, slot] += e0[:, :, None] * tau[:, None, :]
        return P

    def _subset(self, rows):
        """The same paths, rows ``rows`` only (for checks on part of the batch)."""
        sub = object.__new__(BatchImagePath)
        sub.__dict__.update(self.__dict__)
        for name in ("ok", "Gk", "x_star", "tau", "e0", "n_star", "Z_star_over_d", "depth_fallback", "angle", "_P"):
            setattr(sub, name, getattr(self, name)[rows])
        return sub

    def _alpha_lower_bound(self):
        """(B,) a lower bound of every alpha_i(q), q in [0, 1], from the bounds of the coefficients.

        ``alpha = sum_k f_k(q) P_k,z`` with ``f = (1, a, b, 1 - q)``: ``a = sin(q th)/th`` lies in
        ``[0, a_max]`` and ``b = (1 - cos(q th))/th^2`` in ``[0, b_max]`` for th <= pi (Prop. 1
        has no ``1 - q`` term; Prop. 2's alpha is linear in q: its bound is exact).
        """
        Pz = self._P[:, :, 2]  # (B, 4, N)
        if self.motion == "translation":
            return np.minimum(Pz[:, 0], Pz[:, 0] + Pz[:, 1]).min(axis=1)
        th = self.angle
        with np.errstate(invalid="ignore", divide="ignore"):
            a_max = np.where(th > np.pi / 2, 1.0 / th, np.where(th > 1e-12, np.sin(th) / np.where(th > 0, th, 1.0), 1.0))
            b_max = np.where(th > 1e-12, 2.0 * (np.sin(0.5 * th) / np.where(th > 0, th, 1.0)) ** 2, 0.5)
        low = Pz[:, 0] + np.minimum(Pz[:, 1], 0.0) * a_max[:, None] + np.minimum(Pz[:, 2], 0.0) * b_max[:, None]
        if self.motion == "general":
            low = low + np.minimum(Pz[:, 3], 0.0)
        return np.where(np.isfinite(low), low, -np.inf).min(axis=1)

    @property
    def batch_size(self) -> int:
        return len(self.ok)

    @property
    def n_points(self) -> int:
        return self.x_star.shape[1]

    # -- coefficients f_k(q), df_k/dq ------------------------------------------------------

    def _instants(self, t):
        t = np.asarray(t, dtype=float)
        if t.ndim == 2:
            if t.shape[0] != self.batch_size:
                raise ValueError(f"per-row instants must have shape (B, T) with B = {self.batch_size}, got {t.shape}")
            flat, _ = check_instants(t.reshape(-1))
            t = flat.reshape(t.shape)
            q, dq = timing_law(self.timing)(t)
            return np.asarray(q, float), np.asarray(dq, float)
        t, scalar = check_instants(t)
        if scalar:
            raise ValueError("t must be a 1-D array of instants (T,) or (B, T); for one instant pass [t]")
        q, dq = timing_law(self.timing)(t)  # once for the shared grid
        shape = (self.batch_size, len(t))
        return np.broadcast_to(np.asarray(q, float), shape), np.broadcast_to(np.asarray(dq, float), shape)

    def _coefficients(self, q, derivative: bool, rows=slice(None), dq=None):
        """(b, T, 4) coefficients of the basis for G(q), or for dG/dt = dq dG/dq (given dq).

        ``sin(q th)/th`` and ``(1 - cos(q th))/th^2 = 2 (sin(q th/2)/th)^2`` are formed from the
        half angle, which stays accurate as th -> 0 (the scalar paths use np.sinc there).
        """
        F = np.zeros(q.shape + (4,))
        if self.motion == "translation":
            if derivative:
                F[..., 1] = -dq
            else:
                F[..., 0] = 1.0
                F[..., 1] = 1.0 - q
            return F
        th = self.angle[rows]
        small = th < 1e-6
        inv = 1.0 / np.where(small, 1.0, th)
        x = q * (0.5 * th)[:, None]
        sh, ch = np.sin(x), np.cos(x)
        a = sh * ch
        a *= (2.0 * inv)[:, None]  # sin(q th)/th
        b = sh * inv[:, None]
        b *= b
        b *= 2.0  # (1 - cos(q th))/th^2
        if small.any():  # th -> 0: the limits q and q^2/2
            a[small] = np.broadcast_to(q, a.shape)[small]
            b[small] = 0.5 * np.broadcast_to(q, b.shape)[small] ** 2
        if not derivative:
            F[..., 0] = 1.0
            F[..., 1] = a
            F[..., 2] = b
            if self.motion == "general":
                F[..., 3] = 1.0 - q
        elif self.motion == "general":
            F[..., 1] = (1.0 - 2.0 * sh * sh) * dq  # cos(q th)
            F[..., 2] = a * dq
            F[..., 3] = -dq
        else:  # Prop. 1: dG/dq = A Gamma(q) g = A (g + c1 g^2 + c2 g^3)
            F[..., 1] = dq
            F[..., 2] = a * dq
            F[..., 3] = b * dq
        return F

    # -- public ------------------------------------------------------------------------

    def evaluate(self, t, velocities: bool = True, depths: bool = True):
        """``(points, point_velocities, depth_ratios)`` on one grid: (B, T, N, 2), (B, T, N, 2), (B, T, N).

        One pass for all three, which share ``h(t) = G(t) x* + tau e(t)``; a part not asked
        for is None. Formulas of :class:`~vs_env.planning.PerspectiveImagePath`:
        ``x = h_xy/h_z``, ``x' = (h'_xy - x h'_z)/h_z``, ``rho = h_z Z*/d*``. The rows are
        processed in chunks small enough for the cache (a loop over chunks, not episodes).
        For a vector env stepping every episode at its own instant, pass t of shape (B, 1).
        """
        q, dq = self._instants(t)
        B, T = q.shape
        N = self.n_points
        pts = np.empty((B, T, N, 2))
        vel = np.empty((B, T, N, 2)) if velocities else None
        rho = np.empty((B, T, N)) if depths else None
        step = max(1, _CHUNK // (T * N))
        for s in range(0, B, step):
            sl = slice(s, min(s + step, B))
            P = self._P[sl].reshape(-1, 4, 3 * N)
            h = np.matmul(self._coefficients(q[sl], False, sl), P).reshape(-1, T, 3, N)
            iz = 1.0 / h[:, :, 2]
            x = pts[sl]
            np.multiply(h[:, :, 0], iz, out=x[..., 0])
            np.multiply(h[:, :, 1], iz, out=x[..., 1])
            if velocities:
                hd = np.matmul(self._coefficients(q[sl], True, sl, dq[sl]), P).reshape(-1, T, 3, N)
                v = vel[sl]
                for c in (0, 1):
                    np.multiply(x[..., c], hd[:, :, 2], out=v[..., c])
                    np.subtract(hd[:, :, c], v[..., c], out=v[..., c])
                    v[..., c] *= iz
            if depths:
                np.multiply(h[:, :, 2], self.Z_star_over_d[sl, None, :], out=rho[sl])
        return pts, vel, rho

    def points(self, t):
        """Planned pixels (B, T, N, 2)."""
        return self.evaluate(t, velocities=False, depths=False)[0]

    def point_velocities(self, t):
        """d/dt of :meth:`points` per unit of normalised time (corrected eq. (31)), (B, T, N, 2)."""
        return self.evaluate(t, depths=False)[1]

    def depth_ratios(self, t):
        """Estimated ``rho_i(t) = Z_i(t)/d*``, (B, T, N)."""
        return self.alphas(t) * self.Z_star_over_d[:, None, :]

    def alphas(self, t):
        """alpha_i(t) = Z_i(t)/Z*_i, (B, T, N)."""
        q, _ = self._instants(t)
        return np.matmul(self._coefficients(q, False), self._P[:, :, 2])

    def collineation(self, t):
        """G(t) at exact scale, (B, T, 3, 3)."""
        q, _ = self._instants(t)
        F = self._coefficients(q, False)
        B, T = F.shape[:2]
        return np.matmul(F, self.Gk.reshape(B, 4, 9)).reshape(B, T, 3, 3)

    def lines(self, t):
        """Planned lines ``l(t) ∝ G(t)^-T l*``: (B, T, M, 3), unit (a, b) with the sign of ``normalise_lines``."""
        if self.lines_star is None:
            raise ValueError("this batch was planned without lines; pass initial_lines= and desired_lines=")
        from vs_env.cameras import normalise_lines

        G = self.collineation(t)
        # G^-T = cof(G) / det G; the cofactor columns are cross products of G's columns.
        g1, g2, g3 = G[..., :, 0], G[..., :, 1], G[..., :, 2]
        cof = np.stack([np.cross(g2, g3), np.cross(g3, g1), np.cross(g1, g2)], axis=-1)
        cof *= np.sign(np.linalg.det(G))[..., None, None]
        ls = self.lines_star  # (B, M, 3)
        l = np.einsum("btij,bmj->btmi", cof, ls)
        bad = ~self.ok
        if bad.any():
            l[bad] = 1.0  # normalised below, then set to NaN
        out = normalise_lines(l)
        out[bad] = np.nan
        return out


# ---------------------------------------------------------------------------------------
# the planner
# ---------------------------------------------------------------------------------------


class _Live:
    """The rows still being planned: their original indices and their per-row arrays."""

    def __init__(self, B):
        self.idx = np.arange(B)
        self.errors: list = [None] * B
        self.fallback: list = []
        self.a: dict = {}

    def __getitem__(self, k):
        return self.a[k]

    def __setitem__(self, k, v):
        self.a[k] = v

    def _remove(self, mask):
        keep = ~mask
        self.idx = self.idx[keep]
        for k, v in self.a.items():
            self.a[k] = v[keep]

    def fail(self, mask, message, error=ValueError):
        """Rows of ``mask`` are refused; ``message`` is a string or a function of the live row."""
        mask = np.asarray(mask, bool)
        if not mask.any():
            return
        for j in np.flatnonzero(mask):
            self.errors[self.idx[j]] = error(message(j) if callable(message) else message)
        self._remove(mask)

    def defer(self, mask):
        """Rows of ``mask`` go to the scalar planner."""
        mask = np.asarray(mask, bool)
        if mask.any():
            self.fallback.extend(self.idx[mask].tolist())
            self._remove(mask)

    def __len__(self):
        return len(self.idx)

    def copy(self):
        other = _Live(0)
        other.idx, other.errors, other.fallback = self.idx.copy(), list(self.errors), list(self.fallback)
        other.a, other.motion = dict(self.a), self.motion
        return other


def _homog(x):
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)


def _nan_rows(x, name, live):
    bad = ~np.isfinite(x).all(axis=-1)  # (L, n)
    live.fail(bad.any(axis=1), lambda j: f"{name} has NaN or inf values (rows {np.flatnonzero(bad[j]).tolist()}); "
                                         "every feature must be measured")


def _degenerate(name, live, key):
    """Batched ``check_not_degenerate``: coincident points, then all points collinear."""
    uv = live[key]
    n = uv.shape[1]
    if n >= 2:
        spread = np.ptp(uv, axis=1).max(axis=1)
        tol = 1e-9 * np.maximum(spread, 1.0)
        d = np.linalg.norm(uv[:, :, None, :] - uv[:, None, :, :], axis=-1)
        d[:, np.arange(n), np.arange(n)] = np.inf
        flat = d.reshape(len(uv), -1)
        amin = flat.argmin(axis=1)
        bad = flat[np.arange(len(uv)), amin] <= tol

        def msg(j):
            i, k = np.unravel_index(amin[j], (n, n))
            return f"{name}: points {min(i, k)} and {max(i, k)} coincide; distinct points are needed"

        live.fail(bad, msg)
        uv = live[key]
    if n >= 3:
        centred = uv - uv.mean(axis=1, keepdims=True)
        sv = np.linalg.svd(centred, compute_uv=False)
        live.fail(sv[:, -1] <= 1e-9 * np.maximum(sv[:, 0], 1e-300),
                  f"{name}: all points are collinear; a homography needs 4 points with no 3 on a line")


def _conditioning(uv):
    """Batched Hartley similarity: (L, n, 2) -> (L, 3, 3)."""
    c = uv.mean(axis=1)
    d = np.linalg.norm(uv - c[:, None, :], axis=-1).mean(axis=1)
    s = np.where(d > 0, np.sqrt(2.0) / np.where(d > 0, d, 1.0), 1.0)
    T = np.zeros((len(uv), 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, 0, 2], T[:, 1, 2] = -s * c[:, 0], -s * c[:, 1]
    T[:, 2, 2] = 1.0
    return T


def _dlt(live, n_pts, n_lines):
    """Batched ``estimate_collineation`` (no RANSAC): live['G0'], unit Frobenius norm, any sign.

    The system is the scalar one: per point the three rows of ``[x]x (I3 kron x*^T)``, per
    line those of ``[l*]x (l^T kron I3)``, each row normalised, in Hartley-conditioned
    coordinates. Rows near the scalar planner's rank thresholds (sigma_8/sigma_1 < 1e-8, a
    singular fit sigma_3/sigma_1 < 1e-9) are deferred to it, so it refuses them in its words.
    """
    xs, x0, ls, l0 = live["xs_P"], live["x0_P"], live["ls"], live["l0"]
    if n_pts >= 2:
        anchor_s, anchor_d = xs, x0
    else:
        def feet(l):
            n2 = l[..., 0] ** 2 + l[..., 1] ** 2
            return np.stack([-l[..., 0] * l[..., 2] / n2, -l[..., 1] * l[..., 2] / n2], axis=-1)

        anchor_s, anchor_d = feet(ls), feet(l0)
    Ts, Td = _conditioning(anchor_s), _conditioning(anchor_d)
    L = len(live)
    src = _homog(xs) @ Ts.transpose(0, 2, 1)
    dst = _homog(x0) @ Td.transpose(0, 2, 1)
    rows = []
    if n_pts:
        kron = np.einsum("jl,bnk->bnjlk", np.eye(3), src).reshape(L, n_pts, 3, 9)
        rows.append(np.einsum("bnij,bnjk->bnik", skew(dst), kron))
    if n_lines:
        # Lines transform contravariantly, l' = T^-T l; each gives [l*]x G^T l = 0.
        lsc = ls @ np.linalg.inv(Ts)
        ldc = l0 @ np.linalg.inv(Td)
        GTl = np.einsum("bni,jk->bnjik", ldc, np.eye(3)).reshape(L, n_lines, 3, 9)
        rows.append(np.einsum("bnij,bnjk->bnik", skew(lsc), GTl))
    A = np.concatenate(rows, axis=1).reshape(L, -1, 9)
    with np.errstate(over="ignore", invalid="ignore"):
        A = A / np.maximum(np.linalg.norm(A, axis=2, keepdims=True), 1e-300)
    # Absurd pixel values overflow the conditioned system: the scalar planner says what it makes of them.
    finite = np.isfinite(A).all(axis=(1, 2))
    if not finite.all():
        live.defer(~finite)
        A, Ts, Td, L = A[finite], Ts[finite], Td[finite], len(live)
        if not L:
            return
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    live["Gc"], live["Ts"], live["Td"] = Vt[:, -1].reshape(L, 3, 3), Ts, Td
    live.defer(sv[:, 7] < _DLT_RANK_GUARD * sv[:, 0])
    if not len(live):
        return
    svg = np.linalg.svd(live["Gc"], compute_uv=False)
    live.defer(svg[:, 2] < 1e-7 * svg[:, 0])
    Gc = live["Gc"]
    Gc = Gc / np.linalg.norm(Gc, axis=(1, 2), keepdims=True)
    G = np.linalg.solve(live["Td"], Gc @ live["Ts"])
    live["G0"] = G / np.linalg.norm(G, axis=(1, 2), keepdims=True)


def _normalise_general(live, n_pts):
    """Exact scale and sign of H0 = K^-1 G0 K (docs/math.md §Scale normalisation), det H0 > 0."""
    K, Kinv = live["K"], live["Kinv"]
    H = Kinv @ live["G0"] @ K
    sv = np.linalg.svd(H, compute_uv=False)
    if n_pts:
        with np.errstate(divide="ignore", invalid="ignore"):
            live["H0"] = H / sv[:, 1, None, None]
        live.fail(sv[:, 1] <= 1e-12 * np.maximum(sv[:, 0], 1e-300),
                  "the homography is rank-deficient (sigma_2 = 0); it cannot be normalised")
        H = live["H0"]
        s = np.einsum("bij,bnj,bni->bn", H, live["ms_P"], live["m0_P"])
        neg, pos = np.all(s < 0, axis=1), np.all(s > 0, axis=1)
        H = np.where(neg[:, None, None], -H, H)
        live["H0"] = H
        live.fail(~(neg | pos), "the plane points disagree on the homography's sign: with this collineation some of them "
                                "would lie behind the camera (wrong point correspondences or points off the plane?)")
    else:
        H = H / sv[:, 1, None, None]
        live["H0"] = H * np.sign(np.linalg.det(H))[:, None, None]
    live["G0"] = live["K"] @ live["H0"] @ live["Kinv"]
    live.fail(np.linalg.det(live["H0"]) <= 0,
              "the initial camera is behind the reference plane (det H0 = d/d* <= 0): the plane's "
              "points are seen from its back side; Prop. 3 needs both cameras on the same side")


def _decompositions(H):
    """The four ``H = R + t n^T`` of normalised H (L, 3, 3) by the SVD method (Ma et al., Alg. 5.2).

    With ``H^T H = V diag(s3^2, 1, s1^2) V^T`` (ascending),
    ``u_{1,2} = (sqrt(1 - s3^2) v1 +- sqrt(s1^2 - 1) v3) / sqrt(s1^2 - s3^2)``,
    ``R = [H v2, H u, H v2 x H u] [v2, u, v2 x u]^T``, ``n = v2 x u``, ``t = (H - R) n``,
    and the opposites (t, n) -> (-t, -n). Returns R (L, 4, 3, 3), t and n (L, 4, 3), and
    the gap ``s1^2 - s3^2`` (zero for a rotation, where n is unobservable).
    """
    w, V = np.linalg.eigh(np.swapaxes(H, 1, 2) @ H)
    s3, s1 = w[:, 0], w[:, 2]
    gap = s1 - s3
    v1, v2, v3 = V[:, :, 2], V[:, :, 1], V[:, :, 0]
    a = np.sqrt(np.maximum(1.0 - s3, 0.0))[:, None]
    b = np.sqrt(np.maximum(s1 - 1.0, 0.0))[:, None]
    root = np.sqrt(np.where(gap > 0, gap, 1.0))[:, None]
    Rs, ts, ns = [], [], []
    Hv2 = np.einsum("bij,bj->bi", H, v2)
    for sign in (1.0, -1.0):
        u = (a * v1 + sign * b * v3) / root
        Hu = np.einsum("bij,bj->bi", H, u)
        n = np.cross(v2, u)
        U = np.stack([v2, u, n], axis=2)
        Wm = np.stack([Hv2, Hu, np.cross(Hv2, Hu)], axis=2)
        R = Wm @ np.swapaxes(U, 1, 2)
        t = np.einsum("bij,bj->bi", H - R, n)
        Rs += [R, R]
        ts += [t, -t]
        ns += [n, -n]
    return np.stack(Rs, 1), np.stack(ts, 1), np.stack(ns, 1), gap


def _opencv_decomposition_error(H, R4, t4, n4):
    """``max |R^T R - I|`` of the rotations that the scalar planner's OpenCV call would return.

    The scalar planner decomposes with ``cv2.decomposeHomographyMat``: the analytic method of
    Malis & Vargas (INRIA RR-6303, 2007), which builds n* from the minors of
    ``S = H^T H - I`` (on the row or column of the largest |S_ii|) and
    ``R = H (I - (2/v) t_e n^T)``. In some configurations it loses several digits (its R
    is then orthonormal to 1e-12 only, and the scalar plan carries that error along its
    path, up to a few 1e-9 px). Recomputing those formulas here measures the loss: the
    rows where it is large are planned by the scalar planner itself, whose result the
    batch cannot reproduce to rounding there. H (L, 3, 3) normalised; returns (L,).
    """
    S = np.swapaxes(H, 1, 2) @ H - np.eye(3)
    others = ((1, 2), (0, 2), (0, 1))

    def neg_minor(i, j):
        (r1, r2), (c1, c2) = others[i], others[j]
        return S[:, r1, c2] * S[:, r2, c1] - S[:, r1, c1] * S[:, r2, c2]

    with np.errstate(invalid="ignore"):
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
            # Its loss: orthogonality of R, and the distance to the nearest accurate solution.
            dist = np.abs(R[:, None] - R4).max(axis=(2, 3)) + np.abs(t[:, None] - t4).max(axis=2) + np.abs(n[:, None] - n4).max(axis=2)
            worst = np.maximum(worst, np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2)))
            worst = np.maximum(worst, dist.min(axis=1))
    return np.where(np.isfinite(worst), worst, np.inf)


def _decompose(live, hint, n_off, measure_opencv=True):
    """Batched ``decompose_collineation``: visibility filter, parallax test, normal hint."""
    H = live["H0"]
    R, t, n, gap = _decompositions(H)
    live["R4"], live["t4"], live["n4"] = R, t, n
    # An exact rotation (n unobservable) or a vanishing translation: the scalar planner's
    # special cases pick a candidate by its order, which is OpenCV's: left to it.
    live.defer((gap < 1e-9) | (np.linalg.norm(t, axis=2).max(axis=1) < 1e-9))
    if not len(live):
        return
    R, t, n = live["R4"], live["t4"], live["n4"]
    # cv2.filterHomographyDecompByVisibleRefpoints: n^T m* > 0 and (R n)^T m > 0 for every plane
    # point, with the points rounded to float32 as the scalar planner hands them to OpenCV.
    ms = live["ms_P"][..., :2].astype(np.float32).astype(float)
    m0 = live["m0_P"][..., :2].astype(np.float32).astype(float)
    Rn = np.einsum("bkij,bkj->bki", R, n)
    d_prev = np.einsum("bnj,bkj->bkn", ms, n[..., :2]) + n[..., 2:3]
    d_curr = np.einsum("bnj,bkj->bkn", m0, Rn[..., :2]) + Rn[..., 2:3]
    near = (np.abs(d_prev) < 1e-9).any(axis=(1, 2)) | (np.abs(d_curr) < 1e-9).any(axis=(1, 2))
    visible = (d_prev > 0).all(axis=2) & (d_curr > 0).all(axis=2)  # (L, 4)
    # None visible (a wrong K-hat): the solutions with the fewest violations, as the scalar planner.
    mhs, mh0 = live["ms_P"], live["m0_P"]
    bad = (np.einsum("bnj,bkj->bkn", mhs, n) <= 0).sum(axis=2) + (np.einsum("bnj,bkj->bkn", mh0, Rn) <= 0).sum(axis=2)
    fewest = bad == bad.min(axis=1, keepdims=True)
    none = ~visible.any(axis=1)
    cand = np.where(none[:, None], fewest, visible)
    live["visibility_fallback"] = none
    hint_dot = np.where(cand, n @ hint, -np.inf)
    by_hint = hint_dot.argmax(axis=1)
    srt = np.sort(hint_dot, axis=1)
    tie = (cand.sum(axis=1) > 1) & (np.abs(srt[:, -1] - srt[:, -2]) < _DECISION_GUARD)
    choice = by_hint
    undecided = np.zeros(len(live), bool)
    if n_off:
        # The parallax test: the epipole K t that makes x_j(0), G0 x*_j and itself collinear.
        e = np.einsum("bij,bkj->bki", live["K"], t)
        e = e / np.linalg.norm(e, axis=2, keepdims=True)
        a = _homog(live["x0_O"])
        bb = _homog(live["xs_O"]) @ np.swapaxes(live["G0"], 1, 2)
        a = a / np.linalg.norm(a, axis=2, keepdims=True)
        bb = bb / np.linalg.norm(bb, axis=2, keepdims=True)
        res = np.abs(np.einsum("bnj,bkj->bkn", np.cross(a, bb), e)).sum(axis=2)
        res = np.where(cand, res, np.inf)
        best = res.argmin(axis=1)
        rs = np.sort(res, axis=1)
        multi = cand.sum(axis=1) > 1
        decisive = multi & (rs[:, 1] > PARALLAX_DECISIVE * rs[:, 0])
        # Within rounding of the decision threshold the scalar planner decides.
        undecided = multi & (np.abs(rs[:, 1] - PARALLAX_DECISIVE * rs[:, 0]) <= _DECISION_GUARD * rs[:, 1])
        choice = np.where(decisive, best, by_hint)
        tie &= ~decisive
    live["choice"] = choice
    # OpenCV's rotation branch (max |S| < 0.001) hands the scalar planner the SVD method used here.
    H = live["H0"]
    S = np.abs(np.swapaxes(H, 1, 2) @ H - np.eye(3)).max(axis=(1, 2))
    live["cv_err"] = np.zeros(len(live))
    if measure_opencv:
        live["cv_err"] = np.where(S >= 1e-3, _opencv_decomposition_error(H, live["R4"], live["t4"], live["n4"]), 0.0)
    live.defer(near | tie | undecided | (live["cv_err"] > _OPENCV_ERROR_GUARD))
    k = live["choice"]
    rows = np.arange(len(live))
    live["R0"], live["t0"], live["n_star"] = live["R4"][rows, k], live["t4"][rows, k], live["n4"][rows, k]


def _general_basis(R0, t0, n_star, K, Kinv):
    """Prop. 3 basis ``K R0 [I, [r], [r]^2] K^-1`` and ``K t0 n*^T K^-1``, and th = |r|, r = log(R0^T)."""
    r = log_so3(np.swapaxes(R0, 1, 2))
    W = skew(r)
    KR = K @ R0
    Gk = np.stack([KR @ Kinv, KR @ W @ Kinv, KR @ W @ W @ Kinv,
                   K @ (t0[:, :, None] * n_star[:, None, :]) @ Kinv], axis=1)
    return Gk, np.linalg.norm(r, axis=1)


def _rotation_basis(live, hint):
    """Prop. 1 from G0 (any scale and sign), as ``RotationPath``; refusals in its words."""
    G0 = live["G0"]
    D0 = np.linalg.det(G0)
    live.fail(np.abs(D0) < 1e-300, "G0 is singular; a pure rotation gives an invertible collineation")
    G0 = live["G0"]
    A = G0 / np.cbrt(np.linalg.det(G0))[:, None, None]
    dev = np.abs(np.abs(np.linalg.eigvals(A)) - 1.0).max(axis=1)
    live["A"] = A
    live.fail(dev > MOTION_MODEL_TOL, lambda j: (
        f"the images are not related by a pure rotation (eigenvalues of G0/det^(1/3) are off the unit "
        f"circle by {dev[j]:.3f} > {MOTION_MODEL_TOL}); the camera translated: use motion='general'"))
    A = live["A"]
    M = 0.5 * (A - np.linalg.inv(A))
    sin_phi = np.sqrt(np.maximum(-0.5 * np.trace(M @ M, axis1=1, axis2=2), 0.0))
    cos_phi = 0.5 * (np.trace(A, axis1=1, axis2=2) - 1.0)
    phi = np.arctan2(sin_phi, cos_phi)
    live["phi"], live["M"] = phi, M
    deg = np.degrees(phi)
    live.fail(deg > 180.0 - PROP1_MARGIN_DEG, lambda j: (
        f"the rotation is {deg[j]:.2f}°, within {PROP1_MARGIN_DEG}° of 180°: there G0 does not "
        "determine the rotation path (Prop. 1 is ill-conditioned like 1/(pi - phi)); "
        "use motion='general', which decomposes G0 with K-hat"))
    A, phi = live["A"], live["phi"]
    g = -live["M"] / np.sinc(phi / np.pi)[:, None, None]
    Ag = A @ g
    Ag2 = Ag @ g
    live["Gk"] = np.stack([A, Ag, Ag2, Ag2 @ g], axis=1)
    live["angle"] = phi
    L = len(live)
    live["e0"] = np.zeros((L, 3))
    live["n_star"] = np.broadcast_to(hint, (L, 3)).copy()


def _translation_basis(live, n_pts):
    """Prop. 2 from G0 (any scale and sign), as ``TranslationPath``; refusals in its words."""
    G0 = live["G0"]
    L = len(live)
    T0, D0 = np.trace(G0, axis1=1, axis2=2), np.linalg.det(G0)
    # np.roots of 2 a^3 - T0 a^2 + D0: the eigenvalues of its companion matrix.
    C = np.zeros((L, 3, 3))
    C[:, 0, 0], C[:, 0, 2] = T0 / 2.0, -D0 / 2.0
    C[:, 1, 0] = C[:, 2, 1] = 1.0
    roots = np.real(np.linalg.eigvals(C))  # (L, 3)
    nG = np.linalg.norm(G0, axis=(1, 2))
    shifted = G0[:, None] - roots[:, :, None, None] * np.eye(3)
    score = np.linalg.svd(shifted, compute_uv=False)[..., 1] / nG[:, None]
    best = roots[np.arange(L), score.argmin(axis=1)]
    gap = np.abs(roots - best[:, None])
    close = gap <= 1e-4 * np.abs(best)[:, None]
    # A root at the edge of the scalar planner's merge threshold: let it decide.
    edge = (np.abs(gap - 1e-4 * np.abs(best)[:, None]) <= 1e-9 * np.abs(best)[:, None]).any(axis=1)
    alpha0 = (roots * close).sum(axis=1) / close.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        Phi = G0 / alpha0[:, None, None] - np.eye(3)
    live["Phi"] = Phi
    live.defer(edge | ~np.isfinite(Phi).all(axis=(1, 2)))  # or a vanishing root
    if not len(live):
        return
    G0, Phi, L = live["G0"], live["Phi"], len(live)
    K, Kinv = live["K"], live["Kinv"]
    U, s, Vt = np.linalg.svd(Kinv @ Phi @ K)
    t0 = U[:, :, 0] * s[:, :1]
    n = Vt[:, 0]
    m_plane = live["ms_P"] if n_pts else np.broadcast_to([0.0, 0.0, 1.0], (L, 1, 3))
    flip = np.einsum("bnj,bj->bn", m_plane, n).mean(axis=1) < 0
    t0 = np.where(flip[:, None], -t0, t0)
    n = np.where(flip[:, None], -n, n)
    still = s[:, 0] < 1e-12
    t0 = np.where(still[:, None], 0.0, t0)
    n = np.where(still[:, None], [0.0, 0.0, 1.0], n)
    Phi = K @ (t0[:, :, None] * n[:, None, :]) @ Kinv
    Gk = np.zeros((L, 4, 3, 3))
    Gk[:, 0] = np.eye(3)
    Gk[:, 1] = Phi
    live["Gk"], live["angle"] = Gk, np.zeros(L)
    live["e0"] = np.einsum("bij,bj->bi", K, t0)
    live["n_star"] = n
    if n_pts:
        h = _homog(live["xs_P"]) @ np.swapaxes(np.eye(3) + Phi, 1, 2)
        miss = np.linalg.norm(h[..., :2] / h[..., 2:3] - live["x0_P"], axis=2).max(axis=1)
        live.fail(miss > MOTION_MODEL_PX, lambda j: (
            f"the images are not related by a pure translation: the best pure-translation collineation "
            f"misses the initial plane points by {miss[j]:.1f} px (> MOTION_MODEL_PX = {MOTION_MODEL_PX} px); "
            "the camera rotated: use motion='general'"))


def _off_plane(live, n_off):
    """Epipole from the parallax (``epipole_from_parallax``) and tau_i (``parallax_coefficients``).

    The epipole's direction comes from the images and its length and sign from K-hat t0, so
    that tau keeps its meaning ``(d* - n*^T X*)/Z*`` (docs/math.md §Image trajectories).
    """
    Gk = live["Gk"]
    live["G0p"] = Gk[:, 0] + Gk[:, 3] if live.motion == "general" else Gk[:, 0] + Gk[:, 1]  # G(0)
    live["has_e"] = np.zeros(len(live), bool)
    live["e_img"] = np.zeros((len(live), 3))
    if n_off >= 2:
        h = _homog(live["xs_O"]) @ np.swapaxes(live["G0p"], 1, 2)
        parallax = np.linalg.norm(h[..., :2] / h[..., 2:3] - live["x0_O"], axis=2)
        # A point without parallax is dropped by the scalar planner (a row-dependent count): left to it.
        live.defer((parallax <= 1e-4).any(axis=1))
        if not len(live):
            return
        h = _homog(live["xs_O"]) @ np.swapaxes(live["G0p"], 1, 2)
        x0 = live["x0_O"]
        T = _conditioning(np.concatenate([x0, h[..., :2] / h[..., 2:3]], axis=1))
        a = _homog(x0) @ np.swapaxes(T, 1, 2)
        b = h @ np.swapaxes(T, 1, 2)
        lines = np.cross(a, b)
        lines /= np.linalg.norm(lines, axis=2, keepdims=True)
        _, sv, Vt = np.linalg.svd(lines)
        ratio = sv[:, 1] / sv[:, 0] if n_off >= 3 else np.ones(len(live))
        e = np.linalg.solve(T, Vt[:, -1][..., None])[..., 0]
        live["e_img"] = e / np.linalg.norm(e, axis=1, keepdims=True)
        live["has_e"] = ratio >= 1e-10  # all parallax lines coincide: the epipole is undetermined
        ns = np.linalg.norm(live["e0"], axis=1)
        live.defer(((ratio >= 1e-12) & (ratio < 1e-8)) | (np.abs(ns - 1e-12) < 1e-13))
        if not len(live):
            return
    e_scale, e_img = live["e0"], live["e_img"]
    ns = np.linalg.norm(e_scale, axis=1)
    use = live["has_e"] & (ns > 1e-12)
    sign = np.where(np.einsum("bi,bi->b", e_img, e_scale) >= 0, 1.0, -1.0)
    scaled = sign[:, None] * e_img * (ns / np.where(use, np.linalg.norm(e_img, axis=1), 1.0))[:, None]
    e0 = np.where(use[:, None], scaled, e_scale)
    live["e0"] = e0
    # tau = -(a . c)/(c . c), a = G0 x* x x, c = e0 x x: the least-squares a + tau c = 0.
    xc = _homog(live["x0_O"])
    av = np.cross(_homog(live["xs_O"]) @ np.swapaxes(live["G0p"], 1, 2), xc)
    cv = np.cross(e0[:, None, :], xc)
    cc = np.einsum("bij,bij->bi", cv, cv)
    tau = np.where(cc > 1e-300, -np.einsum("bij,bij->bi", av, cv) / np.where(cc > 1e-300, cc, 1.0), 0.0)
    live["tau_O"] = np.where((np.linalg.norm(e0, axis=1) > 0)[:, None], tau, 0.0)


def _desired_scale(rays, tau, n_star):
    """``Z*_i/d* = 1/(tau_i + n*^T m*_i)`` with the plane fallback of ``ImagePath._desired_scale``."""
    plane = np.einsum("bnj,bj->bn", rays, n_star)
    denom = tau + plane
    fallback = ~(denom > 1e-9)
    denom = np.where(fallback, plane, denom)
    return 1.0 / np.where(denom > 1e-9, denom, 1.0), fallback


def _as_batch(a, dim, name):
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric (B, N, {dim}) array: {exc}") from None
    if arr.ndim != 3 or arr.shape[2] != dim:
        raise ValueError(f"{name} must have shape (B, N, {dim}), got {arr.shape}")
    return arr


def _as_K(K_hat, B):
    try:
        K = np.array(K_hat, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"K_hat must be a numeric (3, 3) or (B, 3, 3) array: {exc}") from None
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (B, 3, 3))
    if K.shape != (B, 3, 3):
        raise ValueError(f"K_hat must have shape (3, 3) or (B, 3, 3) with B = {B}, got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("K_hat must be finite (no NaN or inf)")
    if not np.allclose(K[:, 2], [0.0, 0.0, 1.0], atol=1e-12):
        bad = np.flatnonzero(~np.isclose(K[:, 2], [0.0, 0.0, 1.0], atol=1e-12).all(axis=1)).tolist()
        raise ValueError(f"K_hat's last row must be [0, 0, 1] (rows {bad[:10]})")
    singular = (np.abs(np.linalg.det(K)) < 1e-12) | (np.linalg.cond(K) > 1e12)
    if singular.any():
        raise ValueError(f"K_hat is singular (rows {np.flatnonzero(singular)[:10].tolist()}): fx and fy must be non-zero")
    return np.ascontiguousarray(K)


def _plan_front(x0, xs, K, l0, ls, on_plane, motion):
    """Checks of the data and the DLT on B rows; returns the _Live of the rows still planned."""
    B, N = x0.shape[:2]
    M_lines = l0.shape[1]
    n_pts, n_off = int(on_plane.sum()), int((~on_plane).sum())
    live = _Live(B)
    live.motion = motion
    P, O = on_plane, ~on_plane
    live["x0"], live["xs"], live["K"], live["l0"], live["ls"] = x0, xs, K, l0, ls
    _nan_rows(live["x0"], "initial points", live)
    _nan_rows(live["xs"], "desired points", live)
    if M_lines:
        _nan_rows(live["l0"], "initial lines", live)
        _nan_rows(live["ls"], "desired lines", live)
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
        _dlt(live, n_pts, M_lines)
    if len(live):
        live["Kinv"] = np.linalg.inv(live["K"])
        KinvT = np.swapaxes(live["Kinv"], 1, 2)
        live["ms"] = _homog(live["xs"]) @ KinvT
        live["m0"] = _homog(live["x0"]) @ KinvT
        live["ms_P"], live["m0_P"] = live["ms"][:, P], live["m0"][:, P]
        live["xs_O"], live["x0_O"] = live["xs"][:, O], live["x0"][:, O]
    return live


def _plan_back(live, on_plane, motion, hint, N, M_lines, probe=False):
    """From G0 to the path basis: normalisation, decomposition or Props 1/2, off-plane points."""
    P, O = on_plane, ~on_plane
    n_pts, n_off = int(on_plane.sum()), int((~on_plane).sum())
    if len(live) and motion == "general":
        _normalise_general(live, n_pts)
        if len(live):
            if n_pts:
                _decompose(live, hint, n_off, measure_opencv=not probe)
            else:
                _lines_only_decompose(live, hint, measure_opencv=not probe)
        if len(live):
            live["Gk"], live["angle"] = _general_basis(live["R0"], live["t0"], live["n_star"], live["K"], live["Kinv"])
            live["e0"] = np.einsum("bij,bj->bi", live["K"], live["t0"])
    elif len(live) and motion == "rotation":
        _rotation_basis(live, hint)
    elif len(live):
        _translation_basis(live, n_pts)
    if len(live):
        live["tau_O"] = np.zeros((len(live), n_off))
        if n_off:
            _off_plane(live, n_off)
    if len(live):
        tau = np.zeros((len(live), N))
        tau[:, O] = live["tau_O"]
        live["tau"] = tau
        live["Zs"], live["depth_fallback"] = _desired_scale(live["ms"], tau, live["n_star"])

    return live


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
) -> BatchImagePath:
    """Plan B pinhole episodes at once; row b equals ``plan_image_path`` on episode b.

    Parameters
    ----------
    initial, desired : (B, N, 2) pixels at t = 0 and t = 1.
    K_hat : (3, 3) or (B, 3, 3), the ASSUMED intrinsics.
    on_plane : (N,) bool shared by the batch, None = every point on the reference plane.
        At least 4 plane features (points, or points and lines) are needed.
    motion : "general" (Prop. 3) | "rotation" (Prop. 1) | "translation" (Prop. 2).
    timing : "min_acceleration" | "min_energy".
    initial_lines, desired_lines : (B, M, 3) homogeneous image lines of the plane (both or neither).
    normal_hint : (3,), as in ``plan_image_path``.
    agreement_px : the agreement with ``plan_image_path`` to keep a row in the batch (px for
        points and velocities per 1000 px/unit time, relative for depth ratios). Rows whose
        estimated disagreement is larger (ill-conditioned plans, where the two planners'
        roundings, chiefly OpenCV's decomposition in the scalar one, part by more) are planned
        by the scalar planner. ``float("inf")`` keeps every row the batch can decide.

    Returns
    -------
    BatchImagePath, with ``ok`` (B,), ``errors``/``reasons`` (the scalar planner's refusal of
    each row not ok: ValueError, or PlanningError for a path behind the camera) and
    ``fallback_rows``. Raises ValueError for input that is wrong for the whole batch (shapes,
    K-hat, choices, too few plane features, the 3-point virtual plane).
    """
    from vs_env.cameras import PinholeCamera
    from vs_env.planning import PlanningError, plan_image_path

    check_choice(motion, MOTIONS, "motion")
    check_choice(timing, tuple(TIMING_LAWS), "timing law")
    x0 = _as_batch(initial, 2, "initial points")
    xs = _as_batch(desired, 2, "desired points")
    if x0.shape != xs.shape:
        raise ValueError(f"initial and desired points differ in shape: {x0.shape} vs {xs.shape}")
    B, N = x0.shape[:2]
    if B < 1:
        raise ValueError("the batch is empty: at least one episode (B >= 1) is needed")
    K = _as_K(K_hat, B)
    if on_plane is None:
        on_plane = np.ones(N, dtype=bool)
    on_plane = np.asarray(on_plane)
    if on_plane.shape != (N,):
        raise ValueError(f"on_plane must be a (N,) bool mask with N = {N} points, got shape {on_plane.shape}")
    on_plane = on_plane.astype(bool)
    have_lines = initial_lines is not None or desired_lines is not None
    if have_lines and (initial_lines is None or desired_lines is None):
        raise ValueError("lines need both initial_lines and desired_lines")
    l0 = _as_batch(initial_lines, 3, "initial lines") if have_lines else np.zeros((B, 0, 3))
    ls = _as_batch(desired_lines, 3, "desired lines") if have_lines else np.zeros((B, 0, 3))
    if l0.shape != ls.shape or l0.shape[0] != B:
        raise ValueError(f"initial and desired lines must both have shape (B, M, 3) with B = {B}: {l0.shape} vs {ls.shape}")
    hint = np.array(normal_hint, dtype=float)
    if hint.shape != (3,) or not np.all(np.isfinite(hint)) or np.linalg.norm(hint) == 0:
        raise ValueError(f"normal_hint must be a finite non-zero 3-vector, got {normal_hint!r}")
    hint = hint / np.linalg.norm(hint)
    M_lines = l0.shape[1]
    agreement_px = float(agreement_px)
    if not agreement_px > 0:
        raise ValueError(f"agreement_px must be positive (px), got {agreement_px}")

    scalar_on_plane = on_plane
    if motion == "rotation":
        on_plane = np.ones(N, dtype=bool)  # a rotation moves every point by the infinite homography
    n_pts, n_off = int(on_plane.sum()), int((~on_plane).sum())
    if n_pts == 3 and M_lines == 0 and N >= 8 and motion != "rotation":
        raise ValueError(
            "the 3-point virtual plane (3 plane points, >= 8 points: Section 8.3, e.g. the nonplanar9 target) "
            "is not batched: it needs a fundamental matrix and a nonlinear refinement per episode; "
            "plan those episodes with plan_image_path"
        )
    if n_pts + M_lines < 4:
        raise ValueError(
            f"at least 4 reference-plane features are needed (points with on_plane=True, or lines), got {n_pts + M_lines}; "
            "with exactly 3 plane points and >= 8 points in all, the 3 define a virtual plane"
        )

    front = _plan_front(x0, xs, K, l0, ls, on_plane, motion)
    # A probe: the same plan from a G0 moved by a relative _PROBE_STEP measures how much each
    # row's plan amplifies the rounding of G0 (which differs between the batched and the scalar
    # arithmetic). Rows whose estimated disagreement with the scalar planner exceeds
    # agreement_px, and rows whose decisions the probe flips (a refusal, a choice of
    # decomposition), are left to the scalar planner.
    probe = front.copy()
    measure = np.isfinite(agreement_px)  # an unbounded agreement needs no probe
    if measure and len(probe):
        # One fixed direction for every row: a row's plan depends on its own data only, not on
        # its place in the batch.
        probe["G0"] = probe["G0"] * (1.0 + _PROBE_STEP * _PROBE_SIGNS)
    main = _plan_back(front, on_plane, motion, hint, N, M_lines)
    probe = _plan_back(probe, on_plane, motion, hint, N, M_lines, probe=True) if measure else main

    status_main, status_probe = _status(main, B), _status(probe, B)
    errors = [main.errors[b] if status_main[b] == _FAIL and status_probe[b] == _FAIL else None for b in range(B)]
    both = (status_main == _OK) & (status_probe == _OK)
    defer = ~both & ~((status_main == _FAIL) & (status_probe == _FAIL))
    lines_star = ls if M_lines else None
    path = _assemble(main, motion, timing, B, xs, lines_star, errors)
    path.estimated_disagreement = np.full(B, np.nan)
    if measure and both.any():
        t = np.linspace(0.0, 1.0, 11)
        a = path.evaluate(t)
        b = _assemble(probe, motion, timing, B, xs, lines_star, errors).evaluate(t)
        cv_err = np.zeros(B)
        if "cv_err" in main.a:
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
        # As the scalar planner: no planned point may cross the camera plane (201 instants);
        # a point within rounding of the camera plane is left to the scalar planner.
        t_check = np.linspace(0.0, 1.0, _CHECK_INSTANTS)
        checked = both & ~defer
        # Rows whose alpha_i(q) is certainly positive on [0, 1] need no sampling.
        checked &= ~(path._alpha_lower_bound() > 1e-6)
        rows_c = np.flatnonzero(checked)
        alpha = path._subset(rows_c).alphas(t_check) if len(rows_c) else np.zeros((0, _CHECK_INSTANTS, N))
        with np.errstate(invalid="ignore"):
            low = alpha.min(axis=(1, 2)) if len(rows_c) else np.zeros(0)
        near = np.abs(low) <= 1e-9
        defer[rows_c[near]] = True
        bad = ~near & ~(alpha > 0).all(axis=(1, 2))
        for k in np.flatnonzero(bad):
            r = rows_c[k]
            ti, pi = np.argwhere(~(alpha[k] > 0))[0]
            errors[r] = PlanningError(
                f"the planned path takes point {pi} behind the camera (Z <= 0) at t = {t_check[ti]:.3f}; "
                "the decomposition or K-hat is inconsistent with the images")
    fallback = np.flatnonzero(defer)
    path.fallback_rows = fallback
    for r in fallback:
        kw = {"initial_lines": l0[r], "desired_lines": ls[r]} if M_lines else {}
        try:
            p = plan_image_path(x0[r], xs[r], PinholeCamera(K[r]), on_plane=scalar_on_plane, motion=motion,
                                timing=timing, normal_hint=normal_hint, **kw)
        except (PlanningError, ValueError) as exc:
            errors[r] = exc
            continue
        path._set_row(r, *_basis_of_scalar(p, motion, K[r], hint))
    path.errors = errors
    path._refuse(np.array([e is not None for e in errors]))
    return path


_OK, _FAIL, _DEFER = 0, 1, 2


def _status(live, B):
    s = np.full(B, _FAIL)
    s[live.idx] = _OK
    s[np.asarray(live.fallback, dtype=int)] = _DEFER
    return s


def _assemble(live, motion, timing, B, xs, lines_star, errors):
    """A BatchImagePath with the rows of ``live``; the others NaN until set or refused."""
    N = xs.shape[1]
    Gk = np.full((B, 4, 3, 3), np.nan)
    e0, n_star = np.full((B, 3), np.nan), np.full((B, 3), np.nan)
    tau, Zs = np.full((B, N), np.nan), np.full((B, N), np.nan)
    depth_fallback = np.zeros((B, N), bool)
    angle = np.full(B, np.nan)
    r = live.idx
    if len(r):
        Gk[r], e0[r], n_star[r], angle[r] = live["Gk"], live["e0"], live["n_star"], live["angle"]
        tau[r], Zs[r], depth_fallback[r] = live["tau"], live["Zs"], live["depth_fallback"]
    ok = np.zeros(B, bool)
    ok[r] = True
    return BatchImagePath(motion, timing, ok, list(errors), np.zeros(0, int), Gk, xs, tau, e0, n_star, Zs,
                          depth_fallback, angle, lines_star)


def _basis_of_scalar(p, motion, K, hint):
    """The basis of a scalar plan, from its public attributes: (Gk, angle, e0, n*, tau, Z*/d*, fallback)."""
    Kb, Kib = K[None], np.linalg.inv(K)[None]
    if motion == "general":
        R0, b0 = p.camera_path(np.zeros(1))
        Gk, angle = _general_basis(R0, b0, p.n_star[None], Kb, Kib)
        Gk, angle = Gk[0], angle[0]
    elif motion == "rotation":
        sub = _Live(1)
        sub["G0"], sub["K"], sub["Kinv"] = p.collineation(0.0)[None], Kb, Kib
        _rotation_basis(sub, hint)  # A = G(0) exactly: the same A, g0 and phi as the scalar path
        Gk, angle = sub["Gk"][0], sub["angle"][0]
    else:
        Gk = np.zeros((4, 3, 3))
        Gk[0], Gk[1] = np.eye(3), p.collineation(0.0) - np.eye(3)
        angle = 0.0
    return Gk, angle, p.e0, p.n_star, p.tau, p.Z_star_over_d, p.depth_fallback


def _lines_only_decompose(live, hint, measure_opencv=True):
    """Lines only (no plane point to test visibility): the solution with n* closest to the hint."""
    R, t, n, gap = _decompositions(live["H0"])
    live["R4"], live["t4"], live["n4"] = R, t, n
    dots = n @ hint
    srt = np.sort(dots, axis=1)
    H = live["H0"]
    # OpenCV's rotation branch (max |S| < 0.001) gives the scalar planner R = H, t = n = 0 here.
    S = np.abs(np.swapaxes(H, 1, 2) @ H - np.eye(3)).max(axis=(1, 2))
    live["cv_err"] = np.where(S >= 1e-3, _opencv_decomposition_error(H, R, t, n), 0.0) if measure_opencv else np.zeros(len(live))
    live.defer((gap < 1e-9) | (S < 2e-3) | (np.abs(srt[:, -1] - srt[:, -2]) < _DECISION_GUARD)
               | (live["cv_err"] > _OPENCV_ERROR_GUARD))
    k = live["n4"] @ hint
    k = k.argmax(axis=1)
    rows = np.arange(len(live))
    live["R0"], live["t0"], live["n_star"] = live["R4"][rows, k], live["t4"][rows, k], live["n4"][rows, k]
