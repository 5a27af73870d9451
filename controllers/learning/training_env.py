"""The env as a learner sees it: policy-input observations, optionally a residual on planned-ibvs.

:class:`ServoPolicyEnv` wraps a vs_env env for stable-baselines3: its
observations are :func:`controllers.learning.policy_input.policy_vector`, its actions go
through :func:`controllers.learning.residual.compose_action`, exactly as
:class:`controllers.learning.agent.LearnedAgent` does when it acts.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from controllers.learning.actions import ERROR_SCALE_PX, check_action_for, check_decision_every, check_error_scale, scale_action
from controllers.learning.policy_input import (PREPROCESSING, check_preprocessing, is_pixels, pixel_input, pixel_space,
                                              policy_space, policy_vector)
from controllers.learning.residual import PlannerParts, action_size, base_inputs, check_bound, check_mode, compose_action
from controllers.learning.shaping import check_shaping, check_shaping_scale, log_potential

__all__ = ["ServoPolicyEnv"]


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
    preprocessing : "image-relative-v1" (default) | "image-relative-v2" | "pixels-v1" (the images of a pixel
        observation, ``observation="pixels"``; a policy acting alone), see :mod:`controllers.learning.policy_input`.
    action : "twist" (default) | "error-scaled" (policies acting alone, see
        :mod:`controllers.learning.actions`: the gain follows the current goal error at every env step).
    error_scale_px : float, default 50: the error-scaled action's scale (:func:`~controllers.learning.actions.error_gain`).
    shaping, shaping_scale : "none" (default) | "log" and its k: ``k (phi(s') - phi(s))`` added to
        each decision's reward (:func:`controllers.learning.shaping.log_potential`).

    The reset and step infos are passed through untouched (they hold the
    ground truth for metrics); the policy input is built from the observation
    and the reset info's assumed values only.
    """

    def __init__(self, env: gym.Env, residual: str | None = None, residual_bound: float = 2.0,
                 decision_every: int = 1, base_params: dict | None = None, preprocessing: str = PREPROCESSING,
                 action: str = "twist", shaping: str = "none", shaping_scale: float = 1.0,
                 error_scale_px: float = ERROR_SCALE_PX):
        gym.utils.RecordConstructorArgs.__init__(self, residual=residual, residual_bound=residual_bound,
                                                 decision_every=decision_every, base_params=base_params,
                                                 preprocessing=preprocessing, action=action, shaping=shaping,
                                                 shaping_scale=shaping_scale, error_scale_px=error_scale_px)
        gym.Wrapper.__init__(self, env)
        self.residual = None if residual is None else check_mode(residual)
        self.residual_bound = check_bound(residual_bound)
        self.decision_every = check_decision_every(decision_every)
        self.base_params = dict(base_params or {})
        self.preprocessing = check_preprocessing(preprocessing)
        self.action = check_action_for(action, self.residual)
        self.shaping = check_shaping(shaping)
        self.shaping_scale = check_shaping_scale(shaping_scale)
        self.error_scale_px = check_error_scale(error_scale_px)
        n_points = env.observation_space["features"].shape[0] // 2
        if is_pixels(self.preprocessing):
            if self.residual is not None:
                raise ValueError("preprocessing 'pixels-v1' is for a policy acting alone; a residual reads the plan's parts")
            if "image" not in env.observation_space.spaces:
                raise ValueError("preprocessing 'pixels-v1' needs the pixel observation: make the env with "
                                 "observation='pixels' (a -v3 id)")
            self.observation_space = pixel_space(*env.observation_space["image"].shape[:2])
        else:
            self.observation_space = policy_space(n_points, self.residual is not None, self.preprocessing)
        self.action_space = spaces.Box(-1.0, 1.0, (action_size(self.residual),), np.float32)
        self._parts = PlannerParts(self.base_params) if self.residual is not None else None
        self._ctx = None
        self._geom = None
        self._twists = (None, None)
        self._obs = None

    def _update_twists(self, obs) -> None:
        self._obs = obs
        # Once per env observation, as LearnedAgent.act does.
        if self._parts is not None:
            one = {k: np.asarray(v, dtype=np.float64) for k, v in obs.items()}
            self._twists = self._parts.twists(self._ctx, one)

    def _vector(self, obs) -> np.ndarray:
        self._update_twists(obs)
        if is_pixels(self.preprocessing):
            return pixel_input(obs)
        extra = None if self._parts is None else base_inputs(*self._twists, self._ctx.action_scale)
        return policy_vector(obs, *self._geom, extra=extra, preprocessing=self.preprocessing)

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
        phi0 = None if self.shaping == "none" else log_potential(self._obs["features"], self._obs["desired"])
        for j in range(self.decision_every):
            a = compose_action(action, self.residual_bound, self.residual, *self._twists, action_scale=scale)
            if self.action == "error-scaled":
                a = scale_action(a, self._obs["features"], self._obs["desired"], self.error_scale_px)
            obs, reward, terminated, truncated, info = self.env.step(a)
            total += float(reward)
            if terminated or truncated or j == self.decision_every - 1:
                break
            self._update_twists(obs)
        if phi0 is not None:
            total += self.shaping_scale * (float(log_potential(obs["features"], obs["desired"])) - float(phi0))
        info = {**info, "env_steps": j + 1}  # env steps this decision took (the episode may end early)
        return self._vector(obs), total, terminated, truncated, info
