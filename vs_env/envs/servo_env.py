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

The rules of an episode are written once, over a leading batch axis, and shared with the
vector env (:mod:`vs_env.envs.vector_env`): :mod:`vs_env.envs.episodes` (reset: draw, measure,
plan, tabulate, reset info) and :mod:`vs_env.envs.core` (step: projection, noise, visibility,
reference look-up, task, reward, observation rows, ground truth), run here on one row in plain
floats. What only this shell has: rendering, pickling, the PyBullet scenes (rendered features,
the arm through :class:`~vs_env.sim.robots.Arm`; on ``arm_model="numpy"``, the ``-v2`` ids, the arm is the
vector env's numpy model at one row, :class:`~vs_env.sim.arm_batch.ModelArm`, its PyBullet body drawn only). The episode state is
:class:`~vs_env.envs.core.EpisodeState` (``env.state``); pickling saves it with the episode.

A reset draws a scenario, measures the initial and desired images
(with noise), plans the image-space reference from those two images and the ASSUMED
camera (K-hat, d-hat*) alone, and tabulates it. A step moves the camera by the twist,
measures, and asks the task. The observation keys are documented in
:mod:`vs_env.envs.observation`, terminations and rewards in :mod:`vs_env.envs.task`.

Action: ``Box(-1, 1, (6,))``; the camera twist ``[v; w]`` (camera frame) is
``clip(action, -1, 1) * action_scale`` with ``action_scale = [v_max]*3 + [w_max]*3``
(defaults 0.25 m/s, 1.5 rad/s). An action that is not six finite real numbers (text, complex,
booleans, another shape, NaN or inf) raises ``ValueError`` naming ``action``
(:func:`vs_env.envs.core.check_action`).

Episodes end: after a step returns ``terminated`` or ``truncated`` (the time limit is the env's own,
``max_episode_steps``/``time_limit``), ``step`` raises ``gymnasium.error.ResetNeeded`` (as
``OrderEnforcing`` does before the first reset) until ``reset``, so an ending reward is never
repeated. ``gymnasium.make(id, max_episode_steps=n)`` adds gymnasium's own ``TimeLimit`` on top,
which the env does not see: after its truncation it reports ``truncated`` at every further step.

The keyword settings are the fields of :class:`~vs_env.envs.config.EnvConfig` (documented there); the
registered ids set ``robot``, ``camera`` and, for ``-v1``, ``reward``, ``reward_scale`` and ``plan_failure``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from vs_env.envs.config import ARM_TARGET_POSITION, EnvConfig, make_camera, target_pose
from vs_env.envs.core import EpisodeState, ServoCore, check_action, episode_end
from vs_env.envs.episodes import EpisodeMaker, EpisodeTables, reset_info
from vs_env.envs.observation import MAX_DEPTH, ObservationLayout
from vs_env.envs.pixels import PixelObservation
from vs_env.envs.reference import Reference
from vs_env.envs.scenarios import ScenarioSampler
from vs_env.envs.task import CODES, NAMES, TERMINATIONS, Task
from vs_env.geometry.se3 import inverse_pose
from vs_env.perception.sensors import make_sensor
from vs_env.sim.kinematics import FLOAT_OPS
from vs_env.sim.robots import Arm, FreeCamera
from vs_env.sim.targets import CAMERA_RADIUS, build_table, build_target_body, make_target

__all__ = ["VisualServoEnv", "TERMINATIONS", "MAX_DEPTH", "CAMERA_RADIUS", "ARM_TARGET_POSITION"]



def _arm(cfg: EnvConfig, sim, wMo):
    """The single env's arm: PyBullet's (``arm_model="pybullet"``, or its motors for ``control="dynamic"``, then
    checked by the capsules of ``"numpy"``), or the numpy model at one row (:class:`~vs_env.sim.arm_batch.ModelArm`,
    the vector env's rules), its PyBullet body kept for the external view."""
    body = Arm(sim, cfg.robot, cfg.control, capsules=wMo if cfg.arm_model == "numpy" else None)
    if cfg.arm_model == "numpy" and cfg.control == "kinematic":
        from vs_env.sim.arm_batch import ModelArm

        return ModelArm(cfg.robot, wMo, body)
    return body


class VisualServoEnv(gym.Env):
    """Eye-in-hand visual servoing toward a desired image along a planned image-space reference."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, render_mode: str | None = None, **kwargs):
        if render_mode == "human":  # gymnasium.make swaps it for rgb_array and shows the frames itself
            raise ValueError("render_mode='human' is gymnasium's HumanRendering window over this env's rgb_array "
                             "frames: use gymnasium.make(id, render_mode='human') (needs pygame: pip install "
                             "'vs-env[human]'), or render_mode='rgb_array' and show env.render()'s frames yourself")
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
        # World: the free camera flies around a target at the origin; the arms see it on a table.
        free = cfg.robot == "free"
        self.wMo = target_pose(cfg)
        self.task = Task(cfg, self.N)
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
        if (cfg.features == "rendered" and cfg.renderer == "pybullet") or render_mode == "rgb_array":
            self.camera_sim = self._scene(free)
        self.robot = FreeCamera() if free else _arm(cfg, self.sim, self.wMo)
        self.sensor = make_sensor(cfg.features, self.camera, Xw, Lw, self.is_unified, self.camera_sim, self.target,
                                  renderer=cfg.renderer, wMo=self.wMo, table=not free)
        # observation="pixels": the camera images drawn into the observation (vs_env.envs.pixels).
        self.pixels = PixelObservation(cfg, self.camera, self.target, self.wMo, 1) if cfg.observation == "pixels" else None
        if self.pixels is not None:
            self.observation_space = self.pixels.space(self.layout.space)
        self.sampler = ScenarioSampler(self.camera, self.target, self.wMo, self.robot, cfg.scenario, cfg.min_depth,
                                       cfg.max_tries, self.is_unified, board_side=cfg.plan_failure == "fallback")
        # The one set of rules, run on one row (plain floats); the reset side plans with the scalar planner.
        self.core = ServoCore(cfg, self.camera, self.sensor, self.task, self.layout, self.wMo)
        self.maker = EpisodeMaker(cfg, self.camera, self.target, self.wMo, self.sensor, self.sampler, self.layout,
                                  batched=False, robot=None if free else self.robot)
        self._robot_truth = bool(self.robot.truth())  # the arm's joints; nothing for the free camera
        self._omni_renderer = None
        self.state: EpisodeState | None = None  # no episode yet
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
        (episode,) = self.maker.make([self.maker.request(options)], [self.np_random])
        self._start(episode)
        return self._with_images(self._observe(first=True)), self._reset_info()

    def _start(self, ep) -> None:
        """Tabulate the episode, put the robot at its initial pose and start the state."""
        self.maker.tabulate(ep)
        self.tables = EpisodeTables(1, self.N, self.layout.size, ep.reference.n_steps + 1, FLOAT_OPS)
        self.maker.store(self.tables, [0], [ep])
        self._episode, self._ref = ep, ep.reference
        self.max_episode_steps = self.tables.max_steps
        self.robot.start(ep.robot_state, self.wMo @ inverse_pose(ep.cMo))
        self.state = self.core.start_state((), ep.s0, self.robot.wMc, ep.l0, ep.noise_px, FLOAT_OPS)
        if self.sensor.rendered:
            self.state.vis = np.ones(self.N, bool)
        self.sensor.start(ep.l0)
        if self.pixels is not None:
            self.pixels.start([0], self.wMo @ inverse_pose(ep.cdMo)[None])

    def _reset_info(self) -> dict:
        info = reset_info(self._episode, self.config, self.target.on_plane)
        info["ground_truth"] = self._ground_truth()
        return info

    # -- step ------------------------------------------------------------------------------

    def step(self, action):
        if self.state is None:
            if self._closed:
                raise RuntimeError("the env is closed")
            raise ResetNeeded("call reset() before step()")
        ended = episode_end(self.state, self.tables)
        if ended:  # stepping on would repeat the ending reward (a success bonus farmed step after step)
            raise ResetNeeded(f"the episode has ended ({ended}); call reset() first")
        a = check_action(action, (6,)).tolist()
        robot_code = CODES[self.robot.apply_twist(self.core.twist(a, FLOAT_OPS), self.dt)]
        wMc = self.robot.wMc
        rendered = self.sensor.detect(wMc) if self.sensor.rendered else None
        prev = self.state.prev_goal_error
        self.state, obs, reward, code, truncated, tracking, error = self.core.step(
            self.state, self.tables, wMc, robot_code, self.robot.collides(), self.np_random, True, FLOAT_OPS, rendered)
        info = {"termination": NAMES[code], "tracking_error_px": tracking, "error_px": error,
                "is_success": code == CODES["success"], "ground_truth": self._ground_truth()}
        if self.core.progress:
            info["previous_goal_error_px"] = prev
        return self._with_images(obs), float(reward), code > 0, bool(truncated), info

    def _with_images(self, obs: dict) -> dict:
        """The observation with the camera images added (``observation="pixels"``), else as it is."""
        if self.pixels is None:
            return obs
        return self.pixels.add(obs, self.robot.wMc[None], single=True)

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """Vectorised reward over the last axis ``(..., 2N)`` (:meth:`vs_env.envs.task.Task.compute_reward`)."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)

    def _observe(self, first: bool = False) -> dict:
        obs = self.core.observe(self.state, self.tables, FLOAT_OPS)
        if first and self.core.progress:
            self.state.prev_goal_error = self.task.goal_error(obs)
        return obs

    def _ground_truth(self) -> dict:
        gt = self.core.ground_truth(self.robot.wMc, self.state, self.tables, FLOAT_OPS)
        if self._robot_truth:
            gt.update(self.robot.truth())
        return gt

    # -- read-only views for tests and tools (float64, no copy) --------------------------------

    @property
    def current_features(self) -> np.ndarray:
        """(N, 2) float64 current features (what ``obs["features"]`` rounds to float32)."""
        return self.state.s

    @property
    def current_lines(self) -> np.ndarray | None:
        """(M, 3) current lines (pinhole) or (M, 3, 3) conics (unified), float64; None without lines."""
        return self.state.lines

    _lines = current_lines  # the name older tools read

    @property
    def current_reference(self) -> np.ndarray:
        """(N, 2) float64 planned s*(t) at the current step."""
        return self._ref.points[min(self.state.k, self._ref.n_steps)]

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
        st = self.state
        if hasattr(self.robot, "sync_body"):  # the numpy arm: pose its PyBullet body for the external view
            self.robot.sync_body()
        return render_rgb(self.camera, self._omni_renderer, self.sim, self.camera_sim, self.robot, self.wMo, self.target,
                          st.s, self._ref.points, st.k, self._episode.sd, st.vis,
                          conics=self._ref.lines if self.is_unified and self.M else None)

    def close(self):
        """Free the PyBullet clients; safe to call twice."""
        for sim in (self.sim, self.camera_sim):
            if sim is not None:
                sim.close()
        self.sim = self.camera_sim = None
        self._closed, self.state = True, None

    # -- pickling: rebuild from the settings and continue the episode ------------------------------

    def __getstate__(self):
        state = {"kwargs": self._init_kwargs, "rng": self.np_random.bit_generator.state if self._np_random is not None else None}
        if self.state is not None:
            state["episode"], state["state"], state["robot"] = self._episode, self.state.copy(), self.robot.snapshot()
        return state

    def __setstate__(self, state):
        self.__init__(**state["kwargs"])
        if state["rng"] is not None:
            rng = np.random.Generator(np.random.PCG64())
            rng.bit_generator.state = state["rng"]
            self._np_random = rng
        if "episode" in state:
            self._start(state["episode"])
            self.robot.restore(state["robot"])
            self.state = state["state"].copy()
            self.sensor.start(self.state.lines)
