"""Plans that respect the image bounds and the speed limits: ``plan_within_limits``.

Mezouar & Chaumette leave the constraint that keeps the target in view to future
work. This module checks a closed-form plan of
:func:`~vs_env.planning.plan_image_path` and changes it when it violates

* the image bounds with a margin (every planned point, at every instant);
* the speed limits ``|v_k| <= v_max``, ``|w_k| <= w_max`` per component of the
  camera twist (the env clips each component, so that is the limit that
  matters) at the nominal duration.

The rigid model. Under the planner's model every point moves rigidly with the
estimated camera path (docs/math.md §Conventions):

    X_i(q) = R(q) X*_i + b(q),     R(q) = R0 exp(q [r0]),   [r0] = log(R0^T),
    b(q) = (1 - q) t0,             X*_i = rho*_i m*_i,   m*_i = K-hat^-1 [x*_i; 1],

in units of d* (``rho*_i = Z*_i/d*``, the plan's ``depth_ratios(1)``), and the
planned pixels are the K-hat projections ``x_i = K-hat X_i / Z_i``: this is the
collineation path ``G(q) x*_i + tau_i e(q)`` of the paper's eqs. (22), (26)
written point by point. :class:`RigidImagePath` rebuilds a plan in this form
from the plan's public outputs (``camera_path``, ``depth_ratios``) and checks
that it reproduces the plan's points, so that its derivatives are analytic.

Speed: the body twist of the camera per unit of q (derived from
``dX/dq = -v - w x X`` for a point fixed in F*) is

    w(q) = -R(q) r0,     v(q) = d-hat* ((R(q) r0) x b(q) - db/dq),

and per second ``q'(t)/T`` times that. Time-scaling: the twist scales as 1/T,
so the shortest duration that respects both limits is

    T = max(T_nominal, max_t |v_k(t)| / v_max, max_t |w_k(t)| / w_max)

with v, w taken per unit of normalised time (peaks over a dense grid).

Visibility: a retreat along the optical axis. The camera backs off along its
own optical axis during the motion, by ``beta(q) = delta 4 q (1 - q)`` (in
units of d*, zero at both ends, largest half way):

    b_delta(q) = (1 - q) t0 + beta(q) e3.

Backing off shrinks the image of the target toward the principal point (the
angle of a point off the axis falls from ``atan(X/Z)`` to ``atan(X/(Z + beta))``),
which is what brings back the points that a large rotation sweeps out of the
image half way along the path. The path stays the image of a rigid motion (the
planned one plus the retreat), its ends are untouched, and the smallest delta
on a grid that keeps every planned point ``image_margin_px`` inside the image
is kept (the one with the largest margin if none does; ``feasible`` is then
False). This is the "via pose" method of the issue, with the via pose spread
over the whole path so that the velocity stays smooth; Mezouar & Chaumette's
potential-field repulsion would instead bend the image trajectories in pixel
space, which leaves the image of no rigid motion.

Time laws. :func:`start_speed_timing` is the cubic with ``q(0) = 0``,
``q(1) = 1``, ``q'(1) = 0`` and a given start speed ``q'(0) = v0``,

    q(t) = v0 t + (3 - 2 v0) t^2 + (v0 - 2) t^3,
    q'(t) = (1 - t)(v0 + (6 - 3 v0) t),

monotone for ``0 <= v0 <= 3``; ``v0 = 0`` is the minimum-acceleration law
``3t^2 - 2t^3`` (Section 4). A re-plan made while the camera moves continues
its current speed with it instead of restarting from rest.

Arm joint limits along the estimated camera path are not checked here (no IK in
the planning layer, which sits below ``sim``).
"""

from __future__ import annotations

import numpy as np

from vs_env._checks import as_points
from vs_env.cameras import Camera, PinholeCamera
from vs_env.geometry.se3 import log_so3
from vs_env.planning.limits_batch import (
    REBUILD_INSTANTS,
    ConstraintRows,
    RigidRows,
    check_rows,
    law_of,
    limit_rows,
    rebuild_misses,
    rebuild_rows,
    required_margins,
)
from vs_env.planning.planner import plan_image_path
from vs_env.planning.rigid_model import (  # noqa: F401 - the rigid model's primitives, re-exported
    CHECK_INSTANTS,
    REBUILD_TOL,
    PlanCheck,
    PlanConstraints,
    _StartSpeedTiming,
    image_margin_px,
    rigid_offsets,
    rigid_path_pixels,
    rigid_path_points,
    rigid_rotations,
    rigid_twists,
    start_speed_timing,
)
from vs_env.planning.timing import check_instants, timing_law

__all__ = [
    "PlanConstraints",
    "PlanCheck",
    "RigidImagePath",
    "RetimedPath",
    "rigid_path_points",
    "rigid_rotations",
    "rigid_offsets",
    "rigid_path_pixels",
    "rigid_twists",
    "plan_within_limits",
    "check_plan",
    "start_speed_timing",
    "image_margin_px",
    "required_margin_px",
]

def _as_timing(timing):
    if callable(timing):
        return timing
    return timing_law(timing)


def required_margin_px(path, margin_px: float) -> float:
    """The margin a plan can be held to: ``min(margin_px, margin at t = 0, margin at t = 1)``.

    :func:`~vs_env.planning.limits_batch.required_margins` of the plan's ends.
    """
    ends = float(image_margin_px(path.points(np.array([0.0, 1.0])), path.camera).min())
    return float(required_margins(float(margin_px), ends))


def check_plan(path, constraints: PlanConstraints, d_star_hat: float, duration: float | None = None) -> PlanCheck:
    """Check a :class:`RigidImagePath` against ``constraints`` at ``duration`` (default: the path's).

    :func:`~vs_env.planning.limits_batch.check_rows` at B = 1.
    """
    T = float(path.duration if duration is None else duration)
    return check_rows(RigidRows.of_paths([path]), ConstraintRows.of(constraints, 1), [float(d_star_hat)], [T]).check(0)


class RigidImagePath:
    """The K-hat image of a rigid camera path, ``x_i(t) = K-hat X_i(q(t)) / Z_i`` (module docstring).

    Same interface as :class:`~vs_env.planning.ImagePath` for points:
    ``points``, ``point_velocities`` (per unit of normalised time),
    ``depth_ratios`` (``Z_i/d*``), ``camera_path`` (``(R, b/d*)`` with
    ``X = R X* + b``), plus ``twists`` and the chosen ``duration`` (s).

    Parameters
    ----------
    camera : the assumed pinhole camera (K-hat).
    R0, t0 : the estimated initial pose of F* in F, t0 in units of d*.
    X_star : (N, 3) the estimated desired points in F*, units of d*.
    timing : a law name of :data:`~vs_env.planning.TIMING_LAWS` or a callable ``t -> (q, dq/dt)``.
    retreat : delta, the largest retreat along the optical axis (units of d*), 0 for none.
    duration : T (s).
    r0 : the rotation vector of ``R0^T`` if known (it fixes the direction near 180°).
    """

    def __init__(self, camera, R0, t0, X_star, timing="min_acceleration", retreat=0.0, duration=4.0, r0=None):
        if not isinstance(camera, PinholeCamera):
            raise ValueError(f"a rigid image path needs a PinholeCamera (K-hat), got {type(camera).__name__}")
        self.camera = camera
        self.R0 = np.asarray(R0, float)
        self.t0 = np.asarray(t0, float)
        self.X_star = np.asarray(X_star, float)
        self.r0 = log_so3(self.R0.T) if r0 is None else np.asarray(r0, float)
        self.timing = timing
        self._law = _as_timing(timing)
        self.retreat = float(retreat)
        self.duration = float(duration)
        self.motion = "general"

    @property
    def n_points(self) -> int:
        return len(self.X_star)

    def timing_of(self, t):
        """``(q(t), dq/dt)`` of the path's timing law, arrays like t."""
        t, _ = check_instants(t)
        return self._law(t)

    @classmethod
    def of_row(cls, rows: RigidRows, b: int, camera=None) -> "RigidImagePath":
        """Row b of :class:`~vs_env.planning.limits_batch.RigidRows` (on ``camera``, default: its K-hat and image size)."""
        cam = camera if camera is not None else PinholeCamera(rows.K[b], int(rows.size[b, 0]), int(rows.size[b, 1]))
        return cls(cam, rows.R0[b], rows.t0[b], rows.X_star[b], r0=rows.r0[b], timing=law_of(rows.law[b], rows.v0[b], rows.laws[b]),
                   retreat=float(rows.retreat[b]), duration=float(rows.duration[b]))

    def with_changes(self, **kw) -> "RigidImagePath":
        """A copy with other ``timing``, ``retreat`` or ``duration``."""
        args = dict(timing=self.timing, retreat=self.retreat, duration=self.duration)
        args.update(kw)
        return RigidImagePath(self.camera, self.R0, self.t0, self.X_star, r0=self.r0, **args)

    # -- the pose path per unit of q -----------------------------------------------------

    def _eval(self, t):
        t, scalar = check_instants(t)
        q, dq = self._law(t)
        return (scalar, q, dq) + rigid_path_points(self.R0, self.r0, self.t0, self.X_star, self.retreat, q, dq)

    @staticmethod
    def _out(a, scalar):
        return a[0] if scalar else a

    # -- public ---------------------------------------------------------------------------

    def points(self, t):
        """Planned pixels: (N, 2) for scalar t, (T, N, 2) for an array."""
        scalar, *_, X, dX, _ = self._eval(t)
        return self._out(rigid_path_pixels(X, dX, self.camera.K)[0], scalar)

    def point_velocities(self, t):
        """d/dt of :meth:`points` per unit of normalised time."""
        scalar, *_, X, dX, _ = self._eval(t)
        return self._out(rigid_path_pixels(X, dX, self.camera.K)[1], scalar)

    def depth_ratios(self, t):
        """``Z_i(t)/d*``, (N,) or (T, N)."""
        scalar, *_, X, _, _ = self._eval(t)
        return self._out(X[..., 2], scalar)

    def points_velocities_depths(self, t):
        """:meth:`points`, :meth:`point_velocities` and :meth:`depth_ratios` from one evaluation of the path."""
        scalar, *_, X, dX, _ = self._eval(t)
        x, v = rigid_path_pixels(X, dX, self.camera.K)
        return self._out(x, scalar), self._out(v, scalar), self._out(X[..., 2], scalar)

    def camera_path(self, t):
        """``(R(t), b(t)/d*)`` with ``X = R X* + b``: (3, 3)/(3,) or (T, 3, 3)/(T, 3)."""
        scalar, q, dq, R, b, *_ = self._eval(t)
        return self._out(R, scalar), self._out(b, scalar)

    def twists(self, t, d_star_hat: float = 1.0):
        """Body twist of the camera per unit of normalised time: ``(v, w)``, (3,) or (T, 3) each.

        ``w = -q' R r0``, ``v = d-hat* q' ((R r0) x b - db/dq)`` (module docstring);
        divide by the duration for m/s and rad/s.
        """
        scalar, q, dq, R, b, db, X, dX, Rr = self._eval(t)
        v, w = rigid_twists(dq[:, None], Rr, b, db, float(d_star_hat))
        return self._out(v, scalar), self._out(w, scalar)

    @classmethod
    def from_plan(cls, path, desired, timing=None, duration=4.0) -> "RigidImagePath":
        """Rebuild a pinhole plan of :func:`plan_image_path` as a rigid path (module docstring).

        Raises ValueError when the rebuild misses the plan's pixels (e.g. off-plane
        points whose depth fell back to the plane: their planned image is then not
        that of a rigid point).
        """
        camera = path.camera
        if not isinstance(camera, PinholeCamera):
            raise ValueError("only pinhole plans can be rebuilt as rigid paths (the unified camera has no K-hat projection of X)")
        law = timing_law(path.timing)
        half = float(law(np.array([0.5]))[0][0])
        if abs(half - 0.5) > 1e-12:
            raise ValueError(f"the plan's timing law {path.timing!r} does not pass q = 1/2 at t = 1/2")
        R0, t0 = path.camera_path(0.0)
        Rh, _ = path.camera_path(0.5)
        rows = rebuild_rows(camera.K[None], [(camera.width, camera.height)], R0[None], Rh[None], t0[None],
                            path.depth_ratios(1.0)[None], np.asarray(desired, float)[None], path.timing, duration)
        bad, miss = rebuild_misses(rows, path.points(np.linspace(0.0, 1.0, REBUILD_INSTANTS))[None])
        if bad[0]:
            raise ValueError(
                f"the plan is not the image of a rigid motion under its own model (the rebuild misses it by {miss[0]:.3g} px)"
            )
        rigid = RigidImagePath.of_row(rows, 0, camera)
        return rigid if timing is None else rigid.with_changes(timing=timing)


class RetimedPath:
    """A ``min_energy`` plan (q = t) re-timed with another law: ``points(t) = base.points(q(t))``.

    Velocities are ``base.point_velocities(q) q'(t)``. This serves the cameras
    that :class:`RigidImagePath` does not (the unified camera) with any timing,
    e.g. :func:`start_speed_timing`.
    """

    def __init__(self, base, timing, duration=4.0):
        if getattr(base, "timing", None) != "min_energy":
            raise ValueError("RetimedPath needs a plan made with timing='min_energy' (q = t)")
        self.base = base
        self.camera = base.camera
        self.timing = timing
        self._law = _as_timing(timing)
        self.duration = float(duration)
        self.motion = base.motion

    @property
    def n_points(self) -> int:
        return self.base.n_points

    def timing_of(self, t):
        """``(q(t), dq/dt)`` of the path's timing law, arrays like t."""
        t, _ = check_instants(t)
        return self._law(t)

    def _q(self, t):
        t, scalar = check_instants(t)
        q, dq = self._law(t)
        q = np.clip(q, 0.0, 1.0)
        return (q[0], dq[0]) if scalar else (q, dq)

    def points(self, t):
        return self.base.points(self._q(t)[0])

    def point_velocities(self, t):
        q, dq = self._q(t)
        v = self.base.point_velocities(q)
        return v * (dq if np.ndim(dq) == 0 else dq[:, None, None])

    def depth_ratios(self, t):
        return self.base.depth_ratios(self._q(t)[0])

    def distance_ratios(self, t):
        return self.base.distance_ratios(self._q(t)[0])

    def camera_path(self, t):
        return self.base.camera_path(self._q(t)[0])


# -- the constrained planner -------------------------------------------------------------------


def plan_within_limits(
    initial,
    desired,
    camera: Camera,
    on_plane=None,
    motion: str = "general",
    timing="min_acceleration",
    *,
    constraints: PlanConstraints = PlanConstraints(),
    d_star_hat: float = 1.0,
    **plan_kwargs,
) -> RigidImagePath:
    """Plan with :func:`plan_image_path`, then change the plan where it breaks ``constraints``.

    1. Plan (``plan_kwargs`` go to the planner) and rebuild the plan as a rigid path.
    2. Visibility: if a planned point comes closer than ``image_margin_px`` to the
       border, retreat along the optical axis by the smallest delta on the grid
       that keeps every point inside (module docstring).
    3. Speed: lengthen the duration to the shortest that respects ``v_max`` and
       ``w_max`` (linear speeds use ``d_star_hat``, the assumed d*).

    ``timing`` is a law name or a callable ``t -> (q, dq/dt)`` (e.g.
    :func:`start_speed_timing`). Returns a :class:`RigidImagePath` with
    ``duration``, ``retreat``, ``feasible`` (every constraint met) and
    ``check_before``/``check_after`` (:class:`PlanCheck` of the plain plan at the
    nominal duration and of the returned one).
    """
    if not isinstance(constraints, PlanConstraints):
        raise ValueError(f"constraints must be a PlanConstraints, got {type(constraints).__name__}")
    if not isinstance(camera, PinholeCamera):
        raise ValueError(
            f"plan_within_limits needs a PinholeCamera (its visibility method projects with K-hat), got {type(camera).__name__}"
        )
    try:
        d_star_hat = float(d_star_hat)
    except (TypeError, ValueError):
        raise ValueError(f"d_star_hat must be a positive number (m), got {d_star_hat!r}") from None
    if not (np.isfinite(d_star_hat) and d_star_hat > 0):
        raise ValueError(f"d_star_hat must be a positive number (m), got {d_star_hat!r}")
    xs = as_points(desired, 2, "desired points")
    base_timing = timing if isinstance(timing, str) else "min_acceleration"
    plain = plan_image_path(initial, xs, camera, on_plane=on_plane, motion=motion, timing=base_timing, **plan_kwargs)
    rigid = RigidImagePath.from_plan(plain, xs, timing=timing, duration=constraints.duration)
    # Steps 2-3, the one implementation over rows (vs_env.planning.limits_batch) at B = 1.
    rows, b_rows, a_rows = limit_rows(RigidRows.of_paths([rigid]), ConstraintRows.of(constraints, 1), [d_star_hat])
    rigid, before, after = RigidImagePath.of_row(rows, 0, camera), b_rows.check(0), a_rows.check(0)
    rigid.check_before, rigid.check_after, rigid.feasible = before, after, after.ok
    return rigid
