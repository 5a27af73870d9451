"""The error-scaled action of policies that act alone: a twist that shrinks with the goal error.

A policy's output ``r`` in [-1, 1]^6 is, with ``action="twist"`` (the first policies), the
env's normalised twist itself. To stop within the 1 px tolerance such a policy must output
a few thousandths at the goal, while its Gaussian exploration (and any bias of the network)
is a hundred times larger there, so it circles the goal and times out. With
``action="error-scaled"`` the normalised twist is

    a = clip(g r, -1, 1),   g = min(1, e_rms / ERROR_SCALE_PX)

with ``e_rms`` the RMS goal error of the current observation
(:func:`controllers.policy_input.goal_rms_px`), recomputed at every env step (also while a
decision is held). Near the goal the closed loop is then ``de/dt = g L(s, Z) (v_max, w_max) r``:
any output that points downhill (``e^T L r < 0``) makes the error decay geometrically, and the
exploration noise shrinks with the error too. IBVS itself is of this form
(``-lambda L^+ e = e_rms (-lambda L^+ e / e_rms)``), so the parametrisation loses nothing an
analytic law uses; what the policy must still learn from scratch is the direction
``-L^+ e / e_rms`` as a function of the image, i.e. the interaction matrix's inverse.
ERROR_SCALE_PX = 50 px puts IBVS's gain lambda = 1/s at |r| ~ 0.2 for the default camera at
0.5 m (docs/learning.md, "From scratch").
"""

from __future__ import annotations

import numpy as np

from controllers.policy_input import goal_rms_px

__all__ = ["ACTIONS", "ERROR_SCALE_PX", "SHAPINGS", "LOG_EPS_PX", "check_action", "check_shaping", "error_gain",
           "scale_action", "log_potential", "check_shaping_scale", "check_action_for"]

#: The action parametrisations of a policy acting alone.
ACTIONS = ("twist", "error-scaled")
#: The goal error (RMS px) from which the full action range is available.
ERROR_SCALE_PX = 50.0


#: Learner-side shaping added to the env's reward: none, or the log potential below.
SHAPINGS = ("none", "log")
#: Offset of the log potential (px): bounds it at the goal, far below the 1 px tolerance.
LOG_EPS_PX = 0.1


def check_shaping(name) -> str:
    if name not in SHAPINGS:
        raise ValueError(f"unknown shaping {name!r}; valid choices: {', '.join(SHAPINGS)}")
    return name


def check_shaping_scale(k) -> float:
    k = float(k)
    if not (np.isfinite(k) and k > 0):
        raise ValueError(f"shaping_scale must be a positive number, got {k!r}")
    return k


def check_action_for(action, residual) -> str:
    """``action`` checked, and refused for a residual policy (which composes on planned-ibvs instead)."""
    if check_action(action) != "twist" and residual is not None:
        raise ValueError("action='error-scaled' is for policies acting alone; a residual policy composes on planned-ibvs")
    return action


def log_potential(features, desired) -> np.ndarray:
    """``phi = -ln(e + LOG_EPS_PX)`` with ``e = mean_i |s_i - s*_i|`` (px), the goal error of the -v1 reward.

    The learner's shaping ``--shaping log`` adds ``k (phi(s') - phi(s))`` per decision to the env's
    reward: halving the error earns ``k ln 2`` at 200 px and at 2 px alike, where the env's
    ``"progress"`` reward (linear in px) pays a hundred times less for the last pixels. It telescopes
    like ``"progress"`` (an episode adds ``k ln((e_0 + eps) / (e_end + eps))``), so quitting still
    never beats reaching the goal.
    """
    from vs_env.envs.task import distance_sum  # the -v1 reward's own goal error, batch rows equal to single ones

    n = np.shape(features)[-1] // 2
    return -np.log(distance_sum(features, desired, n) / n + LOG_EPS_PX)


def check_action(name) -> str:
    if name not in ACTIONS:
        raise ValueError(f"unknown action parametrisation {name!r}; valid choices: {', '.join(ACTIONS)}")
    return name


def error_gain(features, desired) -> np.ndarray:
    """``g = min(1, e_rms / ERROR_SCALE_PX)`` of flat feature rows (..., 2N) -> (...)."""
    return np.minimum(1.0, goal_rms_px(features, desired) / ERROR_SCALE_PX)


def scale_action(r, features, desired) -> np.ndarray:
    """``clip(g r, -1, 1)`` (float32) of outputs ``r`` (..., 6) and the observations' features and desired rows."""
    r = np.clip(np.asarray(r, dtype=np.float64), -1.0, 1.0)
    g = error_gain(features, desired)
    return np.clip(np.asarray(g)[..., None] * r, -1.0, 1.0).astype(np.float32)
