"""The learner's env on the native vector env: B sub-envs as one stable-baselines3 ``VecEnv``.

:class:`VectorPolicyEnv` is :class:`controllers.learning.training_env.ServoPolicyEnv` over
:class:`~vs_env.envs.randomizer.ScenarioRandomizer`, for B free cameras or arms (every ``-v2`` id) stepped as
one numpy batch (:class:`~vs_env.envs.vector_env.VisualServoVectorEnv`):

* **the same input and actions**: :func:`controllers.learning.policy_input.policy_matrix` (row b is
  :func:`policy_vector` of sub-env b), the residual on the batched planned-ibvs parts, the
  error-scaled action;
* **the same decisions**: a decision is held for ``decision_every`` env steps, their rewards
  summed; a sub-env whose episode ends within a decision stops there (the vector env runs
  with ``autoreset_mode="disabled"``, so an ended sub-env is not stepped again), and
  ``infos[b]["env_steps"]`` says how many steps it took;
* **the same scenarios**: each sub-env draws its episodes' reset options from its own
  generator, seeded ``seed + b`` like the randomizer of a single env reset with ``seed + b``
  (a drawn scenario the sampler cannot realise is replaced by the next draw, as there).

So sub-env b's first episode is the single training env's ``reset(seed=seed + b)`` episode
(tested: inputs to float32 rounding, rewards to 1e-9). SB3 conventions: ended episodes
restart within the step, ``infos[b]["terminal_observation"]`` holds the ending input,
``infos[b]["TimeLimit.truncated"]`` marks a time-out, and ``infos[b]["is_success"]``,
``"termination"``, ``"error_px"`` and ``"tracking_error_px"`` are the ending step's.

With ``preprocessing="pixels-v1"`` the input is the pixel observation's two images
(:func:`controllers.learning.policy_input.pixel_input`). The pixel env draws its images at every env
step; the policy sees them only at its decisions, so here the vector env runs with feature
observations and the images are drawn by the pixel observation's own renderer
(:class:`vs_env.envs.pixels.PixelObservation`, with the env's image settings and true camera) at the
decision steps only, from the same camera poses: the inputs equal the pixel env's images there
(tested, bit for bit), at a tenth of the rendering.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import vs_env
from controllers.base import saturate
from controllers.contexts import ContextStack
from controllers.learning.actions import ERROR_SCALE_PX, check_action_for, check_decision_every, check_error_scale, error_gain, scale_action
from controllers.learning.curriculum import ToleranceCurriculum
from controllers.learning.policy_input import (PREPROCESSING, check_preprocessing, is_pixels, pixel_input, pixel_space,
                                              policy_matrix, policy_space)
from controllers.learning.residual import PlannerParts, action_size, base_inputs, check_bound, check_mode, compose_action
from controllers.learning.shaping import check_shaping, check_shaping_scale, log_potential
from vs_env.envs.config import EnvConfig
from vs_env.envs.pixels import PixelObservation
from vs_env.envs.randomizer import RETRIES, draw_training_options, randomizer_config
from vs_env.envs.sb3_vec_env import NativeVecEnv
from vs_env.envs.vector_episodes import RESET_KEYS
from vs_env.geometry.se3 import inverse_pose

__all__ = ["VectorPolicyEnv"]

_STEP_KEYS = ("termination", "is_success", "error_px", "tracking_error_px")


class VectorPolicyEnv(NativeVecEnv):
    """B training envs on the native vector env (see the module docstring).

    Parameters
    ----------
    env_id : a vs_env id with a native vector env (``vs_env.VECTOR_ENV_IDS``).
    num_envs : B.
    env_kwargs : dict, the env's keyword arguments.
    residual, residual_bound, decision_every, base_params, preprocessing, action :
        as :class:`controllers.learning.training_env.ServoPolicyEnv`.
    randomize : dict of :func:`~vs_env.envs.randomizer.randomizer_config` settings, or None
        (the env's own sampler, as ``--no-randomize``).
    expert : bool, default False
        Keep planned-ibvs's twists at every observation, for :meth:`expert_outputs` (imitation).
    shaping, shaping_scale : "none" (default) | "log", and its k: the learner's shaping
        ``k (phi(s') - phi(s))`` added to each decision's reward (:func:`controllers.learning.shaping.log_potential`).
    error_scale_px : float, default 50: the error-scaled action's scale (:func:`~controllers.learning.actions.error_gain`).
    curriculum : dict of :class:`~controllers.learning.curriculum.ToleranceCurriculum` settings
        (``start_px``, ``target_rate``, ``factor``, ``window``), or None (the env's own success only).
        A sub-env that succeeds at the curriculum's tolerance ends there as a success, with the env's
        success bonus added to its reward; its ending observation is kept. The vector env has no pause,
        so it is stepped on, unseen, to the decision's end, which advances its pixel-noise generator only.
    """

    def __init__(self, env_id: str, num_envs: int, env_kwargs: dict | None = None, residual: str | None = None,
                 residual_bound: float = 2.0, decision_every: int = 1, base_params: dict | None = None,
                 preprocessing: str = PREPROCESSING, action: str = "twist", randomize: dict | None = None,
                 expert: bool = False, shaping: str = "none", shaping_scale: float = 1.0,
                 error_scale_px: float = ERROR_SCALE_PX, curriculum: dict | None = None):
        if env_id not in vs_env.VECTOR_ENV_IDS:
            raise ValueError(f"{env_id!r} has no native vector env; valid: {', '.join(vs_env.VECTOR_ENV_IDS)}")
        self.residual = None if residual is None else check_mode(residual)
        self.residual_bound = check_bound(residual_bound)
        self.decision_every = check_decision_every(decision_every)
        self.preprocessing = check_preprocessing(preprocessing)
        self.action = check_action_for(action, self.residual)
        self.randomize = None if randomize is None else randomizer_config(**randomize)
        self.shaping = check_shaping(shaping)
        self.shaping_scale = check_shaping_scale(shaping_scale)
        self.error_scale_px = check_error_scale(error_scale_px)
        kw = dict(env_kwargs or {})
        pixels = is_pixels(self.preprocessing)
        if pixels:
            if self.residual is not None or curriculum is not None:
                raise ValueError("preprocessing 'pixels-v1' is for a policy acting alone, without the curriculum")
            # The settings must make a pixel env (a -v3 id: the planar renderer); the images are drawn here.
            EnvConfig.from_kwargs(**{**gym.spec(env_id).kwargs, **kw, "observation": "pixels"})
            kw["observation"] = "features"
        self.venv = gym.make_vec(env_id, num_envs=int(num_envs), vectorization_mode="vector_entry_point",
                                 autoreset_mode="disabled", ground_truth=False, **kw)
        B = self.venv.num_envs
        n_points = self.venv.single_observation_space["features"].shape[0] // 2
        self.render_mode = None
        u = self.venv.unwrapped
        self._pixels = PixelObservation(u.config, u.camera, u.target, u.wMo, B) if pixels else None
        space = (pixel_space(self._pixels.height, self._pixels.width) if pixels
                 else policy_space(n_points, self.residual is not None, self.preprocessing))
        super().__init__(B, space, spaces.Box(-1.0, 1.0, (action_size(self.residual),), np.float32))
        self._parts = PlannerParts(base_params) if (self.residual is not None or expert) else None
        self._stack = None
        self._W, self._H, self._T = np.zeros(B), np.zeros(B), np.zeros(B)
        self._rngs = [np.random.default_rng() for _ in range(B)]
        self._obs = None
        self._twists = (None, None)
        self._actions = None
        self.reset_infos = [{} for _ in range(B)]
        cfg = self.venv.unwrapped.config
        self._success_bonus = float(cfg.success_bonus)
        self.curriculum = None if curriculum is None else ToleranceCurriculum(
            final_px=float(cfg.success_tol_px), num_envs=B, settle_steps=int(cfg.settle_steps), **curriculum)

    # -- scenarios and resets ----------------------------------------------------------------

    def _draw_options(self, b: int) -> dict:
        return {} if self.randomize is None else draw_training_options(self._rngs[b], self.randomize)

    def _restart(self, rows, seeds=None) -> dict:
        """New episodes for ``rows`` (their scenarios drawn), then their contexts; returns the reset info."""
        B = self.num_envs
        mask = np.zeros(B, bool)
        mask[rows] = True
        episodes = [{} for _ in range(B)]
        for b in rows:
            episodes[b] = self._draw_options(b)
        seed = None if seeds is None else [int(x) for x in seeds]
        try:
            obs, info = self.venv.reset(seed=seed, options={"episodes": episodes, "reset_mask": mask})
        except ValueError:
            if self.randomize is None:
                raise
            # A drawn scenario the sampler cannot realise: restart row by row, redrawing each failure
            # (as ScenarioRandomizer does). The first reset must start every sub-env: their own samplers do.
            if seed is not None:
                self.venv.reset(seed=seed)
            for b in rows:
                one = np.zeros(B, bool)
                one[b] = True
                for attempt in range(RETRIES + 1):
                    opts = [{} for _ in range(B)]
                    opts[b] = self._draw_options(b) if attempt else episodes[b]
                    if attempt == RETRIES:
                        opts[b] = {}
                    try:
                        obs, info = self.venv.reset(options={"episodes": opts, "reset_mask": one})
                        break
                    except ValueError:
                        if attempt == RETRIES:
                            raise
                self._take_infos(info, one)
            return self._obs_from(obs)
        self._take_infos(info, mask)
        return self._obs_from(obs)

    def _obs_from(self, obs):
        self._obs = obs
        return obs

    def _take_infos(self, info, mask) -> None:
        if self._pixels is not None:  # the desired images of the new episodes, as the pixel env draws them
            u = self.venv.unwrapped
            rows = np.flatnonzero(mask)
            self._pixels.start(rows, np.stack([u.wMo @ inverse_pose(u.tables.cdMo[b]) for b in rows]))
        for b in np.flatnonzero(mask):
            one = {k: info[k][b] for k in RESET_KEYS if k in info}
            self.reset_infos[b] = one
            cam = one["assumed_camera"]
            self._W[b], self._H[b], self._T[b] = cam.width, cam.height, float(one.get("plan_duration", 4.0))
            if self._parts is not None:
                ctx = self._parts.context(one)
                if self._stack is None or len(self._stack) != self.num_envs:
                    self._stack = ContextStack([ctx] * self.num_envs)
                self._stack.set(b, ctx)

    def _update_twists(self) -> None:
        if self._parts is not None:
            obs = {k: np.asarray(v, dtype=np.float64) for k, v in self._obs.items()}
            self._twists = self._parts.stacked_twists(self._stack, obs)

    def _inputs(self, obs, rows=None) -> np.ndarray:
        """The policy input of the current observation (rows: a subset, default all)."""
        sel = slice(None) if rows is None else rows
        if self._pixels is not None:  # the images at the sub-envs' current camera poses (the pixel env's rule)
            image = self._pixels.render(self.venv.unwrapped.robot.wMc[sel])
            return pixel_input({"image": image, "desired_image": self._pixels.desired[sel]})
        one = {k: np.asarray(v)[sel] for k, v in obs.items()}
        extra = None
        if self.residual is not None:
            T_ff, T_fb = self._twists
            extra = base_inputs(T_ff[sel], T_fb[sel], self._stack.action_scale[sel])
        return policy_matrix(one, self._W[sel], self._H[sel], self._T[sel], extra, self.preprocessing)

    def reset(self):
        B = self.num_envs
        seeds = getattr(self, "_seeds", [None] * B)
        if seeds[0] is not None:
            self._rngs = [np.random.default_rng(int(s)) for s in seeds]
        self._reset_seeds()
        self._restart(np.arange(B), None if seeds[0] is None else seeds)
        self._update_twists()
        return self._inputs(self._obs)

    # -- decisions ---------------------------------------------------------------------------

    def _env_actions(self, r) -> np.ndarray:
        """The env action of every sub-env from the held outputs ``r`` (B, k), at the current observation."""
        if self.residual is None:
            a = compose_action(r, self.residual_bound)  # clipped to [-1, 1] and float32, as ServoPolicyEnv
            if self.action == "error-scaled":
                a = scale_action(a, self._obs["features"], self._obs["desired"], self.error_scale_px)
            return a
        T_ff, T_fb = self._twists
        return compose_action(r, self.residual_bound, self.residual, T_ff, T_fb, action_scale=self._stack.action_scale)

    def expert_outputs(self) -> np.ndarray:
        """The policy outputs (B, k) that make this env act as planned-ibvs at the current observation.

        planned-ibvs's action is ``a* = saturate(T / action_scale)`` (:mod:`controllers.planned_ibvs`).
        A residual's zero output is planned-ibvs; a twist policy's output is ``a*`` itself; an
        error-scaled one's is ``clip(a* / g, -1, 1)`` (:mod:`controllers.learning.actions`; clipped where
        planned-ibvs moves faster than the error scale allows, e.g. early in a plan that leaves the goal).
        """
        if self._parts is None:
            raise ValueError("expert_outputs needs VectorPolicyEnv(..., expert=True)")
        if self.residual is not None:
            return np.zeros((self.num_envs, self.action_space.shape[0]), np.float32)
        T_ff, T_fb = self._twists
        a = saturate((T_ff + T_fb) / self._stack.action_scale)
        if self.action == "error-scaled":
            g = error_gain(self._obs["features"], self._obs["desired"], self.error_scale_px)
            a = np.clip(a / np.maximum(g, 1e-12)[:, None], -1.0, 1.0)
        return a.astype(np.float32)

    def _potential(self):
        if self.shaping == "none":
            return None
        return log_potential(self._obs["features"], self._obs["desired"])

    def step_async(self, actions) -> None:
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        if not np.all(np.isfinite(a)):
            raise ValueError("policy outputs hold NaN or inf")
        self._actions = a

    def step_wait(self):
        B = self.num_envs
        total = np.zeros(B)
        steps = np.zeros(B, np.int64)
        done = np.zeros(B, bool)
        terminated = np.zeros(B, bool)
        ending = {}
        frozen, kept = np.zeros(B, bool), None  # sub-envs the curriculum ended: their ending observation
        phi0 = self._potential()
        for j in range(self.decision_every):
            obs, reward, term, trunc, info = self.venv.step(self._env_actions(self._actions))
            live = ~done
            if self.curriculum is not None:
                reward, term, info, extra = self._curriculum_step(reward, term, info, live)
                if extra.any():  # the env steps them on to the decision's end; they ended here
                    kept = {k: np.array(v) for k, v in obs.items()} if kept is None else kept
                    for k, v in obs.items():
                        kept[k][extra] = v[extra]
                    frozen |= extra
                if frozen.any():
                    obs = {k: np.where(frozen.reshape((B,) + (1,) * (np.ndim(v) - 1)), kept[k], v) for k, v in obs.items()}
            total += np.where(live, reward, 0.0)
            steps += live
            ended = live & (term | trunc)
            if ended.any():
                for b in np.flatnonzero(ended):
                    ending[b] = ({k: info[k][b] for k in _STEP_KEYS}, bool(trunc[b] and not term[b]))
                terminated |= ended & term
                done |= ended
            self._obs = obs
            if done.all():
                break
            self._update_twists()
        self._update_twists()
        if phi0 is not None:  # the ending observation of a finished sub-env is still in self._obs here
            total += self.shaping_scale * (self._potential() - phi0)
        infos = [{"env_steps": int(steps[b])} for b in range(B)]
        if done.any():
            rows = np.flatnonzero(done)
            if self.curriculum is not None:
                self.curriculum.record([bool(ending[b][0]["is_success"]) for b in rows])
                self.curriculum.restart(rows)
            final = self._inputs(self._obs, rows)
            for k, b in enumerate(rows):
                step_info, time_limit = ending[b]
                infos[b].update(step_info)
                infos[b]["terminal_observation"] = final[k]
                infos[b]["TimeLimit.truncated"] = time_limit
            self._restart(rows)
            self._update_twists()
        return self._inputs(self._obs), total.astype(np.float32), done, infos

    def _curriculum_step(self, reward, term, info, live):
        """The env step's reward, terminations and info with the curriculum's successes added."""
        extra = self.curriculum.successes(info["error_px"], live, term)
        if not extra.any():
            return reward, term, info, extra
        termination = np.array(info["termination"], dtype=object)
        termination[extra] = "success"
        info = {**info, "termination": termination, "is_success": np.asarray(info["is_success"], bool) | extra}
        return reward + np.where(extra, self._success_bonus, 0.0), term | extra, info, extra

    def close(self) -> None:
        self.venv.close()

    def _attr_owner(self):
        return self  # the training env's own settings (residual, action, ...), not the raw vector env's
