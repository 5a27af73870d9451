"""Planned IBVS that re-plans from the current image during the episode.

Under a wrong K-hat the plan of :func:`~vs_env.planning.plan_image_path` is the
image of no rigid motion: its ends are exact but its middle is distorted
(docs/math.md §Prop. 3 depends on K̂), so the tracker follows a reference the camera
cannot produce. Re-planning from the *measured* features to the desired ones
shrinks that distortion as the camera approaches: the new plan starts where the
camera is and, like every plan, ends exactly at the desired image whatever K-hat
is.

The agent keeps its own plan; the env's ``reference`` keys in the observation
are the env's plan and are left untouched (the tracking law of
:class:`~controllers.planned_ibvs.PlannedIBVS` is handed a copy of the
observation with the agent's reference in it).

A re-plan at time t_r (s):

1. Start ``s_0``: the measured features, or with ``start_window`` = m > 1 the
   current reference plus the mean tracking residual of the last m steps
   (``s_ref(t) + mean(s_k - s_ref_k)``), which divides white pixel noise by
   sqrt(m) while the residual itself varies slowly.
2. The plan from ``s_0`` to the desired features with the assumed camera,
   rebuilt as a rigid path (:class:`~vs_env.planning.constraints.RigidImagePath`;
   other cameras: the plan re-timed, :class:`~vs_env.planning.constraints.RetimedPath`),
   optionally changed by :func:`~vs_env.planning.constraints.plan_within_limits`
   to stay ``image_margin_px`` inside the image and under ``speed_fraction``
   of the action scale. Its pixels at t = 0 are made exactly ``s_0`` by an
   offset that decays with the plan, ``s_ref(t) = x(t) + (1 - q(t)) (s_0 - x(0))``
   (zero for a 4-point plane target, whose homography fits exactly).
3. Duration: ``duration`` if set, else what is left until the plan end (the
   first plan's end: the env's plan duration, or its time-scaled duration
   with ``limit_speed``), never less than ``min_duration``; a re-plan made
   after that end moves it to ``t_r + min_duration``.
4. Timing ``"start_speed"``: the cubic law of
   :func:`~vs_env.planning.constraints.start_speed_timing` whose start speed
   ``q'(0) = v0`` continues the current reference velocity: ``v0 = T <P0, ds/dt> / |P0|^2``
   with ``P0`` the new plan's pixel velocity per unit of q at its start
   (least squares over the points), clipped to [0, 3] ([0, 1.5] with
   ``limit_speed``, whose time-scaling assumed a peak ``q'`` of 1.5). A
   minimum-acceleration re-plan restarts from rest at every re-plan (the
   ``timing="min_acceleration"`` option, measured in the issue's report).

When to re-plan: every ``replan_every`` s while at least ``min_duration``
is left before the plan end (later periodic re-plans would each push the end
away and never arrive), and when the tracking error
``max_i |s_i - s_ref_i|`` exceeds ``error_high_px``; that trigger is re-armed
only once the error falls below ``error_low_px`` (hysteresis), and no two
re-plans are closer than ``min_interval`` s. There is none once every feature
is within ``settle_px`` of the desired one (the tracker converges on its own
there, and a plan between two nearly equal noisy images is pure noise), nor
while a feature is not visible. With ``border_px`` a measured feature that comes
that near the image border also triggers a re-plan (hysteresis: re-armed at 1.5
times the distance). A plan that fails (``PlanningError`` or a
degenerate image) keeps the current plan.
"""

from __future__ import annotations

import numpy as np

from types import SimpleNamespace

from controllers.base import EpisodeContext
from controllers.law_inputs import points, visible
from controllers.plan_references import AgentPlan, PlanRows, rigid_references
from controllers.planned_ibvs import PlannedIBVS
from vs_env.cameras import PinholeCamera
from vs_env.planning import plan_image_path
from vs_env.planning.constraints import PlanConstraints, RetimedPath, image_margin_px, start_speed_timing
from vs_env.planning.limits_batch import ENERGY, START_SPEED, RigidRows, plan_within_limits_batch, rigid_plans_batch

__all__ = ["ReplanningPlannedIBVS", "ConstrainedReplanningPlannedIBVS", "AgentPlan", "TIMINGS"]

#: Timing laws of the agent's plans.
TIMINGS = ("start_speed", "min_energy", "min_acceleration")


def _non_negative(name, value, allow_none=False):
    if value is None and allow_none:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number{' or None' if allow_none else ''}, got {value!r}") from None
    if not (np.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return v


class ReplanningPlannedIBVS(PlannedIBVS):
    """Planned IBVS on the agent's own plans, re-planned from the current image (module docstring).

    Parameters
    ----------
    replan_every : float, default 1.0
        Period (s) of the re-plans; 0 switches the periodic re-plan off.
    error_high_px, error_low_px : float or None, default None and None
        Hysteresis of the error trigger: re-plan when the tracking error exceeds
        ``error_high_px`` (None: no error trigger), re-armed below ``error_low_px``
        (None: half of ``error_high_px``).
    min_interval : float, default 0.25
        No two re-plans closer than this (s).
    duration : float or None, default None
        Duration (s) of each re-plan; None: what is left until the plan end (module docstring).
    min_duration : float, default 1.0
        Floor of a re-plan's duration (s); no periodic re-plan when less is left.
    timing : "start_speed" (default) | "min_energy" | "min_acceleration"
        Timing law of the agent's plans (the first one starts from rest with any law but min_energy).
    start_window : int, default 1
        Steps averaged for a re-plan's start (1: exactly the measured features).
    settle_px : float, default 3.0
        No re-plan once every feature is within this distance (px) of the desired one.
    border_px : float or None, default None
        Also re-plan when a measured feature comes within this distance (px) of the image border
        (re-armed once every feature is 1.5 times farther); None: no border trigger. Useful with
        ``keep_in_image``, whose new plan then leads the points back inward.
    keep_in_image : bool, default False
        Plan with :func:`~vs_env.planning.constraints.plan_within_limits` so that every planned
        point stays ``image_margin_px`` inside the image (a retreat along the optical axis).
    limit_speed : bool, default False
        Time-scale the first plan so that every twist component stays under ``speed_fraction``
        of the action scale; the re-plans keep its end time (``max(end - t, min_duration)``)
        and rely on the law's saturation.
    image_margin_px : float, default 20.0
        The constrained plans' margin from the image border (px).
    speed_fraction : float, default 0.8
        Fraction of the action scale a time-scaled plan may use (room for the feedback term).
    max_duration : float, default 6.0
        Cap (s) on a time-scaled plan's duration (the episode must leave time to converge).
    gain : float, default 4.0
        lambda (1/s); the plain planned-IBVS default of 1 converges too slowly after a re-plan.
    feedforward, gain_zero, gain_slope, saturate, smooth_start, camera, d_star_hat :
        see :class:`~controllers.planned_ibvs.PlannedIBVS`.
    """

    name = "planned-ibvs-replan"

    def __init__(
        self,
        *,
        replan_every: float = 1.0,
        error_high_px: float | None = None,
        error_low_px: float | None = None,
        min_interval: float = 0.25,
        duration: float | None = None,
        min_duration: float = 1.0,
        timing: str = "start_speed",
        start_window: int = 1,
        settle_px: float = 3.0,
        border_px: float | None = None,
        keep_in_image: bool = False,
        limit_speed: bool = False,
        image_margin_px: float = 20.0,
        speed_fraction: float = 0.8,
        max_duration: float = 6.0,
        gain: float = 4.0,
        **kwargs,
    ):
        super().__init__(gain=gain, **kwargs)
        self.replan_every = _non_negative("replan_every", replan_every)
        self.error_high_px = _non_negative("error_high_px", error_high_px, allow_none=True)
        low = _non_negative("error_low_px", error_low_px, allow_none=True)
        if low is None and self.error_high_px is not None:
            low = 0.5 * self.error_high_px
        if low is not None and self.error_high_px is not None and low > self.error_high_px:
            raise ValueError(f"error_low_px ({low}) must not exceed error_high_px ({self.error_high_px}): it re-arms the trigger")
        self.error_low_px = low
        self.min_interval = _non_negative("min_interval", min_interval)
        self.duration = _non_negative("duration", duration, allow_none=True)
        if self.duration == 0:
            raise ValueError("duration must be > 0 s (or None for the rest of the env's plan)")
        self.min_duration = _non_negative("min_duration", min_duration)
        if self.min_duration == 0:
            raise ValueError("min_duration must be > 0 s")
        if timing not in TIMINGS:
            raise ValueError(f"unknown timing {timing!r}; valid choices: {', '.join(TIMINGS)}")
        self.timing = timing
        w = _non_negative("start_window", start_window)
        if w < 1 or w != int(w):
            raise ValueError(f"start_window must be an integer >= 1 (steps), got {start_window!r}")
        self.start_window = int(w)
        self.settle_px = _non_negative("settle_px", settle_px)
        self.border_px = _non_negative("border_px", border_px, allow_none=True)
        self.keep_in_image = bool(keep_in_image)
        self.limit_speed = bool(limit_speed)
        self.image_margin_px = _non_negative("image_margin_px", image_margin_px)
        f = _non_negative("speed_fraction", speed_fraction)
        if not 0 < f <= 1:
            raise ValueError(f"speed_fraction must lie in (0, 1], got {speed_fraction!r}")
        self.speed_fraction = f
        self.max_duration = _non_negative("max_duration", max_duration)
        if self.max_duration < self.min_duration:
            raise ValueError(f"max_duration ({max_duration}) must be >= min_duration ({min_duration})")

    # -- episode context: keep the env's plan duration (the default remaining time) -------------

    def _context_from_info(self, info: dict) -> EpisodeContext:
        ctx = super()._context_from_info(info)
        ctx.memory["plan_duration"] = float(info.get("plan_duration", 4.0))
        return ctx

    def _restart(self, ctx: EpisodeContext) -> EpisodeContext:
        new = super()._restart(ctx)
        new.memory["plan_duration"] = ctx.memory.get("plan_duration", 4.0)
        return new

    # -- inspection ---------------------------------------------------------------------------------

    def current_plan(self, index: int = 0) -> AgentPlan | None:
        """The plan sub-env ``index`` currently tracks (None before the first action)."""
        st = self._replans
        return st.plan(index) if st is not None and index < len(st.plans) and st.has_plan[index] else None

    def replan_count(self, index: int = 0) -> int:
        """Re-plans made so far in sub-env ``index``'s episode (the first plan not counted)."""
        st = self._replans
        return int(st.replans[index]) if st is not None and index < len(st.plans) and st.has_plan[index] else 0

    # -- planning ---------------------------------------------------------------------------------

    def plan_rows(self, stack, idx, s_start, s_desired, t, velocity=None):
        """The agent's plans for sub-envs ``idx`` (b,) from ``s_start`` (b, N, 2) to ``s_desired`` at episode times t (b,).

        ``velocity`` (b, N, 2, px/s) is the reference velocity each plan continues (None: the episode's
        first plans, from rest). The pinhole plans are made together
        (:func:`~vs_env.planning.limits_batch.plan_within_limits_batch`, or
        :func:`~vs_env.planning.limits_batch.rigid_plans_batch` without limits); the rows they cannot
        rebuild as rigid paths, and the other cameras' rows, are planned one by one and re-timed.
        The plans go into the agent's state (:class:`ReplanState`). Returns ``{j: ValueError}``
        for the rows that got no plan.
        """
        st = self._replans
        b = len(idx)
        first = velocity is None
        ctxs = [stack.contexts[i] for i in idx]
        end = np.array([c.memory.get("plan_duration", 4.0) for c in ctxs]) if first else st.plan_end[idx]
        T = np.full(b, self.duration) if self.duration is not None else end - t
        T = np.maximum(T, self.min_duration)
        pinhole = np.array([isinstance(c.camera, PinholeCamera) for c in ctxs], bool)
        speed = self.limit_speed and first
        rigid = np.zeros(b, bool)
        rows = None
        if pinhole.any():
            rows = RigidRows(*(np.zeros((b,) + sh) for sh in ((3, 3), (2,), (3, 3), (3,), (3,), s_start.shape[1:2] + (3,))),
                             np.zeros(b, int), np.zeros(b), np.zeros(b), T.copy())
            # One batched call per target layout (its on-plane mask); a suite has one.
            keys = [None if c.on_plane is None else tuple(np.asarray(c.on_plane, bool)) for c in ctxs]
            for key in dict.fromkeys(k for k, p in zip(keys, pinhole) if p):
                m = np.flatnonzero(pinhole & np.array([k == key for k in keys]))
                on_plane = None if key is None else np.array(key)
                cams = [ctxs[j].camera for j in m]
                if self.keep_in_image or speed:
                    scale = stack.action_scale[idx[m]] * self.speed_fraction
                    cs = [PlanConstraints(image_margin_px=self.image_margin_px if self.keep_in_image else None,
                                          v_max=float(sc[:3].min()) if speed else None,
                                          w_max=float(sc[3:].min()) if speed else None, duration=float(Tj))
                          for sc, Tj in zip(scale, T[m])]
                    got, _, _ = plan_within_limits_batch(s_start[m], s_desired[m], cams, on_plane,
                                                         timing=start_speed_timing(0.0), constraints=cs,
                                                         d_star_hat=stack.d_star_hat[idx[m]])
                    ok = m[got.ok]
                    T[ok] = np.minimum(got.rows.duration[got.ok], np.maximum(self.max_duration, T[ok]))
                else:
                    got = rigid_plans_batch(s_start[m], s_desired[m], cams, on_plane, timing="min_energy")
                    ok = m[got.ok]
                rows.put(ok, got.rows.take(got.ok))
                rigid[ok] = True
        failed = {}
        plans = {}
        for j in np.flatnonzero(~rigid):  # re-timed plans: other cameras, and rows without a rigid rebuild
            try:
                plans[j] = self._retimed_plan(ctxs[j], s_start[j], s_desired[j], t[j], T[j],
                                              None if first else velocity[j])
            except ValueError as exc:  # PlanningError included
                failed[j] = exc
        if rigid.any():
            r = np.flatnonzero(rigid)
            geo = rows.take(r).replace(law=np.full(len(r), ENERGY), v0=np.zeros(len(r)))
            code, v0 = self._start_speeds(geo, None if first else velocity[r], T[r])
            geo = geo.replace(law=code, v0=v0, duration=T[r])
            offset = s_start[r] - geo.pixels(np.array([0.0]))[0][:, 0]
            st.table.put_rows(idx[r], geo, offset, t[r], T[r], stack.d_star_hat[idx[r]])
            for k, i in enumerate(idx[r]):
                st.plans[i] = None  # made on demand by current_plan
                st.cameras[i] = ctxs[r[k]].camera
        for j, plan in plans.items():
            st.plans[idx[j]] = plan
            st.table.put(idx[j], plan)
        done = np.array([j not in failed for j in range(b)], bool)
        st.plan_end[idx[done]] = t[done] + T[done]
        return failed

    def _start_speeds(self, geometry, velocity, T):
        """Laws (codes, v0) of rigid plans whose geometry has q = t: the start speed continues ``velocity`` (module docstring)."""
        b = len(geometry)
        if self.timing == "min_energy":
            return np.full(b, ENERGY), np.zeros(b)
        if self.timing == "min_acceleration" or velocity is None:
            return np.full(b, START_SPEED), np.zeros(b)
        P0 = geometry.pixels(np.array([0.0]))[1][:, 0]  # px per unit of q (q = t here)
        return np.full(b, START_SPEED), self._start_speed_v0(P0, velocity, T)

    def _start_speed_v0(self, P0, velocity, T):
        """``v0 = clip(T <P0, ds/dt> / |P0|^2, 0, 3)`` per row ([0, 1.5] with ``limit_speed``; 0 where P0 = 0), (b,).

        P0 (b, N, 2) is the new plan's pixel velocity per unit of q at its start, ``velocity`` the
        reference velocity to continue (px/s), T (b,) the plan durations (module docstring).
        """
        den = np.sum(P0 * P0, axis=(1, 2))
        k = np.sum(P0 * velocity, axis=(1, 2)) / np.where(den > 0, den, 1.0)  # dq/ds (1/s)
        return np.where(den > 0, np.clip(k * T, 0.0, 1.5 if self.limit_speed else 3.0), 0.0)

    def _retimed_plan(self, ctx, s_start, s_desired, t, T, velocity):
        """One re-timed plan (:class:`~vs_env.planning.constraints.RetimedPath`): a unified camera, or no rigid rebuild."""
        base = plan_image_path(s_start, s_desired, ctx.camera, on_plane=ctx.on_plane, timing="min_energy")
        geometry = RetimedPath(base, "min_energy")
        law = self._timing_for(geometry, velocity, T)
        return AgentPlan(RetimedPath(geometry.base, law, duration=T), t, T, np.asarray(s_start, float), ctx.d_star_hat)

    def _timing_for(self, geometry, velocity, T):
        if self.timing == "min_energy":
            return "min_energy"
        if self.timing == "min_acceleration" or velocity is None:
            return start_speed_timing(0.0)
        P0 = np.asarray(geometry.point_velocities(0.0), float)  # px per unit of q (q = t here)
        return start_speed_timing(float(self._start_speed_v0(P0[None], np.asarray(velocity, float)[None], np.array([T]))[0]))

    # -- the law ----------------------------------------------------------------------------------

    _replans = None

    def twists(self, stack, obs: dict) -> np.ndarray:
        """The tracking law of :class:`PlannedIBVS` on the whole batch, each row on its agent's own reference.

        The references, the re-plan decisions and the plans due at this step are stacked
        (:meth:`references`, :meth:`plan_rows`).
        """
        self.replan_state(stack, obs)
        rows = np.arange(len(stack))
        s_ref, ds_ref, Z, dist, errors = self.references(stack, obs, rows)
        if errors:
            raise next(iter(errors.values()))
        return super().twists(stack, self.with_references(obs, s_ref, ds_ref, Z, dist))

    @staticmethod
    def with_references(obs, s_ref, ds_ref, Z, dist):
        """A copy of the observation with the agent's references in place of the env's."""
        mine = dict(obs)
        b = len(s_ref)
        mine["reference"], mine["reference_velocity"] = s_ref.reshape(b, -1), ds_ref.reshape(b, -1)
        mine["reference_depth"] = Z
        have = ~np.isnan(dist).all(axis=1)
        if have.any():
            # Rows without a distance (pinhole plans) keep the env's: the law reads it for unified cameras only.
            base = np.asarray(obs.get("reference_distance", np.full(Z.shape, np.nan)), float)
            mine["reference_distance"] = np.where(have[:, None], dist, base)
        return mine

    def replan_state(self, stack, obs) -> "ReplanState":
        """The re-planning state of the batch; the rows of sub-envs that start an episode are cleared."""
        n = np.asarray(obs["features"]).reshape(len(stack), -1).shape[1] // 2
        st = self._replans
        if st is None or len(st.plans) != len(stack) or st.res.shape[2] != n:
            st = self._replans = ReplanState(len(stack), n, self.start_window)
        else:
            st.clear(np.flatnonzero(stack.steps == 0))
        return st

    def references(self, stack, obs: dict, rows):
        """References ``(s_ref, ds_ref/dt, Z, distance)`` of the sub-envs ``rows`` at this step, re-planning where due.

        ``obs`` holds those rows only. Returns (b, N, 2), (b, N, 2), (b, N), (b, N) (NaN where a plan
        gives no distance) and ``{j: ValueError}`` for the rows whose first plan failed (their
        references are NaN; the next step tries again).
        """
        st = self._replans
        s = points(obs, "features")
        b, n = s.shape[:2]
        s_des, vis = points(obs, "desired", n), visible(obs, n)
        t = stack.steps[rows] * stack.dt[rows]
        errors = {}
        new = np.flatnonzero(~st.has_plan[rows])  # the episode's first plans
        if len(new):
            failed = self.plan_rows(stack, rows[new], s[new], s_des[new], t[new])
            errors = {int(new[j]): exc for j, exc in failed.items()}
            st.start(rows[np.setdiff1d(new, list(errors), assume_unique=True)], t[np.setdiff1d(new, list(errors))], stack)
        s_ref, ds_ref = np.full((b, n, 2), np.nan), np.full((b, n, 2), np.nan)
        Z, dist = np.full((b, n), np.nan), np.full((b, n), np.nan)
        live = np.flatnonzero(st.has_plan[rows])
        if not len(live):
            return s_ref, ds_ref, Z, dist, errors
        g, tl, sl, vl = rows[live], t[live], s[live], vis[live]
        r = st.evaluate(g, tl)
        d = np.linalg.norm(sl - r[0], axis=2)
        err = np.where(vl.any(axis=1), np.where(vl, d, -np.inf).max(axis=1), 0.0)
        st.push_residual(g, sl - r[0])
        trigger = np.zeros(len(g), bool)
        if self.error_high_px is not None:
            trigger = st.armed[g] & (err > self.error_high_px)
            st.armed[g] |= ~trigger & (err < self.error_low_px)
        border = np.zeros(len(g), bool)
        if self.border_px is not None:
            cam = SimpleNamespace(width=st.width[g][:, None], height=st.height[g][:, None])
            near = np.where(vl, image_margin_px(sl, cam), np.inf).min(axis=1)
            border = st.border_armed[g] & (near < self.border_px)
            st.border_armed[g] |= ~border & (near > 1.5 * self.border_px)
        # No periodic re-plan in a plan's final approach: each would push the end away (Zeno) and
        # restart near rest; a trigger still may.
        since = tl - st.t_last[g]
        periodic = ((self.replan_every > 0) & (since >= self.replan_every - 1e-9)
                    & (st.plan_end[g] - tl >= self.min_duration - 1e-9))
        settled = np.linalg.norm(sl - s_des[live], axis=2).max(axis=1) <= self.settle_px
        due = (trigger | border | periodic) & (since >= self.min_interval - 1e-9) & vl.all(axis=1) & ~settled
        if due.any():
            d = np.flatnonzero(due)
            start = r[0][d] + st.mean_residuals(g[d])
            failed = self.plan_rows(stack, g[d], start, s_des[live[d]], tl[d], velocity=r[1][d])
            bad = np.array([k in failed for k in range(len(d))], bool)
            st.failed[g[d[bad]]] += 1  # a plan that fails (PlanningError included) keeps the current plan
            st.t_last[g[d]] = tl[d]
            st.replaced(g[d[~bad]], disarm=trigger[d[~bad]], border=border[d[~bad]])
            again = np.flatnonzero(due)
            for k, a in enumerate(st.evaluate(g[again], tl[again])):
                r[k][again] = a
        s_ref[live], ds_ref[live], Z[live], dist[live] = r
        return s_ref, ds_ref, Z, dist, errors


class ReplanState:
    """Every sub-env's re-planning state as arrays: its plan (:class:`~controllers.plan_references.PlanRows`),
    the last re-plan time, the triggers' arming, the plan end, the residual window and the counts."""

    def __init__(self, B: int, n: int, window: int):
        self.plans: list = [None] * B
        self.cameras: list = [None] * B
        self.table = PlanRows(B, n)
        self.has_plan, self.armed, self.border_armed = np.zeros(B, bool), np.ones(B, bool), np.ones(B, bool)
        self.t_last, self.plan_end = np.zeros(B), np.zeros(B)
        self.replans, self.failed = np.zeros(B, int), np.zeros(B, int)
        self.width, self.height = np.zeros(B), np.zeros(B)
        self.res, self.res_n = np.zeros((B, window, n, 2)), np.zeros(B, int)

    def clear(self, rows) -> None:
        """Rows ``rows`` start a new episode: no plan yet."""
        self.has_plan[rows] = False

    def plan(self, i) -> AgentPlan:
        """Sub-env i's current plan (the stacked rigid ones made into an AgentPlan on demand, then kept)."""
        if self.plans[i] is None and self.table.rigid[i]:
            self.plans[i] = self.table.plan(i, self.cameras[i])
        return self.plans[i]

    def start(self, rows, t, stack) -> None:
        """Sub-envs ``rows`` got their first plan of the episode at times t (their plan end is already set)."""
        self.has_plan[rows] = True
        self.t_last[rows] = t
        self.armed[rows] = self.border_armed[rows] = True
        self.replans[rows] = self.failed[rows] = self.res_n[rows] = 0
        cams = [stack.contexts[i].camera for i in rows]
        self.width[rows], self.height[rows] = [c.width for c in cams], [c.height for c in cams]

    def replaced(self, rows, disarm, border) -> None:
        """Re-plans of sub-envs ``rows``: the error trigger (and the border trigger) that made each is disarmed."""
        self.replans[rows] += 1
        self.armed[rows] &= ~np.asarray(disarm, bool)
        self.border_armed[rows] &= ~np.asarray(border, bool)
        self.res_n[rows] = 0

    def push_residual(self, g, residual) -> None:
        """The tracking residuals ``s - s_ref`` (b, N, 2) of rows g join their windows (the oldest leaves)."""
        self.res[g] = np.concatenate([self.res[g][:, 1:], residual[:, None]], axis=1)
        self.res_n[g] = np.minimum(self.res_n[g] + 1, self.res.shape[1])

    def mean_residuals(self, g) -> np.ndarray:
        """Mean of rows g's residual windows (each over its last ``res_n`` residuals), (b, N, 2)."""
        w = self.res.shape[1]
        keep = np.arange(w)[None, :] >= (w - self.res_n[g])[:, None]  # (b, w)
        return np.where(keep[:, :, None, None], self.res[g], 0.0).sum(axis=1) / np.maximum(self.res_n[g], 1)[:, None, None]

    def evaluate(self, g, t):
        """(s_ref, ds_ref/dt, Z, distance) of rows g at times t: the rigid plans stacked, the others one by one."""
        b, n = len(g), self.res.shape[2]
        s, ds, Z, dist = np.empty((b, n, 2)), np.empty((b, n, 2)), np.empty((b, n)), np.full((b, n), np.nan)
        rig = self.table.rigid[g]
        if rig.any():
            s[rig], ds[rig], Z[rig] = rigid_references(self.table, g[rig], t[rig])
        for j in np.flatnonzero(~rig):  # re-timed plans (unified cameras, depth fall-backs): their own evaluator
            s[j], ds[j], Z[j], d = self.plan(g[j]).reference(t[j])
            if d is not None:
                dist[j] = d
        return [s, ds, Z, dist]


class ConstrainedReplanningPlannedIBVS(ReplanningPlannedIBVS):
    """:class:`ReplanningPlannedIBVS` whose plans stay in the image and under the speed limits.

    Same parameters with other defaults: ``keep_in_image`` and ``limit_speed``
    True, ``image_margin_px`` 40 and ``border_px`` 30 (the measured tracking
    errors under a 50% K-hat error reach 30 px: a 20 px margin is not enough).
    """

    name = "planned-ibvs-replan-limits"

    def __init__(
        self,
        *,
        keep_in_image: bool = True,
        limit_speed: bool = True,
        image_margin_px: float = 40.0,
        border_px: float | None = 30.0,
        **kwargs,
    ):
        super().__init__(
            keep_in_image=keep_in_image, limit_speed=limit_speed, image_margin_px=image_margin_px, border_px=border_px, **kwargs
        )
