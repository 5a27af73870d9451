"""The visual-servoing Gymnasium environment, composed of named parts (after panda-gym's Robot/Task/Env).

=====================  ======================================  =========================================
part                   module                                  holds
=====================  ======================================  =========================================
config                 :mod:`vs_env.envs.config`               the settings, validated once
scenario sampler       :mod:`vs_env.envs.scenarios`            reset options, poses from the true geometry, IK
reference              :mod:`vs_env.envs.reference`            per-step tables of the plan (or its fallback)
sensor                 :mod:`vs_env.perception.sensors`        analytic (pinhole, unified) or rendered features
task                   :mod:`vs_env.envs.task`                 success, failures, reward
observation layout     :mod:`vs_env.envs.observation`          the ``Dict`` space and its float32 rows
robot                  :mod:`vs_env.sim.robots`                free camera or arm: twist, reach, ground truth
=====================  ======================================  =========================================

Data goes one way: sampler -> episode -> reference -> sensor -> task -> observation; this
class only wires them. A reset draws a scenario, measures the initial and desired images
(with noise), plans the image-space reference from those two images and the ASSUMED
camera (K-hat, d-hat*) alone, and tabulates it. A step moves the camera by the twist,
measures, and asks the task. The observation keys are documented in
:mod:`vs_env.envs.observation`, terminations and rewards in :mod:`vs_env.envs.task`.

Action: ``Box(-1, 1, (6,))``; the camera twist ``[v; w]`` (camera frame) is
``clip(action, -1, 1) * action_scale`` with ``action_scale = [v_max]*3 + [w_max]*3``
(defaults 0.25 m/s, 1.5 rad/s). NaN or inf actions raise ``ValueError``.

The keyword settings are the fields of :class:`~vs_env.envs.config.EnvConfig` (documented there); the
registered ids set ``robot``, ``camera`` and, for ``-v1``, ``reward``, ``reward_scale`` and ``plan_failure``.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vs_env.envs.config import EnvConfig, make_camera
from vs_env.envs.observation import MAX_DEPTH, ObservationLayout
from vs_env.envs.reference import Reference, plan_feasibility
from vs_env.envs.options import calibrated_K, parse_options
from vs_env.envs.scenarios import VISIBILITY_MARGIN_PX, Episode, ScenarioSampler
from vs_env.envs.task import TERMINATIONS, Task, max_sq_distances
from vs_env.geometry.se3 import inverse_pose, make_pose
from vs_env.perception.sensors import make_sensor
from vs_env.planning import PlanningError, plan_image_path
from vs_env.planning.constraints import PlanConstraints, plan_within_limits
from vs_env.sim.robots import Arm, FreeCamera
from vs_env.sim.targets import BOARD_THICKNESS, CAMERA_RADIUS, build_table, build_target_body, make_target

__all__ = ["VisualServoEnv", "TERMINATIONS", "MAX_DEPTH", "CAMERA_RADIUS"]

#: Where the target sits for the arms: on the table, in front of the base (world frame, m).
ARM_TARGET_POSITION = (0.40, 0.0, BOARD_THICKNESS)


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


class VisualServoEnv(gym.Env):
    """Eye-in-hand visual servoing toward a desired image along a planned image-space reference."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, render_mode: str | None = None, **kwargs):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid choices: None, rgb_array")
        self._init_kwargs = {**kwargs, "render_mode": render_mode}
        self.config = cfg = EnvConfig.from_kwargs(**kwargs)
        self.render_mode = render_mode
        # Instance metadata: render_fps follows dt (the class-level dict is never mutated).
        self.metadata = {**type(self).metadata, "render_fps": int(round(1.0 / cfg.dt))}
        self.dt, self.plan_duration, self.max_episode_steps = cfg.dt, cfg.plan_duration, cfg.episode_steps
        self.is_unified = cfg.is_unified
        self.camera = make_camera(cfg)
        self.target = make_target(cfg.target)
        self.N, self.M = self.target.n_points, self.target.n_lines
        self.action_scale = cfg.action_scale
        self._scale_list = self.action_scale.tolist()
        # World: the free camera flies around a target at the origin; the arms see it on a table.
        free = cfg.robot == "free"
        self.wMo = np.eye(4) if free else make_pose(np.eye(3), ARM_TARGET_POSITION)
        self.task = Task(self.N, cfg.reward, cfg.reward_scale, cfg.success_bonus, cfg.failure_penalty, cfg.success_tol_px,
                         cfg.settle_steps, cfg.min_depth, cfg.allow_feature_loss, self.wMo)
        self.layout = ObservationLayout(self.camera.width, self.camera.height, self.N, self.M, cfg.dt, self.is_unified,
                                        self.task.goal_key)
        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = self.layout.space

        Xw = self.target.points @ self.wMo[:3, :3].T + self.wMo[:3, 3]
        Lw = self.target.line_ends @ self.wMo[:3, :3].T + self.wMo[:3, 3]
        # Two scenes: ``sim`` holds the robot (physics, collisions, the external view); ``camera_sim``
        # only the static scene the camera sees, so that the camera image neither pays for the arm's
        # meshes nor sees the free camera's marker (an eye-in-hand camera does not see its own arm).
        self.sim = self.camera_sim = None
        if not free or render_mode == "rgb_array":
            self.sim = self._scene(free)
        if cfg.features == "rendered" or render_mode == "rgb_array":
            self.camera_sim = self._scene(free)
        self.robot = FreeCamera() if free else Arm(self.sim, cfg.robot, cfg.control)
        self.sensor = make_sensor(cfg.features, self.camera, Xw, Lw, self.is_unified, self.camera_sim, self.target)
        self.sampler = ScenarioSampler(self.camera, self.target, self.wMo, self.robot, cfg.scenario, cfg.min_depth,
                                       cfg.max_tries, self.is_unified, board_side=cfg.plan_failure == "fallback")
        self._K = _readonly(self.camera.K)
        self._wMo_is_identity = free
        self._robot_truth = bool(self.robot.truth())  # the arm's joints; nothing for the free camera
        self._eye4 = np.eye(4)
        self._progress = cfg.reward == "progress"
        self._omni_renderer = None
        self._k = None  # no episode yet
        self._closed = False

    def _scene(self, free: bool):
        from vs_env.sim.pybullet_sim import PyBullet

        sim = PyBullet(dt=self.dt)
        build_target_body(sim, self.target, self.wMo)
        if not free:
            build_table(sim)
        return sim

    # -- reset -----------------------------------------------------------------------------

    def reset(self, *, seed=None, options=None):
        if self._closed:
            raise RuntimeError("the env is closed; make a new one")
        super().reset(seed=seed)
        cfg = self.config
        req = parse_options(options, target_name=self.target.name, motion=cfg.motion, noise_px=cfg.noise_px,
                            calibration_error=cfg.calibration_error, depth_error=cfg.depth_error,
                            max_noise_px=0.25 * max(self.camera.width, self.camera.height))
        assumed = self.camera.with_intrinsics(calibrated_K(self.camera.K, req.calibration_error))
        episode = self.sampler.sample(self.np_random, req, lambda draw: self._realise(draw, req, assumed))
        self._start(episode)
        return self._observe(), self._reset_info()

    def _realise(self, draw, req, assumed):
        """The two measured images of a drawn scenario, and the plan from them: ``(episode, None)`` or ``(None, why)``."""
        wMc0, wMcd = self.wMo @ inverse_pose(draw.cMo), self.wMo @ inverse_pose(draw.cdMo)
        s0, sd, l0, ld, why = self.sensor.end_images(wMc0, wMcd)
        if why is not None:
            return None, why
        if req.noise_px > 0:
            s0 = self.sensor.add_noise(s0, self.np_random, req.noise_px)
            sd = self.sensor.add_noise(sd, self.np_random, req.noise_px)
        lines = {}
        if self.M:
            lines = {"initial_conics": l0, "desired_conics": ld} if self.is_unified else {"initial_lines": l0, "desired_lines": ld}
        # The true desired plane distance d*, and d-hat*.
        d_star = self.target.plane_distance(draw.cdMo) if self.target.on_plane.sum() >= 3 else float(draw.cdMo[2, 3])
        cfg, path, plan_error, T = self.config, None, None, self.config.plan_duration
        try:
            if cfg.reference_limits:
                limits = PlanConstraints(image_margin_px=VISIBILITY_MARGIN_PX, v_max=cfg.v_max, w_max=cfg.w_max, duration=T)
                path = plan_within_limits(s0, sd, assumed, self.target.on_plane, req.motion, cfg.timing, constraints=limits,
                                          d_star_hat=req.depth_factor * d_star)
                T = float(path.duration)
            else:
                path = plan_image_path(s0, sd, assumed, on_plane=self.target.on_plane, motion=req.motion,
                                       timing=cfg.timing, **lines)
        except (PlanningError, ValueError) as exc:
            if cfg.plan_failure == "redraw":
                return None, f"no valid plan: {exc}"
            path, plan_error = None, str(exc)
        return Episode(draw.cdMo, draw.cMo, draw.robot_state, req.noise_px, assumed, req.depth_factor, req.motion,
                       s0, sd, l0, ld, path, plan_error, d_star, req.depth_factor * d_star, plan_duration=T), None

    def _start(self, ep: Episode) -> None:
        cfg = self.config
        # A time-scaled reference (reference_limits) lasts longer than the setting: its own number of steps.
        T = ep.plan_duration
        steps = cfg.plan_steps if T == cfg.plan_duration else int(math.ceil(T / cfg.dt - 1e-9))
        if ep.path is not None:
            ref = Reference.from_path(ep.path, steps, cfg.dt, T, ep.d_star_hat, self.is_unified, self.M > 0)
        else:
            ref = Reference.hold(ep.sd, ep.ld, steps, cfg.dt, T, ep.d_star_hat, self.is_unified)
        wMc_star = self.wMo @ inverse_pose(ep.cdMo)
        if ep.feasibility is None:
            ep.feasibility = plan_feasibility(ref, ep.path, self.camera, VISIBILITY_MARGIN_PX, cfg.dt, T,
                                              ep.d_star_hat, cfg.v_max, cfg.w_max, self.robot, wMc_star)
        self._episode, self._ref = ep, ref
        if cfg.reference_limits and cfg.max_episode_steps is None and cfg.time_limit is None:
            # A time-scaled plan gets the default 1.5 plan durations too.
            self.max_episode_steps = max(cfg.episode_steps, int(round(1.5 * T / cfg.dt)))
        self._n_plan = ref.n_steps
        self._template = self.layout.template(ref, ep.sd, ep.ld)
        # (n+1, 2, N, 2): the reference and the desired image, for the per-step errors in one pass.
        self._targets = np.stack([ref.points, np.broadcast_to(ep.sd, ref.points.shape)], axis=1)
        self._ref_rows = ref.points.reshape(self._n_plan + 1, -1).tolist()
        self._desired_row = ep.sd.reshape(-1).tolist()
        # The plain-float path: pinhole, no lines, no noise, no rendering.
        self._fast_pinhole = not self.sensor.rendered and ep.noise_px == 0.0 and not self.is_unified and self.M == 0
        self._fast_points = self.sensor.fast_points
        self._cdMo, self._d_star = _readonly(ep.cdMo), float(ep.d_star)
        self.robot.start(ep.robot_state, self.wMo @ inverse_pose(ep.cMo))
        self._k, self._termination = 0, None
        self.task.reset()
        P = self.sensor.camera_points(self.robot.wMc)
        self._depths = P[:, 2]
        self._s = ep.s0.copy()  # the initial image the plan was computed from
        self._vis = self.sensor.project(P)[1] if not self.sensor.rendered else np.ones(self.N, bool)
        self.sensor.start(ep.l0)
        self._lines = None if ep.l0 is None else ep.l0.copy()
        self._prev_goal_error = None

    def _reset_info(self) -> dict:
        ep = self._episode
        return {
            "assumed_camera": ep.assumed,
            "d_star_hat": float(ep.d_star_hat),
            "action_scale": self.action_scale.copy(),
            "dt": self.dt,
            "plan_duration": ep.plan_duration,
            "n_points": self.N,
            "on_plane": self.target.on_plane.copy(),
            "motion": ep.motion,
            "plan_ok": ep.path is not None,
            "plan_error": ep.plan_error,
            "plan_feasibility": dict(ep.feasibility),
            "ground_truth": self._ground_truth(),
        }

    # -- step ------------------------------------------------------------------------------

    def step(self, action):
        if self._k is None:
            raise RuntimeError("call reset() before step()" if not self._closed else "the env is closed")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (6,):
            raise ValueError(f"action must have shape (6,) (the normalised twist [v; w]), got {np.shape(action)}")
        # Plain floats: six numbers are cheaper to check and clip one by one than through numpy.
        twist = []
        for x, scale in zip(a.tolist(), self._scale_list):
            if not math.isfinite(x):
                raise ValueError(f"action has NaN or inf values: {a.tolist()}; it must be finite (it is clipped to [-1, 1])")
            twist.append((1.0 if x > 1.0 else -1.0 if x < -1.0 else x) * scale)
        robot_reason = self.robot.apply_twist(twist, self.dt)
        self._k += 1
        wMc = self.robot.wMc
        i = self._k if self._k < self._n_plan else self._n_plan
        fast = self._fast_points(wMc) if self._fast_pinhole else None
        if fast is not None:
            uv, depths, nearest = fast
            dd_ref, dd_des = max_sq_distances(uv, self._ref_rows[i], self._desired_row)
            tracking_px, error_px = math.sqrt(dd_ref), math.sqrt(dd_des)
            self._s, self._depths, self._vis, all_ok = np.array(uv).reshape(-1, 2), np.array(depths), self.sensor.all_visible, True
        else:
            uv, vis, all_in, nearest, P = self.sensor.measure(wMc, self.np_random, self._episode.noise_px)
            self._depths = P[:, 2]
            self._s = uv if all_in else np.where(vis[:, None], uv, self._s)
            self._vis = vis
            all_ok = all_in
            if self.M:
                self._lines = self.sensor.lines(wMc)
                all_ok = all_in and self.sensor.lines_found(wMc)
            # Squared feature distances to the reference s*(t) (row 0) and to the desired image (row 1).
            D = self._s - self._targets[i]
            D *= D
            dd = np.maximum.reduce(np.add.reduce(D, axis=2), axis=1).tolist()
            tracking_px, error_px = math.sqrt(dd[0]), math.sqrt(dd[1])
        reason = self.task.check(robot_reason, wMc[:3, 3], self.robot, nearest, all_ok, error_px)
        self._termination = reason
        terminated = reason is not None
        truncated = not terminated and self._k >= self.max_episode_steps
        info = {
            "termination": reason,
            "tracking_error_px": tracking_px,
            "error_px": error_px,
            "is_success": reason == "success",
            "ground_truth": self._ground_truth(),
        }
        obs = self._observe()
        if self._progress:
            info["previous_goal_error_px"] = self._prev_goal_error
            self._prev_goal_error = self.task.goal_error(obs)
        reward = float(self.task.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """Vectorised reward over the last axis ``(..., 2N)`` (:meth:`vs_env.envs.task.Task.compute_reward`)."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)

    def _observe(self) -> dict:
        i = self._k if self._k < self._n_plan else self._n_plan
        obs = self.layout.fill(self._template[i], self._s, self._vis, self._vis is self.sensor.all_visible, self._lines)
        if self._progress and self._prev_goal_error is None:
            self._prev_goal_error = self.task.goal_error(obs)
        return obs

    def _ground_truth(self) -> dict:
        wMc = self.robot.wMc
        R = wMc[:3, :3]
        cMw = self._eye4.copy()
        cMw[:3, :3] = R.T
        cMw[:3, 3] = -(wMc[:3, 3] @ R)
        gt = {"wMc": wMc.copy(), "cMo": cMw if self._wMo_is_identity else cMw @ self.wMo, "K": self._K.copy(),
              "depths": self._depths.copy(), "cdMo": self._cdMo.copy(), "d_star": self._d_star}
        if self._robot_truth:
            gt.update(self.robot.truth())
        return gt

    # -- read-only views for tests and tools (float64, no copy) --------------------------------

    @property
    def current_features(self) -> np.ndarray:
        """(N, 2) float64 current features (what ``obs["features"]`` rounds to float32)."""
        return self._s

    @property
    def current_reference(self) -> np.ndarray:
        """(N, 2) float64 planned s*(t) at the current step."""
        return self._ref.points[min(self._k, self._n_plan)]

    @property
    def reference(self) -> Reference:
        """The episode's per-step reference tables."""
        return self._ref

    @property
    def path(self):
        """The episode's planned :class:`~vs_env.planning.ImagePath` (None when the plan failed: ``plan_ok``)."""
        return self._episode.path

    # -- rendering and lifecycle --------------------------------------------------------------

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from vs_env.envs.render import render_rgb

        if self.is_unified and self._omni_renderer is None:
            # The rendered sensor's renderer, or one of our own (its maps are built once per camera).
            from vs_env.sim.omni_rendering import OmniRenderer

            self._omni_renderer = getattr(self.sensor, "renderer", None) or OmniRenderer(self.camera)
        return render_rgb(self.camera, self._omni_renderer, self.sim, self.camera_sim, self.robot, self.wMo, self.target,
                          self._s, self._ref.points, self._k, self._episode.sd, self._vis,
                          conics=self._ref.lines if self.is_unified and self.M else None)

    def close(self):
        """Free the PyBullet clients; safe to call twice."""
        for sim in (self.sim, self.camera_sim):
            if sim is not None:
                sim.close()
        self.sim = self.camera_sim = None
        self._closed, self._k = True, None

    # -- pickling: rebuild from the settings and continue the episode ------------------------------

    def __getstate__(self):
        state = {"kwargs": self._init_kwargs, "rng": self.np_random.bit_generator.state if self._np_random is not None else None}
        if self._k is not None:
            state["episode"] = self._episode
            state["progress"] = {"k": self._k, "settle": self.task.settle, "termination": self._termination,
                                 "s": self._s.copy(), "vis": self._vis.copy(), "robot": self.robot.snapshot(),
                                 "lines": None if self._lines is None else self._lines.copy(),
                                 "prev_goal_error": self._prev_goal_error}
        return state

    def __setstate__(self, state):
        self.__init__(**state["kwargs"])
        if state["rng"] is not None:
            rng = np.random.Generator(np.random.PCG64())
            rng.bit_generator.state = state["rng"]
            self._np_random = rng
        if "episode" in state:
            self._start(state["episode"])
            pr = state["progress"]
            self.robot.restore(pr["robot"])
            self._k, self.task.settle, self._termination = pr["k"], pr["settle"], pr["termination"]
            self._s, self._vis, self._prev_goal_error = pr["s"], pr["vis"], pr["prev_goal_error"]
            self._depths = self.sensor.camera_points(self.robot.wMc)[:, 2]
            if self.M:
                self._lines = pr["lines"]
                self.sensor.start(pr["lines"])
