"""What a learned policy sees and does: one preprocessing and one action composition, for training and acting.

The training env (:class:`ServoPolicyEnv`) and :class:`controllers.learned.LearnedAgent`
both call :func:`policy_vector` and :func:`compose_action`, so a policy acts on
exactly the inputs it was trained on.

Observation (preprocessing ``"image-relative-v1"``, float32, N points; ``S = max(W, H)``
of the *assumed* camera, ``c`` its image centre ``((W - 1)/2, (H - 1)/2)``):

==========================  ======  ============================================================
block                       size    value
==========================  ======  ============================================================
tracking error              2N      ``clip((s - s*(t)) / (TRACK_SCALE S), -CLIP, CLIP)``
goal error                  2N      ``(s - s*(1)) / S``
current features            2N      ``(s - c) / S``
reference velocity          2N      ``clip(T ds*/dt / S, -CLIP, CLIP)`` with T = plan duration
reference depth             N       ``clip(d-hat* rho-hat_i(t), 0, DEPTH_CLIP)`` (m)
phase, visible              1 + N   as in the env
planner parts (residual)    12      ``clip(T_ff / scale, +-CLIP)``, ``clip(T_fb / scale, +-CLIP)``
==========================  ======  ============================================================

Pixels are divided by the image size so that one policy serves any resolution;
the tracking error gets a finer scale (``TRACK_SCALE S`` = 12.8 px at 640x480)
because it is small when the plan is followed, and that is where a residual
matters. Only observation entries and the reset info's assumed values are read,
never ``info["ground_truth"]``.

Residual modes (:func:`compose_action`), on top of planned-ibvs split into its
feed-forward twist ``T_ff = L^+ ds*/dt`` and feedback twist ``T_fb = -lambda L^+ (s - s*(t))``
(:class:`PlannerParts`):

* ``"gain"`` (default): the policy outputs 2 numbers r, and
  ``T = T_ff + [k0 v_fb; k1 w_fb]`` with ``k = 2^(bound r)``: a learned, bounded
  schedule of the translational and rotational feedback gains. The residual
  ``T - (T_ff + T_fb)`` vanishes with the tracking error, so a poor policy can
  slow the servo but never move its goal. (A first version also scaled the
  feed-forward part; PPO drifted those factors off 1 and the plan ran ahead of
  the camera by 15-20 px, so the feed-forward is left exact);
* ``"additive"``: ``clip(a_base + bound * r, -1, 1)`` with ``a_base`` the planned-ibvs
  action (normalised twist). A bias of r leaves a steady-state error.

Either way a zero output is planned-ibvs (to rounding: ``T_ff`` is computed as the full twist minus ``T_fb``).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "PREPROCESSING",
    "TRACK_SCALE",
    "CLIP",
    "DEPTH_CLIP",
    "MODES",
    "policy_vector",
    "policy_space",
    "policy_size",
    "action_size",
    "compose_action",
    "base_inputs",
    "PlannerParts",
    "check_bound",
    "check_mode",
    "check_decision_every",
    "ServoPolicyEnv",
    "ScenarioRandomizer",
]

PREPROCESSING = "image-relative-v1"
#: The tracking error is divided by TRACK_SCALE * max(W, H) (12.8 px at 640x480).
TRACK_SCALE = 0.02
#: Bound of the clipped blocks (tracking error, reference velocity).
CLIP = 10.0
#: Depths beyond this (m) are clipped: the desired distances are ~0.5 m.
DEPTH_CLIP = 3.0


def policy_size(n_points: int, residual: bool) -> int:
    """Length of :func:`policy_vector`: ``10N + 1 (+ 12)``."""
    return 10 * n_points + 1 + (12 if residual else 0)


def policy_space(n_points: int, residual: bool) -> spaces.Box:
    """The Box of :func:`policy_vector` (finite bounds from the clipping above)."""
    n = int(n_points)
    lo = np.concatenate([
        np.full(2 * n, -CLIP), np.full(2 * n, -3.0), np.full(2 * n, -2.0), np.full(2 * n, -CLIP),
        np.zeros(n), np.zeros(1), np.zeros(n), np.full(12 if residual else 0, -CLIP),
    ])
    hi = np.concatenate([
        np.full(2 * n, CLIP), np.full(2 * n, 3.0), np.full(2 * n, 2.0), np.full(2 * n, CLIP),
        np.full(n, DEPTH_CLIP), np.ones(1), np.ones(n), np.full(12 if residual else 0, CLIP),
    ])
    return spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)


def policy_vector(obs: dict, width: int, height: int, plan_duration: float, extra=None) -> np.ndarray:
    """The float32 policy input of one (unbatched) env observation (see the module table).

    ``width``, ``height`` and ``plan_duration`` come from the reset info
    (``assumed_camera``, ``plan_duration``). Computed in float64 from the
    observation's values, so the float32 env observation and the agent's
    float64 copy of it give identical vectors.
    """
    f = lambda k: np.asarray(obs[k], dtype=np.float64).reshape(-1)  # noqa: E731
    s, ref, vel, des = f("features"), f("reference"), f("reference_velocity"), f("desired")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(ref))):
        raise ValueError("the observation's features or reference hold NaN or inf; the policy needs finite pixels")
    S = float(max(width, height))
    c = np.tile([(width - 1) / 2.0, (height - 1) / 2.0], len(s) // 2)
    parts = [
        np.clip((s - ref) / (TRACK_SCALE * S), -CLIP, CLIP),
        np.clip((s - des) / S, -3.0, 3.0),
        np.clip((s - c) / S, -2.0, 2.0),
        np.clip(plan_duration * vel / S, -CLIP, CLIP),
        np.clip(f("reference_depth"), 0.0, DEPTH_CLIP),
        f("phase"),
        f("visible"),
    ]
    if extra is not None:
        parts.append(np.asarray(extra, dtype=np.float64).reshape(-1))
    return np.concatenate(parts).astype(np.float32)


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


def _saturate(a: np.ndarray) -> np.ndarray:
    # As ServoAgent: scale the whole twist into the box, keeping its direction.
    peak = float(np.max(np.abs(a)))
    if peak > 1.0:
        a = a / peak
    return np.clip(a, -1.0, 1.0)


class PlannerParts:
    """planned-ibvs split into its feed-forward ``L^+ ds*/dt`` and feedback ``-lambda L^+ (s - s*(t))`` twists.

    ``twists(ctx, obs)`` returns ``(T_ff, T_fb)`` (m/s, rad/s); their sum is the
    planned-ibvs twist (before normalisation and saturation), so a zero
    residual reproduces planned-ibvs (to rounding).
    """

    def __init__(self, base_params: dict | None = None):
        from controllers import make_controller

        params = dict(base_params or {})
        if params.get("smooth_start", 0.0):
            raise ValueError("the residual base does not support smooth_start")
        self.full = make_controller("planned-ibvs", **params)
        self.feedback = make_controller("planned-ibvs", **{**params, "feedforward": False})

    def context(self, info: dict):
        """The episode context (assumed K-hat, d-hat*, action_scale) from a reset info."""
        return self.full._context_from_info(info)

    def twists(self, ctx, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        T_fb = self.feedback.twist(ctx, obs)
        return self.full.twist(ctx, obs) - T_fb, T_fb


def compose_action(residual, bound: float, mode: str | None = None, T_ff=None, T_fb=None, action_scale=None) -> np.ndarray:
    """The env action from the policy output ``r`` (clipped to [-1, 1]).

    * ``mode=None`` (a policy acting alone): ``r``;
    * ``"additive"``: ``clip(a_base + bound * r, -1, 1)``, ``a_base`` the planned-ibvs action;
    * ``"gain"``: ``k = 2^(bound * r)`` scales the feedback twist (k0: v, k1: w),
      ``T = T_ff + [k0 v_fb; k1 w_fb]``, normalised and saturated as planned-ibvs.
      The residual ``(k - 1) T_fb`` vanishes with the tracking error, so the goal
      stays the fixed point whatever the policy outputs.
    """
    r = np.clip(np.asarray(residual, dtype=np.float64).reshape(-1), -1.0, 1.0)
    if mode is None:
        return r.astype(np.float32)
    scale = np.asarray(action_scale, dtype=np.float64)
    if mode == "additive":
        base = _saturate((T_ff + T_fb) / scale)
        return np.clip(base + bound * r, -1.0, 1.0).astype(np.float32)
    k = np.exp2(bound * r)
    T = T_ff + np.concatenate([k[0] * T_fb[:3], k[1] * T_fb[3:]])
    return _saturate(T / scale).astype(np.float32)


def base_inputs(T_ff, T_fb, action_scale) -> np.ndarray:
    """The residual policy's extra input: both planned-ibvs parts as normalised twists (12,)."""
    scale = np.asarray(action_scale, dtype=np.float64)
    return np.clip(np.concatenate([T_ff / scale, T_fb / scale]), -CLIP, CLIP)


def check_decision_every(k) -> int:
    if isinstance(k, bool) or int(k) != k or int(k) < 1:
        raise ValueError(f"decision_every must be a positive integer number of env steps, got {k!r}")
    return int(k)


class ServoPolicyEnv(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The env as a learner sees it: :func:`policy_vector` observations, optionally a residual on planned-ibvs.

    Parameters
    ----------
    env : a vs_env env (Dict observation).
    residual : None (the policy acts alone, default) | "gain" | "additive" (see :func:`compose_action`).
    residual_bound : float, default 2.0
        "gain": largest |log2| of the gain factors (2 -> factors in [1/4, 4]);
        "additive": largest change of each normalised twist component.
    decision_every : int, default 1
        The policy decides every ``decision_every`` env steps and its output is
        held in between (the rewards of those steps are summed, and the step
        info's ``env_steps`` says how many were taken). The planned-ibvs
        base is still evaluated at every env step. At 100 Hz a per-step Gaussian
        exploration averages out within a few steps and leaves PPO almost no
        signal; holding the decision for 0.1 s (10 steps) gives each one a
        measurable effect and a 10 times shorter horizon.
    base_params : dict, optional
        Keyword parameters of the planned-ibvs base (default gains).

    The reset and step infos are passed through untouched (they hold the
    ground truth for metrics); the policy input is built from the observation
    and the reset info's assumed values only.
    """

    def __init__(self, env: gym.Env, residual: str | None = None, residual_bound: float = 2.0,
                 decision_every: int = 1, base_params: dict | None = None):
        gym.utils.RecordConstructorArgs.__init__(self, residual=residual, residual_bound=residual_bound,
                                                 decision_every=decision_every, base_params=base_params)
        gym.Wrapper.__init__(self, env)
        self.residual = None if residual is None else check_mode(residual)
        self.residual_bound = check_bound(residual_bound)
        self.decision_every = check_decision_every(decision_every)
        self.base_params = dict(base_params or {})
        n_points = env.observation_space["features"].shape[0] // 2
        self.observation_space = policy_space(n_points, self.residual is not None)
        self.action_space = spaces.Box(-1.0, 1.0, (action_size(self.residual),), np.float32)
        self._parts = PlannerParts(self.base_params) if self.residual is not None else None
        self._ctx = None
        self._geom = None
        self._twists = (None, None)

    def _update_twists(self, obs) -> None:
        # Once per env observation, as LearnedAgent.act does.
        if self._parts is not None:
            one = {k: np.asarray(v, dtype=np.float64) for k, v in obs.items()}
            self._twists = self._parts.twists(self._ctx, one)
            self._ctx.steps += 1

    def _vector(self, obs) -> np.ndarray:
        self._update_twists(obs)
        extra = None if self._parts is None else base_inputs(*self._twists, self._ctx.action_scale)
        return policy_vector(obs, *self._geom, extra=extra)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        cam = info["assumed_camera"]
        self._geom = (int(cam.width), int(cam.height), float(info.get("plan_duration", 4.0)))
        if self._parts is not None:
            self._ctx = self._parts.context(info)
        return self._vector(obs), info

    def step(self, action):
        scale = None if self._ctx is None else self._ctx.action_scale
        total = 0.0
        for j in range(self.decision_every):
            a = compose_action(action, self.residual_bound, self.residual, *self._twists, action_scale=scale)
            obs, reward, terminated, truncated, info = self.env.step(a)
            total += float(reward)
            if terminated or truncated or j == self.decision_every - 1:
                break
            self._update_twists(obs)
        info = {**info, "env_steps": j + 1}  # env steps this decision took (the episode may end early)
        return self._vector(obs), total, terminated, truncated, info


class ScenarioRandomizer(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Training scenarios drawn like the benchmark's: large rotations, rolls, wrong K-hat and d-hat*, noise.

    On a reset without options the reset options are drawn from the wrapper's
    own generator (seeded by the reset seed, so a seed fixes the episode):

    * ``rotation_deg ~ U(0, max_rotation_deg)``, ``translation ~ U(0, max_translation)`` m;
      with probability ``p_roll`` the axis is the optical axis (a roll), else random;
    * with probability ``p_calibration``: ``calibration_error ~ U(0, max_calibration)`` (all four of fx, fy, cx, cy);
    * with probability ``p_depth``: ``depth_error = exp(U(-ln 2, ln 2))`` (d-hat*/d* in [0.5, 2]);
    * with probability ``p_noise``: ``noise_px ~ U(0, max_noise_px)``.

    Explicit options are passed through unchanged (the evaluation episodes).
    Defaults cover the ``default`` suite's scenarios.
    """

    def __init__(self, env: gym.Env, max_rotation_deg: float = 180.0, max_translation: float = 0.1, p_roll: float = 0.25,
                 p_calibration: float = 0.3, max_calibration: float = 0.5, p_depth: float = 0.3, p_noise: float = 0.2,
                 max_noise_px: float = 1.0):
        gym.utils.RecordConstructorArgs.__init__(
            self, max_rotation_deg=max_rotation_deg, max_translation=max_translation, p_roll=p_roll,
            p_calibration=p_calibration, max_calibration=max_calibration, p_depth=p_depth, p_noise=p_noise,
            max_noise_px=max_noise_px)
        gym.Wrapper.__init__(self, env)
        for name, p in (("p_roll", p_roll), ("p_calibration", p_calibration), ("p_depth", p_depth), ("p_noise", p_noise)):
            if not 0.0 <= float(p) <= 1.0:
                raise ValueError(f"{name} is a probability and must be in [0, 1], got {p!r}")
        if not 0.0 <= float(max_rotation_deg) <= 180.0:
            raise ValueError(f"max_rotation_deg must be in [0, 180], got {max_rotation_deg!r}")
        self.cfg = dict(max_rotation_deg=float(max_rotation_deg), max_translation=float(max_translation), p_roll=float(p_roll),
                        p_calibration=float(p_calibration), max_calibration=float(max_calibration), p_depth=float(p_depth),
                        p_noise=float(p_noise), max_noise_px=float(max_noise_px))
        self._rng = np.random.default_rng()

    def draw_options(self) -> dict:
        c, rng = self.cfg, self._rng
        opts = {"rotation_deg": float(rng.uniform(0.0, c["max_rotation_deg"])),
                "translation": float(rng.uniform(0.0, c["max_translation"]))}
        if rng.uniform() < c["p_roll"]:
            opts.update(axis=(0.0, 0.0, 1.0), translation=0.0)
        if rng.uniform() < c["p_calibration"]:
            opts["calibration_error"] = float(rng.uniform(0.0, c["max_calibration"]))
        if rng.uniform() < c["p_depth"]:
            opts["depth_error"] = float(np.exp(rng.uniform(-math.log(2.0), math.log(2.0))))
        if rng.uniform() < c["p_noise"]:
            opts["noise_px"] = float(rng.uniform(0.0, c["max_noise_px"]))
        return opts

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if options is None:
            # A drawn scenario the sampler cannot realise (e.g. a huge motion with a bad K-hat) is replaced by the next draw.
            for _ in range(20):
                try:
                    return self.env.reset(seed=seed, options=self.draw_options())
                except ValueError:
                    seed = None
            return self.env.reset(seed=seed)
        return self.env.reset(seed=seed, options=options)
