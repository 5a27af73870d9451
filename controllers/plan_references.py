"""The re-planning agents' own plans and their references, one plan per sub-env, evaluated for the whole batch.

:class:`AgentPlan` is one plan (a path started at ``t_start`` lasting ``T`` s, with the
start offset that decays with it, docs: :mod:`controllers.replanning`). Its reference at
episode time t is

    u = clip((t - t_start) / T, 0, 1),   (q, q') = timing(u),
    s_ref = x(q) + (1 - q) (s_0 - x(0)),  ds_ref/dt = (dx/du - q' (s_0 - x(0))) / T  (0 once u = 1),
    Z_ref = d-hat* rho(q),

with ``x``, ``dx/du`` and ``rho = Z/d*`` the K-hat image of the rigid path
(:func:`~vs_env.planning.constraints.rigid_path_points`). :class:`PlanRows` lays the rigid
plans of B sub-envs out as arrays, so that :func:`rigid_references` evaluates every
sub-env's reference in one stacked call; a plan that is not rigid (a re-timed plan of a
unified camera, or a plan whose rebuild as a rigid path failed) is evaluated by its own
:meth:`AgentPlan.reference`. The single-plan reference is the stacked one at B = 1.
"""

from __future__ import annotations

import numpy as np

from vs_env.cameras import PinholeCamera
from vs_env.planning.constraints import RigidImagePath, _StartSpeedTiming, rigid_path_pixels, rigid_path_points
from vs_env.planning.limits_batch import ENERGY, START_SPEED, RigidRows

__all__ = ["AgentPlan", "PlanRows", "rigid_references"]


def _law_of(timing):
    """``(min_energy, v0)`` of a timing law the stacked evaluation knows, None for any other."""
    if isinstance(timing, str):
        return (True, 0.0) if timing == "min_energy" else None
    if isinstance(timing, _StartSpeedTiming):
        return False, float(timing.v0)
    return None


class AgentPlan:
    """One of the agent's plans: ``path`` started at ``t_start`` (s) of the episode, lasting ``T`` s.

    ``reference(t)`` is what the tracking law is given at episode time t.
    """

    def __init__(self, path, t_start, T, s_start, d_star_hat, offset=None):
        self.path, self.t_start, self.T = path, float(t_start), float(T)
        self.offset = s_start - path.points(0.0) if offset is None else np.asarray(offset, float)
        self.d_star_hat = d_star_hat
        # The unified camera's interaction matrix takes distances |X_i|, which only its plan gives.
        self.has_distance = not isinstance(path.camera, PinholeCamera) and hasattr(path, "distance_ratios")
        self.rigid = isinstance(path, RigidImagePath) and _law_of(path.timing) is not None

    def local(self, t):
        return min(max((t - self.t_start) / self.T, 0.0), 1.0)

    def reference(self, t):
        """(s_ref, ds_ref/dt in px/s, depth d-hat* rho, distance or None) at episode time t."""
        if self.rigid:
            rows = PlanRows(1, self.path.n_points)
            rows.put(0, self)
            s, ds, Z = rigid_references(rows, np.zeros(1, int), np.array([float(t)]))
            return s[0], ds[0], Z[0], None
        u = self.local(t)
        q, dq = self.path.timing_of(np.array([u]))
        q, dq = float(q[0]), float(dq[0])
        x, v, rho = self.path.points(u), self.path.point_velocities(u), self.path.depth_ratios(u)
        s = x + (1.0 - q) * self.offset
        ds = np.zeros_like(s) if u >= 1.0 else (v - dq * self.offset) / self.T
        dist = self.d_star_hat * self.path.distance_ratios(u) if self.has_distance else None
        return s, ds, self.d_star_hat * rho, dist


class PlanRows:
    """The rigid plans of B sub-envs as arrays (row i: sub-env i's current plan; ``rigid[i]`` False for any other)."""

    def __init__(self, B: int, N: int):
        self.rigid = np.zeros(B, bool)
        self.R0, self.K = np.tile(np.eye(3), (B, 1, 1)), np.tile(np.eye(3), (B, 1, 1))
        self.r0, self.t0 = np.zeros((B, 3)), np.zeros((B, 3))
        self.X_star, self.offset = np.zeros((B, N, 3)), np.zeros((B, N, 2))
        self.retreat, self.v0 = np.zeros(B), np.zeros(B)
        self.energy = np.zeros(B, bool)
        self.t_start, self.T, self.d_star = np.zeros(B), np.ones(B), np.ones(B)

    def put(self, i: int, plan: AgentPlan) -> None:
        """Row i holds ``plan`` from now on."""
        self.rigid[i] = plan.rigid
        if plan.rigid:
            self.put_rows(np.array([i]), RigidRows.of_paths([plan.path]), plan.offset[None],
                          [plan.t_start], [plan.T], [plan.d_star_hat])

    def put_rows(self, idx, rows: RigidRows, offset, t_start, T, d_star) -> None:
        """Rows ``idx`` hold the rigid plans ``rows`` (start-speed or min-energy laws) from now on."""
        if not np.isin(rows.law, (ENERGY, START_SPEED)).all():
            raise ValueError("the stacked references know the min_energy and start-speed laws only")
        self.rigid[idx] = True
        self.R0[idx], self.r0[idx], self.t0[idx], self.X_star[idx], self.K[idx] = rows.R0, rows.r0, rows.t0, rows.X_star, rows.K
        self.retreat[idx], self.energy[idx], self.v0[idx] = rows.retreat, rows.law == ENERGY, rows.v0
        self.offset[idx], self.t_start[idx], self.T[idx], self.d_star[idx] = offset, t_start, T, d_star

    def plan(self, i: int, camera) -> AgentPlan:
        """Row i's rigid plan as an :class:`AgentPlan` on ``camera`` (for inspection)."""
        timing = "min_energy" if self.energy[i] else _StartSpeedTiming(float(self.v0[i]))
        # Copies: the row is overwritten by the next plan, the AgentPlan keeps this one.
        path = RigidImagePath(camera, self.R0[i].copy(), self.t0[i].copy(), self.X_star[i].copy(), timing=timing,
                              retreat=float(self.retreat[i]), duration=float(self.T[i]), r0=self.r0[i].copy())
        return AgentPlan(path, self.t_start[i], self.T[i], None, float(self.d_star[i]), offset=self.offset[i].copy())


def rigid_references(rows: PlanRows, idx, t):
    """``(s_ref, ds_ref/dt, Z_ref)`` (b, N, 2), (b, N, 2), (b, N) of the rigid plans ``idx`` (b,) at episode times t (b,)."""
    T, offset = rows.T[idx], rows.offset[idx]
    u = np.minimum(np.maximum((t - rows.t_start[idx]) / T, 0.0), 1.0)
    q_s, dq_s = _StartSpeedTiming(rows.v0[idx])(u)
    energy = rows.energy[idx]
    q, dq = np.where(energy, u, q_s), np.where(energy, 1.0, dq_s)
    _, _, _, X, dX, _ = rigid_path_points(rows.R0[idx], rows.r0[idx], rows.t0[idx], rows.X_star[idx], rows.retreat[idx], q, dq)
    x, v = rigid_path_pixels(X, dX, rows.K[idx])
    s = x + (1.0 - q)[:, None, None] * offset
    ds = np.where((u >= 1.0)[:, None, None], 0.0, (v - dq[:, None, None] * offset) / T[:, None, None])
    return s, ds, rows.d_star[idx][:, None] * X[..., 2]
