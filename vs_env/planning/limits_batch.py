"""``plan_within_limits`` over a leading batch axis: B plans kept in the image and under the speed limits at once.

The rule is that of :mod:`vs_env.planning.constraints` (its module docstring: the rigid
model, the retreat along the optical axis, the time-scaling); this module is its one
implementation, over rows:

1. :func:`rigid_plans_batch`: the plans (:func:`~vs_env.planning.plan_image_paths_batch`,
   which hands the rows it cannot decide to ``plan_image_path``) and their rebuild as rigid
   paths (:func:`rebuild_rows`, ``X*_i = rho*_i K-hat^-1 [x*_i; 1]``, ``r0 = 2 log(R0^T R(1/2))``,
   checked against the plan's pixels to ``REBUILD_TOL`` of the image size);
2. :func:`limit_rows`: the check on the dense grid, the retreat search (one pass per value
   of the grid ``delta``, over the rows still searching: the smallest delta that keeps
   every point inside, or the one with the largest margin) and the time-scaling
   ``T = max(T_nominal, max |v_k| / v_max, max |w_k| / w_max)``.

The scalar :func:`~vs_env.planning.constraints.plan_within_limits` is ``plan_image_path``
followed by steps 1 (rebuild) and 2 at B = 1, and
:meth:`~vs_env.planning.constraints.RigidImagePath.from_plan` is :func:`rebuild_rows` at B = 1.
A row is evaluated on its own data only (no quantity is shared across rows), so a row's
result does not depend on the other rows of its batch.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from vs_env.cameras import PinholeCamera, homogeneous
from vs_env.geometry.se3 import log_so3, project_to_so3
from vs_env.planning.collineation import basis_coefficients
from vs_env.planning.rigid_model import (CHECK_INSTANTS, REBUILD_TOL, PlanCheck, PlanConstraints, _StartSpeedTiming,
                                         image_margin_px, rigid_offsets, rigid_path_pixels, rigid_path_points,
                                         rigid_rotations, rigid_twists)
from vs_env.planning.timing import check_instants, timing_law

__all__ = ["RigidRows", "ConstraintRows", "RowChecks", "RigidPlans", "rigid_plans_batch", "plan_within_limits_batch",
           "rebuild_rows", "rebuild_misses", "limit_rows", "required_margins", "law_code", "law_of",
           "ENERGY", "ACCELERATION", "START_SPEED", "OTHER"]

#: Timing laws of a row: q = t, the minimum-acceleration cubic, the start-speed cubic (``v0``), any other callable.
ENERGY, ACCELERATION, START_SPEED, OTHER = 0, 1, 2, 3
#: The instants of the rebuild check (as many as the scalar rebuild has always used).
REBUILD_INSTANTS = 21


def law_code(timing):
    """``(code, v0)`` of a timing law: a name of ``TIMING_LAWS``, a start-speed law or another callable."""
    if isinstance(timing, str):
        timing_law(timing)  # ValueError naming the law
        return (ENERGY, 0.0) if timing == "min_energy" else (ACCELERATION, 0.0)
    if isinstance(timing, _StartSpeedTiming):
        return START_SPEED, float(timing.v0)
    if callable(timing):
        return OTHER, 0.0
    raise ValueError(f"timing must be a law name or a callable t -> (q, dq/dt), got {timing!r}")


def law_of(code, v0, law=None):
    """The timing law of a row: a name, a start-speed law or the row's own callable (``law``)."""
    return {ENERGY: "min_energy", ACCELERATION: "min_acceleration"}.get(int(code)) or (
        _StartSpeedTiming(float(v0)) if code == START_SPEED else law)


class RigidRows:
    """B rigid image paths as arrays (the rows of :class:`~vs_env.planning.constraints.RigidImagePath`).

    ``K`` (B, 3, 3) K-hat, ``size`` (B, 2) image width and height, ``R0`` (B, 3, 3), ``r0``,
    ``t0`` (B, 3) (units of d*), ``X_star`` (B, N, 3), ``law`` (B,) codes with ``v0`` (B,) and
    ``laws`` (the callables of rows with code OTHER), ``retreat`` and ``duration`` (B,).
    """

    FIELDS = ("K", "size", "R0", "r0", "t0", "X_star", "law", "v0", "retreat", "duration")

    def __init__(self, K, size, R0, r0, t0, X_star, law, v0, retreat, duration, laws=None):
        self.K, self.size = np.asarray(K, float), np.asarray(size, float)
        self.R0, self.r0, self.t0 = np.asarray(R0, float), np.asarray(r0, float), np.asarray(t0, float)
        self.X_star = np.asarray(X_star, float)
        self.law, self.v0 = np.asarray(law, int), np.asarray(v0, float)
        self.retreat, self.duration = np.asarray(retreat, float), np.asarray(duration, float)
        self.laws = list(laws) if laws is not None else [None] * len(self.law)

    def __len__(self) -> int:
        return len(self.law)

    def take(self, rows) -> "RigidRows":
        """Rows ``rows`` (indices or a mask) only."""
        idx = np.arange(len(self))[rows]
        return RigidRows(*(getattr(self, f)[idx] for f in self.FIELDS), laws=[self.laws[i] for i in idx])

    def replace(self, **kw) -> "RigidRows":
        """A copy with some fields replaced (arrays of B rows)."""
        args = {f: kw.get(f, getattr(self, f)) for f in self.FIELDS}
        return RigidRows(**args, laws=kw.get("laws", self.laws))

    def put(self, rows, other: "RigidRows") -> None:
        """Rows ``rows`` (indices) take the rows of ``other``, in order."""
        for f in self.FIELDS:
            getattr(self, f)[rows] = getattr(other, f)
        for i, law in zip(np.asarray(rows).tolist(), other.laws):
            self.laws[i] = law

    @classmethod
    def of_paths(cls, paths) -> "RigidRows":
        """The rows of rigid paths (:class:`~vs_env.planning.constraints.RigidImagePath`)."""
        codes = [law_code(p.timing) for p in paths]
        return cls(np.stack([p.camera.K for p in paths]), [(p.camera.width, p.camera.height) for p in paths],
                   np.stack([p.R0 for p in paths]), np.stack([p.r0 for p in paths]), np.stack([p.t0 for p in paths]),
                   np.stack([p.X_star for p in paths]), [c for c, _ in codes], [v for _, v in codes],
                   [p.retreat for p in paths], [p.duration for p in paths],
                   laws=[p.timing if c == OTHER else None for p, (c, _) in zip(paths, codes)])

    # -- evaluation ---------------------------------------------------------------------------------

    def timing(self, t):
        """``(q, dq/dt)`` (B, T) of every row's law at instants t (T,) shared or (B, T) per row."""
        B = len(self)
        t = np.asarray(t, float)
        tt = check_instants(t.reshape(-1))[0].reshape(t.shape) if t.ndim == 2 else check_instants(t)[0][None]
        tt = np.broadcast_to(tt, (B, tt.shape[-1]))
        q, dq = np.empty(tt.shape), np.empty(tt.shape)
        for code in np.unique(self.law):
            m = self.law == code
            if code == ENERGY:
                q[m], dq[m] = tt[m], 1.0
            elif code == ACCELERATION:
                q[m], dq[m] = timing_law("min_acceleration")(tt[m])
            elif code == START_SPEED:
                q[m], dq[m] = _StartSpeedTiming(self.v0[m][:, None])(tt[m])
            else:
                for b in np.flatnonzero(m):  # laws given as callables: their own evaluation
                    q[b], dq[b] = self.laws[b](tt[b])
        return q, dq

    def evaluate(self, t, retreat=None):
        """The rigid model of every row at instants t (T,) or (B, T): ``(q, dq, R, b, db, X, dX, Rr)``.

        Shapes (B, T), (B, T), (B, T, 3, 3), (B, T, 3) x 2, (B, T, N, 3) x 2, (B, T, 3):
        :func:`~vs_env.planning.constraints.rigid_path_points` on the B*T (row, instant) pairs.
        """
        q, dq = self.timing(t)
        B, T = q.shape
        rep = lambda a: np.repeat(a, T, axis=0)  # noqa: E731
        delta = self.retreat if retreat is None else np.broadcast_to(np.asarray(retreat, float), (B,))
        out = rigid_path_points(rep(self.R0), rep(self.r0), rep(self.t0), rep(self.X_star), rep(delta),
                                q.reshape(-1), dq.reshape(-1))
        return (q, dq) + tuple(a.reshape((B, T) + a.shape[1:]) for a in out)

    def pixels(self, t, retreat=None):
        """Planned pixels and their velocities per unit of normalised time, (B, T, N, 2) each."""
        *_, X, dX, _ = self.evaluate(t, retreat)
        B, T = X.shape[:2]
        x, v = rigid_path_pixels(X.reshape((B * T,) + X.shape[2:]), dX.reshape((B * T,) + X.shape[2:]),
                                 np.repeat(self.K, T, axis=0))
        return x.reshape(X.shape[:3] + (2,)), v.reshape(X.shape[:3] + (2,))

    def _flat(self, a, T):
        return np.repeat(a, T, axis=0)

    def rotated(self, t):
        """What a retreat leaves unchanged, for :meth:`margins` and :meth:`twists`: ``(q, dq, R r0, K-hat R(q) X*)``.

        Shapes (B, T), (B, T), (B*T, 3), (B, T, N, 3).
        """
        q, dq = self.timing(t)
        B, T = q.shape
        R, Rr = rigid_rotations(self._flat(self.R0, T), self._flat(self.r0, T), q.reshape(-1))
        KR = np.matmul(self._flat(self.K, T), R)
        KRX = np.matmul(KR, np.swapaxes(self._flat(self.X_star, T), -1, -2)).transpose(0, 2, 1)
        return q, dq, Rr, KRX.reshape((B, T) + KRX.shape[1:])

    def take_rotated(self, rotated, rows):
        """The part of :meth:`rotated` of rows ``rows`` (indices)."""
        q, dq, Rr, KRX = rotated
        T = q.shape[1]
        return q[rows], dq[rows], Rr.reshape(len(q), T, 3)[rows].reshape(-1, 3), KRX[rows]

    def margins(self, t, retreat=None, rotated=None):
        """Signed distances (px) of the planned points to the image border, (B, T, N).

        The pixels are ``x = (K R X* + K b)_12 / (K R X* + K b)_3``, b with the rows' retreats (or
        ``retreat`` (B,)); ``rotated`` (:meth:`rotated` of these rows at t) spares the rotations
        when only the retreat changes.
        """
        q, _, _, KRX = self.rotated(t) if rotated is None else rotated
        B, T = q.shape
        delta = self.retreat if retreat is None else np.broadcast_to(np.asarray(retreat, float), (B,))
        b, _ = rigid_offsets(self._flat(self.t0, T), self._flat(delta, T), q.reshape(-1))
        Kb = np.einsum("lij,lj->li", self._flat(self.K, T), b).reshape(B, T, 1, 3)
        h = KRX + Kb
        x = h[..., :2] / h[..., 2:3]
        cam = SimpleNamespace(width=self.size[:, 0, None, None], height=self.size[:, 1, None, None])
        return image_margin_px(x, cam)

    def twists(self, t, d_star_hat, rotated=None):
        """Body twists ``(v, w)`` (B, T, 3) per unit of normalised time (d_star_hat (B,) scales v).

        ``rotated``: :meth:`rotated` of these rows at t, if already made.
        """
        q, dq, Rr, _ = self.rotated(t) if rotated is None else rotated
        B, T = q.shape
        b, db = rigid_offsets(self._flat(self.t0, T), self._flat(self.retreat, T), q.reshape(-1))
        v, w = rigid_twists(dq.reshape(-1, 1), Rr, b, db, self._flat(np.asarray(d_star_hat, float), T)[:, None])
        return v.reshape(B, T, 3), w.reshape(B, T, 3)


# -- constraints and checks ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ConstraintRows:
    """The :class:`~vs_env.planning.constraints.PlanConstraints` of B rows as arrays (NaN: the check is off)."""

    margin_px: np.ndarray
    v_max: np.ndarray
    w_max: np.ndarray
    duration: np.ndarray
    max_retreat: np.ndarray
    retreat_steps: np.ndarray

    @classmethod
    def of(cls, constraints, B: int) -> "ConstraintRows":
        """From one PlanConstraints (every row) or a sequence of B of them."""
        cs = [constraints] * B if isinstance(constraints, PlanConstraints) else list(constraints)
        if len(cs) != B or not all(isinstance(c, PlanConstraints) for c in cs):
            raise ValueError(f"constraints must be a PlanConstraints or a sequence of {B} of them")
        val = lambda name: np.array([np.nan if getattr(c, name) is None else float(getattr(c, name)) for c in cs])  # noqa: E731
        return cls(val("image_margin_px"), val("v_max"), val("w_max"), val("duration"), val("max_retreat"),
                   np.array([int(c.retreat_steps) for c in cs]))

    def take(self, rows) -> "ConstraintRows":
        return ConstraintRows(*(a[rows] for a in (self.margin_px, self.v_max, self.w_max, self.duration,
                                                 self.max_retreat, self.retreat_steps)))


@dataclass(frozen=True)
class RowChecks:
    """What B plans do against their constraints (the rows of :class:`~vs_env.planning.constraints.PlanCheck`)."""

    margin_px: np.ndarray
    peak_v: np.ndarray
    peak_w: np.ndarray
    duration: np.ndarray
    in_image: np.ndarray
    speed_ok: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.in_image & self.speed_ok

    def check(self, b: int):
        """Row b as a PlanCheck."""
        return PlanCheck(float(self.margin_px[b]), float(self.peak_v[b]), float(self.peak_w[b]),
                         float(self.duration[b]), bool(self.in_image[b]), bool(self.speed_ok[b]))


def required_margins(margin_px, ends):
    """The margin a plan is held to: ``min(margin_px, ends - 1e-2)`` (``ends``: its margin at t = 0 and t = 1).

    The ends are fixed (the measured and the desired image): a plan that starts (or must end)
    nearer the border than the margin is asked never to come nearer than its ends, less a
    hundredth of a pixel for the rounding of the ends.
    """
    return np.minimum(margin_px, np.asarray(ends, float) - 1e-2)


def _checks(margin, need, pv, pw, T, c: ConstraintRows) -> RowChecks:
    in_image = np.isnan(c.margin_px) | (margin >= need)
    # Relative slack of a few ulps: a time-scaled plan meets its limit with equality.
    speed_ok = ((np.isnan(c.v_max) | (pv / T <= c.v_max * (1 + 1e-12)))
                & (np.isnan(c.w_max) | (pw / T <= c.w_max * (1 + 1e-12))))
    return RowChecks(margin, pv / T, pw / T, T, in_image, speed_ok)


def _peaks(rows: RigidRows, t, d_star, rotated=None):
    v, w = rows.twists(t, d_star, rotated)
    return np.abs(v).max(axis=(1, 2)), np.abs(w).max(axis=(1, 2))


def check_rows(rows: RigidRows, c: ConstraintRows, d_star_hat, duration=None) -> RowChecks:
    """Check B rigid paths against their constraints at ``duration`` (B,) (default: the rows')."""
    t = np.linspace(0.0, 1.0, CHECK_INSTANTS)
    rotated = rows.rotated(t)
    m = rows.margins(t, rotated=rotated)
    margin, ends = m.min(axis=(1, 2)), m[:, [0, -1]].min(axis=(1, 2))
    pv, pw = _peaks(rows, t, d_star_hat, rotated)
    T = rows.duration if duration is None else np.asarray(duration, float)
    return _checks(margin, required_margins(c.margin_px, ends), pv, pw, T, c)


def _retreat_grids(c: ConstraintRows):
    """(B, S) the retreat values of every row's grid (NaN past a row's own length), as ``np.linspace``."""
    S = int(c.retreat_steps.max()) if len(c.retreat_steps) else 1
    grid = np.full((len(c.retreat_steps), S), np.nan)
    for M, n in set(zip(c.max_retreat.tolist(), c.retreat_steps.tolist())):  # one per distinct grid, not per row
        grid[(c.max_retreat == M) & (c.retreat_steps == n), :n] = np.linspace(0.0, M, n)
    return grid


def limit_rows(rows: RigidRows, c: ConstraintRows, d_star_hat):
    """Step 2 of the module docstring on B rigid paths (check, retreat, time-scaling): ``(rows, before, after)``.

    ``rows`` carry the nominal durations ``c.duration``; the result has the chosen retreats and
    the time-scaled durations, ``before`` checks the plain paths at the nominal durations and
    ``after`` the returned ones (:class:`RowChecks`).
    """
    d_star = np.asarray(d_star_hat, float)
    t = np.linspace(0.0, 1.0, CHECK_INSTANTS)
    rows = rows.replace(duration=c.duration.copy(), retreat=rows.retreat.copy())
    rotated = rows.rotated(t)
    m = rows.margins(t, rotated=rotated)
    margin, ends = m.min(axis=(1, 2)), m[:, [0, -1]].min(axis=(1, 2))
    need = required_margins(c.margin_px, ends)  # the ends do not move with a retreat
    pv, pw = _peaks(rows, t, d_star, rotated)
    before = _checks(margin, need, pv, pw, c.duration, c)

    # Visibility: the smallest retreat on the grid that keeps every point inside, else the largest margin.
    best, best_margin = rows.retreat.copy(), margin.copy()
    searching = ~np.isnan(c.margin_px) & ~before.in_image & (c.max_retreat > 0)
    grid = _retreat_grids(c)
    for k in range(1, grid.shape[1]):
        live = np.flatnonzero(searching & ~np.isnan(grid[:, k]))
        if not len(live):
            break
        delta = grid[live, k]
        mk = rows.take(live).margins(t, retreat=delta, rotated=rows.take_rotated(rotated, live)).min(axis=(1, 2))
        found, better = mk >= need[live], mk > best_margin[live]
        take = found | better
        best[live[take]], best_margin[live[take]] = delta[take], mk[take]
        searching[live[found]] = False
    moved = best != rows.retreat
    rows.retreat[:] = best
    if moved.any():
        m_rows = np.flatnonzero(moved)
        pv[m_rows], pw[m_rows] = _peaks(rows.take(m_rows), t, d_star[m_rows], rows.take_rotated(rotated, m_rows))

    # Speed: the shortest duration that respects both limits.
    T = c.duration.copy()
    with np.errstate(invalid="ignore"):
        T = np.where(np.isnan(c.v_max), T, np.maximum(T, pv / c.v_max))
        T = np.where(np.isnan(c.w_max), T, np.maximum(T, pw / c.w_max))
    rows.duration[:] = T
    return rows, before, _checks(best_margin, need, pv, pw, T, c)


# -- the rigid rebuild ----------------------------------------------------------------------------


def rebuild_rows(K, size, R0, Rh, t0, rho_star, desired, timing, duration) -> RigidRows:
    """Rigid rows of B plans from their pose at q = 0 (``R0``, ``t0``), their rotation at q = 1/2 and ``rho*`` (B, N).

    Half the rotation is below 90°, so ``r0 = 2 log(R0^T R(1/2))`` is unambiguous even when
    R0 is near 180°; ``X*_i = rho*_i K-hat^-1 [x*_i; 1]``.
    """
    K = np.asarray(K, float)
    r0 = 2.0 * log_so3(np.swapaxes(R0, -1, -2) @ Rh)
    X_star = np.asarray(rho_star, float)[..., None] * (homogeneous(desired) @ np.swapaxes(np.linalg.inv(K), -1, -2))
    B = len(K)
    codes = [law_code(timing)] * B if not isinstance(timing, (list, tuple)) else [law_code(x) for x in timing]
    laws = [timing if c == OTHER else None for c, _ in codes] if not isinstance(timing, (list, tuple)) else list(timing)
    return RigidRows(K, size, R0, r0, t0, X_star, [c for c, _ in codes], [v for _, v in codes], np.zeros(B),
                     np.broadcast_to(np.asarray(duration, float), (B,)).copy(), laws=laws)


def rebuild_misses(rows: RigidRows, planned) -> np.ndarray:
    """(B,) True where the rebuilt rows miss the plan's pixels ``planned`` (B, REBUILD_INSTANTS, N, 2)."""
    miss = np.abs(rows.pixels(np.linspace(0.0, 1.0, REBUILD_INSTANTS))[0] - planned).max(axis=(1, 2, 3))
    return ~(miss <= REBUILD_TOL * rows.size.max(axis=1)), miss


def _camera_poses(bp, q):
    """``(R(q), b(q)/d*)`` (B, Q, 3, 3), (B, Q, 3) of a :class:`~vs_env.planning.BatchImagePath` at q (Q,)."""
    B = bp.batch_size
    qq = np.broadcast_to(np.asarray(q, float), (B, len(q)))
    t0 = np.einsum("bij,bj->bi", np.linalg.inv(bp.K), bp.e0)
    b = (1.0 - qq)[..., None] * t0[:, None, :]
    if bp.basis == "translation":
        return np.broadcast_to(np.eye(3), (B, len(q), 3, 3)).copy(), b
    F = basis_coefficients(bp.basis, bp.angle, qq)
    if bp.basis == "rotation":  # the infinite homography at exact scale, projected as the scalar path does
        return project_to_so3(np.einsum("btk,bkij->btij", F, bp.Hk)), np.zeros_like(b)
    return np.einsum("btk,bkij->btij", F[..., :3], bp.Hk[:, :3]), b


@dataclass
class RigidPlans:
    """B plans rebuilt as rigid paths: ``rows`` (NaN where not ``ok``), ``planned`` (the planner made a plan),
    ``ok`` (planned and rebuilt) and ``errors`` (the refusal or the failed rebuild of each row not ok)."""

    rows: RigidRows
    planned: np.ndarray
    ok: np.ndarray
    errors: list


def _as_cameras(camera, B):
    cams = list(camera) if isinstance(camera, (list, tuple)) else [camera] * B
    if len(cams) != B or not all(isinstance(c, PinholeCamera) for c in cams):
        raise ValueError(f"camera must be a PinholeCamera (K-hat) or a sequence of {B} of them")
    return np.stack([c.K for c in cams]), np.array([(c.width, c.height) for c in cams], float)


def rigid_plans_batch(initial, desired, camera, on_plane=None, motion: str = "general", timing="min_acceleration", *,
                      duration=4.0, agreement_px: float = float("inf"), **plan_kwargs) -> RigidPlans:
    """Plan B episodes (pinhole cameras) and rebuild each plan as a rigid path (module docstring, step 1).

    ``camera``: one PinholeCamera or B of them (K-hat and image size); ``timing`` a law name
    or callable (one for the batch), ``duration`` (B,) or one; ``agreement_px`` and
    ``plan_kwargs`` go to :func:`~vs_env.planning.plan_image_paths_batch` (``inf``, the vector
    env's setting: no rounding probe, rows within ~2e-9 px of ``plan_image_path``).
    """
    from vs_env.planning.batch import plan_image_paths_batch
    from vs_env.planning.batch_rows import as_batch

    x0, xs = as_batch(initial, 2, "initial points"), as_batch(desired, 2, "desired points")
    B, N = xs.shape[:2]
    K, size = _as_cameras(camera, B)
    law_code(timing)  # ValueError naming a bad law before anything is planned
    base = timing if isinstance(timing, str) else "min_acceleration"
    bp = plan_image_paths_batch(x0, xs, K, on_plane, motion, base, agreement_px=agreement_px, **plan_kwargs)
    planned = bp.ok.copy()
    errors = list(bp.errors)
    nan = np.full
    rows = RigidRows(K, size, nan((B, 3, 3), np.nan), nan((B, 3), np.nan), nan((B, 3), np.nan), nan((B, N, 3), np.nan),
                     np.zeros(B, int), np.zeros(B), np.zeros(B), np.broadcast_to(np.asarray(duration, float), (B,)).copy())
    ok = planned.copy()
    live = np.flatnonzero(planned)
    if len(live):
        sub = bp._subset(live)
        R, b = _camera_poses(sub, np.array([0.0, 0.5]))
        rho = sub.depth_ratios(np.array([1.0]))[:, 0]
        got = rebuild_rows(K[live], size[live], R[:, 0], R[:, 1], b[:, 0], rho, xs[live], base, rows.duration[live])
        bad, miss = rebuild_misses(got, sub.points(np.linspace(0.0, 1.0, REBUILD_INSTANTS)))
        if not isinstance(timing, str):
            code, v0 = law_code(timing)
            got = got.replace(law=np.full(len(live), code), v0=np.full(len(live), v0),
                              laws=[timing if code == OTHER else None] * len(live))
        rows.put(live, got)
        for j in np.flatnonzero(bad):
            ok[live[j]] = False
            errors[live[j]] = ValueError(
                f"the plan is not the image of a rigid motion under its own model (the rebuild misses it by {miss[j]:.3g} px)")
    return RigidPlans(rows, planned, ok, errors)


def plan_within_limits_batch(initial, desired, camera, on_plane=None, motion: str = "general", timing="min_acceleration",
                             *, constraints=None, d_star_hat=1.0, agreement_px: float = float("inf"), **plan_kwargs):
    """:func:`~vs_env.planning.constraints.plan_within_limits` on B episodes: ``(plans, before, after)``.

    ``constraints``: one PlanConstraints or B of them; ``d_star_hat`` one or (B,). ``plans`` is a
    :class:`RigidPlans` (the limited rows; ``ok``, ``planned`` and ``errors`` per row);
    ``before``/``after`` :class:`RowChecks` of all B rows (NaN where not ok); ``after.ok`` is
    each row's ``feasible``.
    """
    B = np.shape(desired)[0]
    c = ConstraintRows.of(PlanConstraints() if constraints is None else constraints, B)
    d_star = np.broadcast_to(np.asarray(d_star_hat, float), (B,)).copy()
    if not (np.isfinite(d_star).all() and (d_star > 0).all()):
        raise ValueError(f"d_star_hat must be positive numbers (m), got {d_star_hat!r}")
    plans = rigid_plans_batch(initial, desired, camera, on_plane, motion, timing, duration=c.duration,
                              agreement_px=agreement_px, **plan_kwargs)
    nan = np.full(B, np.nan)
    before = after = RowChecks(nan, nan, nan, nan, np.zeros(B, bool), np.zeros(B, bool))
    live = np.flatnonzero(plans.ok)
    if len(live):
        limited, b_live, a_live = limit_rows(plans.rows.take(live), c.take(live), d_star[live])
        plans.rows.put(live, limited)
        before, after = (RowChecks(*(_scatter(getattr(r, f), live, B) for f in
                                     ("margin_px", "peak_v", "peak_w", "duration", "in_image", "speed_ok")))
                         for r in (b_live, a_live))
    return plans, before, after


def _scatter(a, rows, B):
    out = np.zeros(B, bool) if a.dtype == bool else np.full(B, np.nan)
    out[rows] = a
    return out
