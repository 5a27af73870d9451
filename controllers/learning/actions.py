"""What a policy acting alone outputs, as an env action: the twist, or the error-scaled twist that shrinks with the goal error.

A policy's output ``r`` in [-1, 1]^6 is, with ``action="twist"`` (the first policies), the
env's normalised twist itself. To stop within the 1 px tolerance such a policy must output
a few thousandths at the goal, while its Gaussian exploration (and any bias of the network)
is a hundred times larger there, so it circles the goal and times out. With
``action="error-scaled"`` the normalised twist is

    a = clip(g r, -1, 1),   g = min(1, e_rms / ERROR_SCALE_PX)

with ``e_rms`` the RMS goal error of the current observation
(:func:`controllers.learning.policy_input.goal_rms_px`), recomputed at every env step (also while a
decision is held). Near the goal the closed loop is then ``de/dt = g L(s, Z) (v_max, w_max) r``:
any output that points downhill (``e^T L r < 0``) makes the error decay geometrically, and the
exploration noise shrinks with the error too. IBVS itself is of this form
(``-lambda L^+ e = e_rms (-lambda L^+ e / e_rms)``), so the parametrisation loses nothing an
analytic law uses; what the policy must still learn from scratch is the direction
``-L^+ e / e_rms`` as a function of the image, i.e. the interaction matrix's inverse.
ERROR_SCALE_PX = 50 px puts IBVS's gain lambda = 1/s at |r| ~ 0.2 for the default camera at
0.5 m (docs/learning.md, "From scratch"). A larger scale ``E`` (``error_scale_px``, recorded in the
policy file) gives the output finer resolution near the goal: the same twist needs an output
``E / 50`` times larger, so the network's absolute error is that much smaller relative to it, at
the cost of top speed below ``E`` px.
"""

from __future__ import annotations

import numpy as np

from controllers.learning.policy_input import goal_rms_px

__all__ = ["ACTIONS", "ERROR_SCALE_PX", "check_action", "check_action_for", "check_decision_every", "check_error_scale",
           "error_gain", "scale_action"]

#: The action parametrisations of a policy acting alone.
ACTIONS = ("twist", "error-scaled")
#: The goal error (RMS px) from which the full action range is available.
ERROR_SCALE_PX = 50.0


def check_error_scale(e) -> float:
    """The error scale (px) of the error-scaled action: a positive finite number."""
    e = float(e)
    if not (np.isfinite(e) and e > 0):
        raise ValueError(f"error_scale_px must be a positive number of pixels, got {e!r}")
    return e


def check_decision_every(k) -> int:
    """The hold of a decision: the policy's output is applied for ``k`` env steps (a positive integer)."""
    if isinstance(k, bool) or int(k) != k or int(k) < 1:
        raise ValueError(f"decision_every must be a positive integer number of env steps, got {k!r}")
    return int(k)


def check_action_for(action, residual) -> str:
    """``action`` checked, and refused for a residual policy (which composes on planned-ibvs instead)."""
    if check_action(action) != "twist" and residual is not None:
        raise ValueError("action='error-scaled' is for policies acting alone; a residual policy composes on planned-ibvs")
    return action


def check_action(name) -> str:
    if name not in ACTIONS:
        raise ValueError(f"unknown action parametrisation {name!r}; valid choices: {', '.join(ACTIONS)}")
    return name


def error_gain(features, desired, scale_px: float = ERROR_SCALE_PX) -> np.ndarray:
    """``g = min(1, e_rms / scale_px)`` of flat feature rows (..., 2N) -> (...)."""
    return np.minimum(1.0, goal_rms_px(features, desired) / scale_px)


def scale_action(r, features, desired, scale_px: float = ERROR_SCALE_PX) -> np.ndarray:
    """``clip(g r, -1, 1)`` (float32) of outputs ``r`` (..., 6) and the observations' features and desired rows."""
    r = np.clip(np.asarray(r, dtype=np.float64), -1.0, 1.0)
    g = error_gain(features, desired, scale_px)
    return np.clip(np.asarray(g)[..., None] * r, -1.0, 1.0).astype(np.float32)
