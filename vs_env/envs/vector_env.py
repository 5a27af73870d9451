"""``VisualServoVectorEnv``: B free-flying cameras stepped as one numpy batch.

The vector entry point of ``vs_env/FreeCamera-v0`` and ``-v1``::

    envs = gymnasium.make_vec("vs_env/FreeCamera-v1", num_envs=1024, vectorization_mode="vector_entry_point")

It is built from the single env's parts (:mod:`vs_env.envs`): the same
:class:`~vs_env.envs.config.EnvConfig`, one :class:`~vs_env.envs.scenarios.ScenarioSampler`
drawing each sub-env's scenarios from that sub-env's own generator, the same
:class:`~vs_env.perception.sensors.AnalyticSensor` constants, the
:class:`~vs_env.envs.reference.Reference` tables (with a leading batch axis), the
:class:`~vs_env.envs.task.Task` rules and the :class:`~vs_env.envs.observation.ObservationLayout`.
What is batched: pose integration (the closed-form SE(3) exponential of
:func:`vs_env.sim.kinematics.twist_exp_fast`), projection and visibility, the reference
look-up, errors, success, failures, reward and the observation rows.

Equality with the single env: after ``reset(seed=s)``, sub-env i's first episode is the
single env's ``reset(seed=s + i)`` stepped with the same actions. The scenario, both measured
images and every noise draw are the same numbers (each sub-env consumes its own generator in
the single env's order); the plan comes from the batched planner
(:func:`vs_env.planning.batch.plan_image_paths_batch`, equal to ``plan_image_path`` to 1e-9 px)
with its rounding probe off (within ~2e-9 px), and the per-step arithmetic is numpy's batched
form of the same formulas, so features, reference and errors agree to rounding (tested: features
to 1e-6 px in float64, float32 observations to 1e-4 px; observed equal to the bit in the float32
observations and to ~1e-12 px in float64), and rewards (to 1e-9), terminations and truncations are
equal. Later episodes are reproducible from the seed.

Autoreset (``metadata["autoreset_mode"]``, Gymnasium 1.x): ``"next_step"`` (default, as
Gymnasium's own vector envs) resets a sub-env on the call after the one that ended it; that
call ignores its action and returns the new episode's first observation with reward 0, and
its ``info`` carries the reset keys (``assumed_camera``, ...) masked by ``_key`` to the
restarted sub-envs, so an agent's ``reset(obs, info)`` restarts exactly those. ``"same_step"``
resets within the ending call and returns ``info["final_obs"]``/``info["final_info"]``
(masked by ``_final_obs``), the convention stable-baselines3 needs
(:func:`vs_env.envs.sb3_vec_env.make_sb3_vec_env`). ``"disabled"`` leaves an ended sub-env where it
ended (not stepped, reward 0, not done again) until ``reset(options={"reset_mask": ...})``: the
benchmark's vector backend runs one episode per sub-env that way.

Per-sub-env reset options: ``reset(options=...)`` takes one dict for every sub-env, or
``{"episodes": [dict, ...]}`` with one dict per sub-env, and ``"reset_mask"`` (B,) to reset
only some sub-envs.

Not batched, and refused with a clear error: arms (``robot`` must be ``"free"``), the
unified camera, rendered features and the 3-point virtual plane (``nonplanar9``).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from vs_env.envs.config import EnvConfig, make_camera
from vs_env.envs.observation import ObservationLayout
from vs_env.envs.scenarios import ScenarioSampler
from vs_env.envs.vector_episodes import EpisodeBatch
from vs_env.envs.task import Task, distance_sum
from vs_env.geometry.se3 import inverse_pose
from vs_env.geometry.projective import normalise_lines
from vs_env.perception.sensors import FRONT_EPS, AnalyticSensor
from vs_env.sim.kinematics import compose_poses, rotate_rows, se3_exp_batch
from vs_env.sim.robots import FreeCamera
from vs_env.sim.targets import camera_housing_hits_board_batch, make_target

__all__ = ["VisualServoVectorEnv"]

AUTORESET_MODES = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP,
                   "disabled": AutoresetMode.DISABLED}


class VisualServoVectorEnv(VectorEnv):
    """B free-flying-camera visual-servoing envs in one numpy batch (see the module docstring)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    @staticmethod
    def unsupported(cfg: EnvConfig) -> str | None:
        """Why the vector env cannot batch these settings, or None."""
        refused = {"robot": (cfg.robot, "free"), "camera": (cfg.camera, "pinhole"), "features": (cfg.features, "analytic")}
        for key, (value, only) in refused.items():
            if value != only:
                return (f"the vector env batches {key}={only!r} only, got {value!r}; use the single env "
                        "(gymnasium.make_vec with vectorization_mode='sync' or 'async') for it")
        if cfg.reference_limits:
            return ("the vector env does not batch reference_limits=True (time-scaled plans differ in length); "
                    "use vectorization_mode='sync' or 'async'")
        if cfg.target == "nonplanar9":
            return ("the vector env does not batch the 3-point virtual plane of target='nonplanar9'; "
                    "use vectorization_mode='sync' or 'async'")
        return None

    def __init__(self, num_envs: int, autoreset_mode: str = "next_step", render_mode=None, ground_truth: bool = True,
                 **kwargs):
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if autoreset_mode not in AUTORESET_MODES:
            raise ValueError(f"unknown autoreset_mode {autoreset_mode!r}; valid choices: {', '.join(AUTORESET_MODES)}")
        if render_mode is not None:
            raise ValueError("the vector env does not render; use the single env (render_mode='rgb_array') for pictures")
        self.config = cfg = EnvConfig.from_kwargs(**kwargs)
        why = self.unsupported(cfg)
        if why:
            raise ValueError(why)
        self.num_envs = B = int(num_envs)
        #: Whether step infos carry ``ground_truth`` (metrics need it; training does not, and it costs a fifth of a step).
        self.with_ground_truth = bool(ground_truth)
        self.metadata = {**type(self).metadata, "autoreset_mode": AUTORESET_MODES[autoreset_mode]}
        self.autoreset_mode = AUTORESET_MODES[autoreset_mode]
        self.render_mode = None
        self.camera = make_camera(cfg)
        self.target = make_target(cfg.target)
        self.N, self.M = self.target.n_points, self.target.n_lines
        self.dt, self.max_episode_steps = cfg.dt, cfg.episode_steps
        self.action_scale = cfg.action_scale
        self.task = Task(self.N, cfg.reward, cfg.reward_scale, cfg.success_bonus, cfg.failure_penalty, cfg.success_tol_px,
                         cfg.settle_steps, cfg.min_depth, cfg.allow_feature_loss, np.eye(4))
        self.layout = ObservationLayout(self.camera.width, self.camera.height, self.N, self.M, cfg.dt, False, self.task.goal_key)
        self.single_observation_space = self.layout.space
        self.single_action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, B)
        self.action_space = batch_space(self.single_action_space, B)
        self.sensor = AnalyticSensor(self.camera, self.target.points, self.target.line_ends, unified=False)
        self.sampler = ScenarioSampler(self.camera, self.target, np.eye(4), FreeCamera(), cfg.scenario, cfg.min_depth,
                                       cfg.max_tries, unified=False, board_side=cfg.plan_failure == "fallback")
        K = self.camera.K
        self._K2T, self._c = np.ascontiguousarray(K[:2, :2].T), K[:2, 2].copy()
        self._lo, self._hi = self.sensor.lo, self.sensor.hi
        self._rngs = [None] * B
        n1 = cfg.plan_steps + 1
        self._n_plan = cfg.plan_steps
        self._row0 = np.arange(B) * n1  # row of sub-env b's first plan instant in the flattened tables
        self.episodes = EpisodeBatch(cfg, self.camera, self.target, self.layout, self.sensor, self.sampler, B)
        self._wMc = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
        self._s = np.zeros((B, self.N, 2))
        self._vis = np.ones((B, self.N), bool)
        self._lines = np.zeros((B, self.M, 3))
        self._k = np.zeros(B, np.int64)
        self._settle = np.zeros(B, np.int64)
        self._noise = np.zeros(B)
        self._prev_goal_error = np.zeros(B)
        self._autoreset = np.zeros(B, bool)
        self._started = False
        self._progress = cfg.reward == "progress"

    # -- reset -------------------------------------------------------------------------------

    def reset(self, *, seed=None, options=None):
        B = self.num_envs
        opts = dict(options or {})
        mask = np.asarray(opts.pop("reset_mask", np.ones(B, bool)), bool).reshape(-1)
        if mask.shape != (B,):
            raise ValueError(f"options['reset_mask'] must be (num_envs,) = ({B},) booleans, got shape {mask.shape}")
        per_env = opts.pop("episodes", None)
        if per_env is not None:
            if opts:
                raise ValueError("options['episodes'] (one dict per sub-env) excludes other option keys")
            if len(per_env) != B:
                raise ValueError(f"options['episodes'] must hold num_envs = {B} dicts, got {len(per_env)}")
            per_env = [dict(o or {}) for o in per_env]
        else:
            per_env = [opts] * B
        if seed is not None:
            seeds = [seed + i for i in range(B)] if isinstance(seed, (int, np.integer)) else list(seed)
            if len(seeds) != B:
                raise ValueError(f"seed must be an int or num_envs = {B} ints, got {len(seeds)}")
            for i in np.flatnonzero(mask):
                self._rngs[i], _ = seeding.np_random(int(seeds[i]))
        for i in np.flatnonzero(mask):
            if self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random()
        if not self._started and not mask.all():
            raise ValueError("the first reset must reset every sub-env (reset_mask all True)")
        self._reset_rows(np.flatnonzero(mask), [per_env[i] for i in np.flatnonzero(mask)])
        self._started = True
        self._autoreset[mask] = False
        return self._observe(), self._reset_infos(mask)

    def _reset_rows(self, rows, options) -> None:
        """New episodes for ``rows`` (:meth:`EpisodeBatch.draw`), then their dynamic state."""
        for i, d in zip(rows, self.episodes.draw(rows, options, self._rngs)):
            self._wMc[i] = inverse_pose(d["draw"].cMo)
            self._s[i] = d["s0"]
            self._vis[i] = self.sensor.project(self.sensor.camera_points(self._wMc[i]))[1]
            if self.M:
                self._lines[i] = d["l0"]
            self._k[i], self._settle[i], self._noise[i] = 0, 0, d["req"].noise_px
            if self._progress:
                # The potential of the first observation, on its float32 values as the single env computes it.
                s32 = d["s0"].reshape(-1).astype(np.float32)
                self._prev_goal_error[i] = self.task.goal_error(
                    {"achieved_goal": s32, "desired": self.episodes.template[i, 0, self.layout.slices["desired"]]})

    def _reset_infos(self, mask) -> dict:
        info = self.episodes.infos(mask, self.action_scale)
        Z = rotate_rows(self.target.points[None] - self._wMc[:, None, :3, 3], self._wMc[:, :3, :3])[..., 2]
        info["ground_truth"], info["_ground_truth"] = self._ground_truth(Z), mask.copy()
        return info

    # -- step --------------------------------------------------------------------------------

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float64)
        B = self.num_envs
        if a.shape != (B, 6):
            raise ValueError(f"actions must have shape (num_envs, 6) = ({B}, 6), got {np.shape(actions)}")
        if not np.all(np.isfinite(a)):
            rows = np.flatnonzero(~np.isfinite(a).all(axis=1)).tolist()
            raise ValueError(f"actions of sub-envs {rows} have NaN or inf values; they must be finite (they are clipped to [-1, 1])")
        restart = self._autoreset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(B, bool)
        # With autoreset disabled, an ended sub-env stays where it ended until reset (options["reset_mask"]).
        live = ~restart & ~(self._autoreset if self.autoreset_mode == AutoresetMode.DISABLED else restart)
        twist = np.clip(a, -1.0, 1.0) * self.action_scale
        E = se3_exp_batch(twist, self.dt)
        wMc = compose_poses(self._wMc, E)
        self._wMc = wMc if live.all() else np.where(live[:, None, None], wMc, self._wMc)
        self._k[live] += 1
        reason, terminated, truncated, bonus, info = self._judge(live)
        obs = self._observe()
        reward = self._reward(obs, live) + bonus
        if restart.any():
            rows = np.flatnonzero(restart)
            self._reset_rows(rows, [{}] * len(rows))
            info.update(self._reset_infos(restart))
            obs = self._observe()
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            rows = np.flatnonzero(done)
            info["final_obs"], info["_final_obs"] = obs, done.copy()
            info["final_info"], info["_final_info"] = {k: v for k, v in info.items()}, done.copy()
            self._reset_rows(rows, [{}] * len(rows))
            info.update(self._reset_infos(done))
            obs = self._observe()
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = done
        elif self.autoreset_mode == AutoresetMode.DISABLED:
            self._autoreset = self._autoreset | done
        return obs, reward, terminated, truncated, info

    def _reward(self, obs, live) -> np.ndarray:
        """The single env's reward on the float32 observation rows (:meth:`vs_env.envs.task.Task.compute_reward`)."""
        total = distance_sum(obs["achieved_goal"], obs["desired_goal"], self.N)
        if self._progress:
            e = total / self.N
            r = (self._prev_goal_error - e) * self.task.reward_scale
            self._prev_goal_error = np.where(live, e, self._prev_goal_error)
        else:
            r = total * (-self.task.reward_scale / self.N)
        return np.where(live, r, 0.0)

    def _judge(self, live):
        """Measure every sub-env, then the task's rules: reasons, terminated, truncated, bonus and the step info."""
        B = self.num_envs
        R, t = self._wMc[:, :3, :3], self._wMc[:, :3, 3]
        # X_c = wRc^T (X_w - t_wc), for every sub-env at once.
        P = rotate_rows(self.target.points[None] - t[:, None, :], R)
        Z = P[..., 2]
        front = Z > FRONT_EPS
        uv = self._pixels(P, front)
        for i in np.flatnonzero(live & (self._noise > 0)):  # each sub-env's own generator, in the single env's order
            uv[i] = self.sensor.add_noise(uv[i], self._rngs[i], self._noise[i])
        u, v = uv[..., 0], uv[..., 1]
        vis = front & (u >= self._lo[0]) & (u <= self._hi[0]) & (v >= self._lo[1]) & (v <= self._hi[1])
        all_in = vis.all(axis=1)
        # A feature that is not visible keeps its last seen value.
        upd = live[:, None] & vis
        self._s = np.where(upd[..., None], uv, self._s)
        self._vis = np.where(live[:, None], vis, self._vis)
        lines_ok = np.ones(B, bool)
        if self.M:
            L = rotate_rows((self.target.line_ends[None] - t[:, None, None, :]).reshape(B, -1, 3), R).reshape(B, self.M, 2, 3)
            lines = normalise_lines(np.cross(L[:, :, 0], L[:, :, 1]) @ self.camera.K_inv)
            self._lines = np.where(live[:, None, None], lines, self._lines)
            E = L.reshape(B, -1, 3)
            Ze = E[..., 2]
            ue = self._pixels(E, Ze > FRONT_EPS)
            lines_ok = ((Ze > FRONT_EPS) & ((ue >= self._lo) & (ue <= self._hi)).all(axis=2)).all(axis=1)
        i = np.minimum(self._k, self._n_plan)
        ref = np.take(self.episodes.ref.reshape(-1, self.N, 2), self._row0 + i, axis=0)
        tracking = np.sqrt(_max_sq_distance(self._s, ref))
        error = np.sqrt(_max_sq_distance(self._s, self.episodes.sd))
        cfg = self.config
        # The camera housing against the board (the free camera's target frame is the world frame).
        hits = camera_housing_hits_board_batch(t) & live
        close = live & ~hits & (Z.min(axis=1) < cfg.min_depth)
        lost = live & ~hits & ~close & ~(all_in & lines_ok) & (not cfg.allow_feature_loss)
        ok = live & ~(hits | close | lost)
        near_goal = ok & (error <= cfg.success_tol_px)
        self._settle = np.where(near_goal, self._settle + 1, np.where(ok, 0, self._settle))
        success = near_goal & (self._settle >= cfg.settle_steps)
        terminated = hits | close | lost | success
        truncated = live & ~terminated & (self._k >= self.max_episode_steps)
        reason = np.full(B, None, dtype=object)
        reason[hits], reason[close], reason[lost], reason[success] = "collision", "too_close", "feature_lost", "success"
        bonus = np.where(success, self.task.success_bonus, np.where(terminated, -self.task.failure_penalty, 0.0))
        info = {
            "termination": reason, "_termination": live.copy(),
            "tracking_error_px": np.where(live, tracking, 0.0), "_tracking_error_px": live.copy(),
            "error_px": np.where(live, error, 0.0), "_error_px": live.copy(),
            "is_success": success, "_is_success": live.copy(),
        }
        if self.with_ground_truth:
            info["ground_truth"], info["_ground_truth"] = self._ground_truth(Z), live.copy()
        return reason, terminated, truncated, bonus, info

    def _pixels(self, P, front):
        """``u = fx x + s y + cx``, ``v = fy y + cy`` of camera-frame points (..., 3), x = X/Z (FRONT_EPS where behind)."""
        Z = np.where(front, P[..., 2], FRONT_EPS)
        x, y = P[..., 0] / Z, P[..., 1] / Z
        (fx, sk), (_, fy) = self._K2T.T
        uv = np.empty(P.shape[:-1] + (2,))
        uv[..., 0] = x * fx + y * sk + self._c[0]
        uv[..., 1] = x * 0.0 + y * fy + self._c[1]
        return uv

    def _ground_truth(self, Z) -> dict:
        B = self.num_envs
        cMw = np.zeros((B, 4, 4))
        Rt = np.swapaxes(self._wMc[:, :3, :3], 1, 2)
        cMw[:, :3, :3] = Rt
        cMw[:, :3, 3] = -np.einsum("bij,bj->bi", Rt, self._wMc[:, :3, 3])
        cMw[:, 3, 3] = 1.0
        return {"wMc": self._wMc.copy(), "cMo": cMw, "K": np.broadcast_to(self.camera.K, (B, 3, 3)).copy(),
                "depths": Z.copy(), "cdMo": self.episodes.cdMo.copy(), "d_star": self.episodes.d_star.copy()}

    def _observe(self) -> dict:
        B = self.num_envs
        i = np.minimum(self._k, self._n_plan)
        buf = np.take(self.episodes.template.reshape(-1, self.layout.size), self._row0 + i, axis=0)
        sl = self.layout.slices
        buf[:, sl["features"]] = self._s.reshape(B, -1)
        buf[:, sl["achieved_goal"]] = buf[:, sl["features"]]
        buf[:, sl["visible"]] = self._vis
        if self.M:
            lo, hi = self.layout.bounds["lines"]
            buf[:, sl["lines"]] = np.clip(self._lines.reshape(B, -1), lo, hi)
        return {key: buf[:, a:c] for key, a, c in self.layout.layout}

    def close_extras(self, **kwargs):
        self._started = False


def _max_sq_distance(s: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``max_i |s_i - g_i|^2`` over the points of (B, N, 2) arrays."""
    du, dv = s[..., 0] - g[..., 0], s[..., 1] - g[..., 1]
    return np.maximum.reduce(du * du + dv * dv, axis=1)
