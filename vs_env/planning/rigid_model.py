"""The rigid model of the constrained plans, point by point: the primitives both the scalar and the batched
constrained planners evaluate (:mod:`vs_env.planning.constraints` gives the model and the method,
:mod:`vs_env.planning.limits_batch` runs it over rows).

``R(q) = R0 exp(q [r0])``, ``b(q) = (1 - q) t0 + delta 4 q (1 - q) e3``, ``X = R X* + b``, the K-hat
pixels ``x = (K X)_12 / (K X)_3``, the body twist ``w = -q' R r0``, ``v = d-hat* q' ((R r0) x b - db/dq)``,
the start-speed timing law, the constraints and the image margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vs_env.cameras import Camera
from vs_env.geometry.se3 import exp_so3

__all__ = ["CHECK_INSTANTS", "REBUILD_TOL", "PlanConstraints", "PlanCheck", "image_margin_px", "start_speed_timing",
           "rigid_rotations", "rigid_offsets", "rigid_path_points", "rigid_path_pixels", "rigid_twists"]

#: Instants of the dense grid on which margins and speed peaks are measured.
CHECK_INSTANTS = 2001
#: A rebuilt rigid path must reproduce the plan's pixels to this fraction of the image size.
REBUILD_TOL = 1e-7


# -- timing ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _StartSpeedTiming:
    v0: float

    def __call__(self, t):
        t = np.asarray(t, float)
        v0 = self.v0
        q = v0 * t + (3.0 - 2.0 * v0) * t**2 + (v0 - 2.0) * t**3
        dq = (1.0 - t) * (v0 + (6.0 - 3.0 * v0) * t)
        return q, dq


def start_speed_timing(v0: float):
    """The cubic timing law that starts at ``q'(0) = v0`` and stops at t = 1 (module docstring).

    ``v0`` is per unit of normalised time, in [0, 3] (beyond 3 the law would
    overshoot q = 1 and come back). Returns ``t -> (q, dq/dt)``, like
    :func:`~vs_env.planning.timing.timing_law`.
    """
    try:
        v0 = float(v0)
    except (TypeError, ValueError):
        raise ValueError(f"v0 (the start speed dq/dt) must be a number, got {v0!r}") from None
    if not (np.isfinite(v0) and 0.0 <= v0 <= 3.0):
        raise ValueError(f"the start speed v0 = dq/dt(0) must lie in [0, 3] for a monotone law, got {v0}")
    return _StartSpeedTiming(v0)


# -- constraints and checks ---------------------------------------------------------------


@dataclass(frozen=True)
class PlanConstraints:
    """Limits a plan must respect (None switches a check off).

    Attributes
    ----------
    image_margin_px : every planned point keeps this distance (px) from the image border; default 20.
    v_max, w_max : per-component limits of the camera twist (m/s, rad/s); default None (unchecked).
    duration : the nominal duration T (s); time-scaling only ever lengthens it. Default 4.
    max_retreat : largest retreat delta tried, in units of d* (default 2).
    retreat_steps : number of retreat values on the grid [0, max_retreat] (default 41).
    """

    image_margin_px: float | None = 20.0
    v_max: float | None = None
    w_max: float | None = None
    duration: float = 4.0
    max_retreat: float = 2.0
    retreat_steps: int = 41

    def __post_init__(self):
        def number(name, allow_zero, allow_none, what):
            v = getattr(self, name)
            if v is None and allow_none:
                return
            try:
                x = float(v)
            except (TypeError, ValueError):
                x = np.nan
            if not (np.isfinite(x) and (x > 0 or (allow_zero and x == 0))):
                raise ValueError(f"{name} must be {what}, got {v!r}")

        number("image_margin_px", True, True, "a finite number of pixels >= 0, or None")
        number("v_max", False, True, "a positive finite speed (m/s), or None")
        number("w_max", False, True, "a positive finite angular speed (rad/s), or None")
        number("duration", False, False, "a positive number of seconds")
        number("max_retreat", True, False, "a finite number >= 0 (units of d*)")
        if not isinstance(self.retreat_steps, (int, np.integer)) or self.retreat_steps < 1:
            raise ValueError(f"retreat_steps must be an integer >= 1, got {self.retreat_steps!r}")


@dataclass(frozen=True)
class PlanCheck:
    """What a plan does against the constraints, at a given duration.

    ``margin_px`` is the smallest distance of a planned point to the image
    border (negative outside); ``peak_v``/``peak_w`` the largest twist
    components (m/s, rad/s) at ``duration``.
    """

    margin_px: float
    peak_v: float
    peak_w: float
    duration: float
    in_image: bool
    speed_ok: bool

    @property
    def ok(self) -> bool:
        return self.in_image and self.speed_ok


def image_margin_px(points, camera: Camera) -> np.ndarray:
    """Signed distance (px) of pixels (..., 2) to the border of ``camera``'s image (negative outside).

    The image spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]`` (pixel centres at integers).
    """
    p = np.asarray(points, float)
    u, v = p[..., 0], p[..., 1]
    return np.minimum.reduce([u + 0.5, camera.width - 0.5 - u, v + 0.5, camera.height - 0.5 - v])




E3 = np.array([0.0, 0.0, 1.0])


def rigid_rotations(R0, r0, q):
    """``R(q) = R0 exp(q [r0])`` and ``R(q) r0`` at L instants q (shapes as :func:`rigid_path_points`)."""
    R = R0 @ exp_so3(q[:, None] * r0)
    Rr = R @ r0 if np.ndim(r0) == 1 else np.matmul(R, r0[:, :, None])[..., 0]  # (L, 3)
    return R, Rr


def rigid_offsets(t0, retreat, q):
    """``b = (1 - q) t0 + delta 4 q (1 - q) e3`` and ``db/dq`` at L instants q, (L, 3) each."""
    retreat = np.asarray(retreat, float)
    b = (1.0 - q)[:, None] * t0 + (retreat * 4.0 * q * (1.0 - q))[:, None] * E3
    db = -t0 + (retreat * 4.0 * (1.0 - 2.0 * q))[:, None] * E3
    return b, db


def rigid_path_points(R0, r0, t0, X_star, retreat, q, dq):
    """The rigid model at L instants q (L,) (module docstring): ``(R, b, db/dq, X, dX/dt, R r0)``.

    One path at L instants (R0 (3, 3), r0, t0 (3,), X_star (N, 3), a float retreat), or L
    paths at one instant each (R0 (L, 3, 3), r0, t0 (L, 3), X_star (L, N, 3), retreat (L,)):
    ``R = R0 exp(q [r0])``, ``b = (1 - q) t0 + delta 4 q (1 - q) e3``, ``X = R X* + b`` (L, N, 3)
    and ``dX/dt = q' ((R r0) x (R X*) + db/dq)``, q' = dq (per unit of normalised time).
    """
    R, Rr = rigid_rotations(R0, r0, q)
    b, db = rigid_offsets(t0, retreat, q)
    RX = np.matmul(R, np.swapaxes(X_star, -1, -2)).transpose(0, 2, 1)  # (L, N, 3)
    # dX/dq = R [r0] X* + db/dq = (R r0) x (R X*) + db/dq
    dX = np.cross(Rr[:, None, :], RX) + db[:, None, :]
    return R, b, db, RX + b[:, None, :], dX * dq[:, None, None], Rr


def rigid_path_pixels(X, dX, K):
    """K-hat pixels of points X (L, N, 3) and their velocities from dX: ``x = (K X)_12 / (K X)_3``; K (3, 3) or (L, 3, 3)."""
    KT = np.swapaxes(K, -1, -2)
    h, dh = X @ KT, dX @ KT
    x = h[..., :2] / h[..., 2:3]
    return x, (dh[..., :2] - x * dh[..., 2:3]) / h[..., 2:3]


def rigid_twists(dq, Rr, b, db, d_star_hat):
    """Body twist per unit of normalised time: ``w = -q' R r0``, ``v = d-hat* q' ((R r0) x b - db/dq)``."""
    return d_star_hat * dq * (np.cross(Rr, b) - db), -dq * Rr
