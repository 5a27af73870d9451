"""A learned residual on planned-ibvs: the base law split into its two parts, and the policy output composed on them.

planned-ibvs (:mod:`controllers.planned_ibvs`) is split into its feed-forward
twist ``T_ff = L^+ ds*/dt`` and its feedback twist ``T_fb = -lambda L^+ (s - s*(t))``
(:class:`PlannerParts`). The residual modes of :func:`compose_action`:

* ``"gain"`` (default): the policy outputs 2 numbers r, and
  ``T = T_ff + [k0 v_fb; k1 w_fb]`` with ``k = 2^(bound r)``: a learned, bounded
  schedule of the translational and rotational feedback gains. The residual
  ``T - (T_ff + T_fb)`` vanishes with the tracking error, so a poor policy can
  slow the servo but never move its goal. (A first version also scaled the
  feed-forward part; PPO drifted those factors off 1 and the plan ran ahead of
  the camera by 15-20 px, so the feed-forward is left exact);
* ``"additive"``: ``clip(a_base + bound * r, -1, 1)`` with ``a_base`` the planned-ibvs
  action (normalised twist). A bias of r leaves a steady-state error.

Either way a zero output is planned-ibvs (to rounding: ``T_ff`` is computed as
the full twist minus ``T_fb``), saturated by the same :func:`controllers.base.saturate`.
The residual policy also sees both parts (:func:`base_inputs`).
"""

from __future__ import annotations

import math

import numpy as np

from controllers import make_controller
from controllers.base import saturate
from controllers.contexts import ContextStack, EpisodeContext
from controllers.learning.policy_input import CLIP

__all__ = ["MODES", "PlannerParts", "compose_action", "base_inputs", "action_size", "check_bound", "check_mode"]

MODES = ("gain", "additive")


def check_bound(bound) -> float:
    b = float(bound)
    if not (math.isfinite(b) and 0.0 < b <= 4.0):
        raise ValueError(f"residual_bound must be in (0, 4], got {bound!r}")
    return b


def check_mode(mode) -> str:
    if mode not in MODES:
        raise ValueError(f"unknown residual mode {mode!r}; valid choices: {', '.join(MODES)}")
    return mode


def action_size(mode: str | None) -> int:
    """Policy output size: 2 gain exponents (v, w) in "gain" mode, a 6-D twist otherwise."""
    return 2 if mode == "gain" else 6


class PlannerParts:
    """planned-ibvs split into its feed-forward ``L^+ ds*/dt`` and feedback ``-lambda L^+ (s - s*(t))`` twists.

    ``stacked_twists(stack, obs)`` returns ``(T_ff, T_fb)`` (B, 6) (m/s, rad/s) of a batch;
    their sum is the planned-ibvs twist (before normalisation and saturation), so a zero
    residual reproduces planned-ibvs (to rounding). ``twists(ctx, obs)`` is the same on one
    sub-env (a stack of one).
    """

    def __init__(self, base_params: dict | None = None):
        params = dict(base_params or {})
        if params.get("smooth_start", 0.0):
            raise ValueError("the residual base does not support smooth_start")
        self.full = make_controller("planned-ibvs", **params)
        self.feedback = make_controller("planned-ibvs", **{**params, "feedforward": False})
        self._stack = None  # the one-row ContextStack of the last context seen

    def context(self, info: dict) -> EpisodeContext:
        """The episode context (assumed K-hat, d-hat*, action_scale) from a reset info."""
        return self.full.context_from_info(info)

    def stacked_twists(self, stack: ContextStack, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        """``(T_ff, T_fb)`` (B, 6) of a batch: its stacked contexts and float64 (B, ...) observation rows."""
        T_fb = self.feedback.twists(stack, obs)
        return self.full.twists(stack, obs) - T_fb, T_fb

    def twists(self, ctx: EpisodeContext, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        """``(T_ff, T_fb)`` of one sub-env from its context and unbatched observation."""
        if self._stack is None or self._stack.contexts[0] is not ctx:
            self._stack = ContextStack([ctx])  # the laws read a context as a stack (of one, here)
        one = {k: np.asarray(v, dtype=float)[None] for k, v in obs.items()}
        T_ff, T_fb = self.stacked_twists(self._stack, one)
        return T_ff[0], T_fb[0]


def compose_action(residual, bound: float, mode: str | None = None, T_ff=None, T_fb=None, action_scale=None) -> np.ndarray:
    """The env action from the policy output ``r`` (clipped to [-1, 1]).

    * ``mode=None`` (a policy acting alone): ``r``;
    * ``"additive"``: ``clip(a_base + bound * r, -1, 1)``, ``a_base`` the planned-ibvs action;
    * ``"gain"``: ``k = 2^(bound * r)`` scales the feedback twist (k0: v, k1: w),
      ``T = T_ff + [k0 v_fb; k1 w_fb]``, normalised and saturated as planned-ibvs.
      The residual ``(k - 1) T_fb`` vanishes with the tracking error, so the goal
      stays the fixed point whatever the policy outputs.
    """
    r = np.clip(np.asarray(residual, dtype=np.float64), -1.0, 1.0)
    r = r.reshape(-1) if r.ndim < 2 else r  # one output (k,), or a batch (B, k) with (B, 6) twists
    if mode is None:
        return r.astype(np.float32)
    scale = np.asarray(action_scale, dtype=np.float64)
    if mode == "additive":
        base = saturate((T_ff + T_fb) / scale)
        return np.clip(base + bound * r, -1.0, 1.0).astype(np.float32)
    k = np.exp2(bound * r)
    T = T_ff + np.concatenate([k[..., :1] * T_fb[..., :3], k[..., 1:2] * T_fb[..., 3:]], axis=-1)
    return saturate(T / scale).astype(np.float32)


def base_inputs(T_ff, T_fb, action_scale) -> np.ndarray:
    """The residual policy's extra input: both planned-ibvs parts as normalised twists (12,)."""
    scale = np.asarray(action_scale, dtype=np.float64)
    return np.clip(np.concatenate([T_ff / scale, T_fb / scale], axis=-1), -CLIP, CLIP)  # (12,) or a batch (B, 12)
