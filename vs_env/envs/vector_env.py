"""``VisualServoVectorEnv``: B visual-servoing envs stepped as one numpy batch.

The vector entry point of ``vs_env/FreeCamera-v0``, ``-v1``, ``-v2`` (and of every ``-v2`` id)::

    envs = gymnasium.make_vec("vs_env/FreeCamera-v2", num_envs=1024, vectorization_mode="vector_entry_point")

This class is a shell: the rules of an episode live in :mod:`vs_env.envs.core` (per step: projection,
noise, visibility, reference look-up, task, reward, observation rows, ground truth) and
:mod:`vs_env.envs.episodes` (per reset: draw, measure, plan, tabulate, reset info), and the single
env (:class:`~vs_env.envs.servo_env.VisualServoEnv`) runs the same functions on one row. What
only the batch has is here: per-sub-env generators and options, masks, and Gymnasium's autoreset.

Batched: the free-flying camera (:class:`~vs_env.sim.robots.FreeCamera` with ``num_envs``, the
:class:`~vs_env.sim.robots.RobotBatch` protocol); the pinhole and the unified camera; points,
lines (pinhole) and conics (unified); ``target="nonplanar9"`` (its 3-point virtual plane is planned
row by row at reset); ``reference_limits=True`` (plans of different durations: padded tables with
a per-row end and time limit); noise (each sub-env's own generator); the arms on their numpy model
(``arm_model="numpy"``, the ``-v2`` ids: :class:`~vs_env.sim.arm_batch.ArmBatch`, the single env's arm at one
row); rendered features and pixel observations on the planar renderer (``renderer="planar"``, the ``-v3`` ids:
one :class:`~vs_env.sim.planar_renderer.PlanarSceneRenderer` call per step for the batch, then the detector per
frame). Refused with a clear error: TinyRenderer's rendered features, ``control="dynamic"`` and ``arm_model="pybullet"``.

Equality with the single env: after ``reset(seed=s)``, sub-env i is the single env's
``reset(seed=s + i)`` stepped with the same actions, also across its later episodes (autoreset
continues the sub-env's generator as the single env's ``reset()`` does). The scenario, both measured
images and every noise draw are the same numbers; the plan comes from the batched planner where it
takes the setting (equal to ``plan_image_path`` to ~2e-9 px), so features, reference and errors agree
to rounding (tests/test_env_lockstep.py: 1e-9 relative), and terminations and truncations are equal.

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
only some sub-envs. An autoreset takes no options. ``seed`` is an integer in [0, 2**32) (sub-env i
gets ``seed + i``) or num_envs of them (``None`` for a sub-env that goes on with its generator); a
float is refused, not rounded. Actions are checked as the single env's
(:func:`vs_env.envs.core.check_action`, shape ``(num_envs, 6)``): a ValueError naming ``actions``.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from vs_env._checks import as_seed
from vs_env.envs.config import EnvConfig, make_camera, target_pose
from vs_env.envs.core import EpisodeState, ServoCore, check_action
from vs_env.envs.episodes import EpisodeMaker, EpisodeTables, batch_infos, reset_info
from vs_env.envs.observation import ObservationLayout
from vs_env.envs.scenarios import ScenarioSampler
from vs_env.envs.task import CODES, NAMES, Task
from vs_env.geometry.se3 import inverse_pose
from vs_env.envs.pixels import PixelObservation
from vs_env.perception.sensors import make_sensor
from vs_env.sim.kinematics import ARRAY_OPS
from vs_env.sim.robots import FreeCamera
from vs_env.sim.targets import make_target

__all__ = ["VisualServoVectorEnv"]

AUTORESET_MODES = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP,
                   "disabled": AutoresetMode.DISABLED}
_NAMES = np.array(NAMES, dtype=object)


def robot_batch(cfg: EnvConfig, B: int):
    """The B camera carriers (the :class:`~vs_env.sim.robots.RobotBatch` protocol) and the one robot the
    scenario sampler checks each row's reach with: the free camera, or the arm on the numpy model
    (:class:`~vs_env.sim.arm_batch.ArmBatch`, which also checks the reach)."""
    if cfg.robot == "free":
        return FreeCamera(num_envs=B), FreeCamera()
    from vs_env.sim.arm_batch import ArmBatch
    from vs_env.sim.arm_dls import REASON_NAMES

    arms = ArmBatch(cfg.robot, B, target_pose(cfg), codes=[CODES[n] for n in REASON_NAMES])
    return arms, arms


class VisualServoVectorEnv(VectorEnv):
    """B visual-servoing envs in one numpy batch (see the module docstring)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    @staticmethod
    def unsupported(cfg: EnvConfig) -> str | None:
        """Why the vector env cannot batch these settings, or None."""
        if cfg.robot != "free" and cfg.control != "kinematic":
            return (f"control={cfg.control!r} runs PyBullet's motors, one arm per scene: the single env only "
                    "(vs_env.envs.servo_env.VisualServoEnv; gymnasium.make_vec with vectorization_mode='sync' or 'async')")
        if cfg.robot != "free" and cfg.arm_model != "numpy":
            return (f"the vector env batches the arm on its numpy model (arm_model='numpy', the -v2 ids), got "
                    f"arm_model={cfg.arm_model!r} (PyBullet's contacts, -v0/-v1); use the -v2 id, or the single env "
                    "(gymnasium.make_vec with vectorization_mode='sync' or 'async')")
        if cfg.features == "rendered" and cfg.renderer != "planar":
            return ("the vector env renders the batch with the planar renderer: features='rendered' needs "
                    f"renderer='planar' (the -v3 ids), got renderer={cfg.renderer!r} (TinyRenderer, one scene per "
                    "sub-env); use vectorization_mode='sync' or 'async'")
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
        self.dt, self.action_scale = cfg.dt, cfg.action_scale
        self.wMo = target_pose(cfg)
        self.task = Task(cfg, self.N)
        self.layout = ObservationLayout(self.camera.width, self.camera.height, self.N, self.M, cfg.dt, cfg.is_unified,
                                        self.task.goal_key)
        self.single_observation_space = self.layout.space
        self.single_action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, B)
        self.action_space = batch_space(self.single_action_space, B)
        Xw = self.target.points @ self.wMo[:3, :3].T + self.wMo[:3, 3]
        Lw = self.target.line_ends @ self.wMo[:3, :3].T + self.wMo[:3, 3]
        self.sensor = make_sensor(cfg.features, self.camera, Xw, Lw, cfg.is_unified, target=self.target,
                                  renderer=cfg.renderer, wMo=self.wMo, table=cfg.robot != "free")
        line_shape = None if not self.M else ((self.M, 3, 3) if cfg.is_unified else (self.M, 3))
        if self.sensor.rendered:
            self.sensor.start_batch(B, line_shape)
        # observation="pixels": the batch's camera images, drawn in one call per step (vs_env.envs.pixels).
        self.pixels = PixelObservation(cfg, self.camera, self.target, self.wMo, B) if cfg.observation == "pixels" else None
        if self.pixels is not None:
            self.single_observation_space = self.pixels.space(self.layout.space)
            self.observation_space = batch_space(self.single_observation_space, B)
        self.robot, reach = robot_batch(cfg, B)
        self.sampler = ScenarioSampler(self.camera, self.target, self.wMo, reach, cfg.scenario, cfg.min_depth,
                                       cfg.max_tries, cfg.is_unified, board_side=cfg.plan_failure == "fallback")
        # The one set of rules (vs_env.envs.core), run on (B,) columns; the reset side plans in batches.
        self.core = ServoCore(cfg, self.camera, self.sensor, self.task, self.layout, self.wMo)
        self.maker = EpisodeMaker(cfg, self.camera, self.target, self.wMo, self.sensor, self.sampler, self.layout,
                                  batched=True, robot=None if cfg.robot == "free" else reach)
        self.tables = EpisodeTables(B, self.N, self.layout.size, cfg.plan_steps + 1, ARRAY_OPS)
        self.state = EpisodeState.zeros((B,), self.N, line_shape)
        self._rngs = [None] * B
        self._autoreset = np.zeros(B, bool)
        self._started = False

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
            seeds = self._seeds(seed)
            for i in np.flatnonzero(mask):
                if seeds[i] is not None:
                    self._rngs[i], _ = seeding.np_random(seeds[i])
        for i in np.flatnonzero(mask):
            if self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random()
        if not self._started and not mask.all():
            raise ValueError("the first reset must reset every sub-env (reset_mask all True)")
        self._reset_rows(mask, per_env)
        self._started = True
        self._autoreset[mask] = False
        return self._with_images(self._observe()), self._reset_infos(mask)

    def _seeds(self, seed) -> list:
        """One seed per sub-env: ``seed + i`` from one integer, or num_envs integers (each in [0, 2**32); None in
        the list: that sub-env goes on with its own generator)."""
        B = self.num_envs
        if isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != B:
                raise ValueError(f"seed must be an integer or num_envs = {B} integers, got {len(seed)} values")
            return [None if x is None else as_seed(x, f"seed[{i}]") for i, x in enumerate(seed)]
        first = as_seed(seed)
        return [as_seed(first + i, f"seed + {i} (sub-env {i})") for i in range(B)]

    def _reset_rows(self, mask, options) -> None:
        """New episodes for the rows of ``mask`` (:meth:`EpisodeMaker.make`), then their state."""
        rows = np.flatnonzero(mask)
        eps = self.maker.make([self.maker.request(options[i]) for i in rows], [self._rngs[i] for i in rows])
        self.maker.store(self.tables, rows, eps)
        for i, ep in zip(rows, eps):
            self.robot.start(ep.robot_state, self.wMo @ inverse_pose(ep.cMo), row=i)
        start = self.core.start_state((len(rows),), np.stack([ep.s0 for ep in eps]), self.robot.wMc[rows],
                                      None if not self.M else np.stack([ep.l0 for ep in eps]),
                                      np.array([ep.noise_px for ep in eps]), ARRAY_OPS)
        for j, i in enumerate(rows):
            self.state.set_row(i, start.row(j))
        if self.sensor.rendered:  # the initial image, in which every feature was detected (EpisodeMaker.draft)
            self.state.vis[rows] = True
            self.sensor.start(None if not self.M else np.stack([ep.l0 for ep in eps]), rows)
        if self.pixels is not None:
            self.pixels.start(rows, np.stack([self.wMo @ inverse_pose(ep.cdMo) for ep in eps]))
        if self.core.progress:
            # The potential of the first observation, on its float32 values as the single env computes it.
            e = self.task.goal_error(self._observe())
            self.state.prev_goal_error = np.where(mask, e, self.state.prev_goal_error)

    def _reset_infos(self, mask) -> dict:
        info = batch_infos([reset_info(ep, self.config, self.target.on_plane) if m else None
                            for ep, m in zip(self.tables.episodes, mask)], mask)
        info["ground_truth"], info["_ground_truth"] = self._ground_truth(), mask.copy()
        return info

    # -- step --------------------------------------------------------------------------------

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        B = self.num_envs
        a = check_action(actions, (B, 6), "actions")  # rows: the sub-envs
        restart = self._autoreset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(B, bool)
        # With autoreset disabled, an ended sub-env stays where it ended until reset (options["reset_mask"]).
        live = ~restart & ~(self._autoreset if self.autoreset_mode == AutoresetMode.DISABLED else restart)
        robot_code = self.robot.move(self.core.twist(list(np.ascontiguousarray(a.T)), ARRAY_OPS), self.dt, live)
        rendered = self.sensor.detect(self.robot.wMc, rows=live) if self.sensor.rendered else None
        self.state, obs, reward, code, truncated, tracking, error = self.core.step(
            self.state, self.tables, self.robot.wMc, robot_code, self.robot.collides(), self._rngs, live, ARRAY_OPS,
            rendered)
        terminated = code > 0
        info = {
            "termination": _NAMES[code], "_termination": live.copy(),
            "tracking_error_px": tracking, "_tracking_error_px": live.copy(),
            "error_px": error, "_error_px": live.copy(),
            "is_success": code == NAMES.index("success"), "_is_success": live.copy(),
        }
        if self.with_ground_truth:
            info["ground_truth"], info["_ground_truth"] = self._ground_truth(), live.copy()
        if restart.any():
            self._reset_rows(restart, [{}] * B)
            info.update(self._reset_infos(restart))
            obs = self._observe()
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            info["final_obs"], info["_final_obs"] = self._with_images(obs), done.copy()
            info["final_info"], info["_final_info"] = {k: v for k, v in info.items()}, done.copy()
            self._reset_rows(done, [{}] * B)
            info.update(self._reset_infos(done))
            obs = self._observe()
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = done
        elif self.autoreset_mode == AutoresetMode.DISABLED:
            self._autoreset = self._autoreset | done
        return self._with_images(obs), reward, terminated, truncated, info

    def _observe(self) -> dict:
        return self.core.observe(self.state, self.tables, ARRAY_OPS)

    def _with_images(self, obs: dict) -> dict:
        """The observation with the batch's camera images added (``observation="pixels"``), else as it is."""
        return obs if self.pixels is None else self.pixels.add(obs, self.robot.wMc)

    def _ground_truth(self) -> dict:
        gt = self.core.ground_truth(self.robot.wMc, self.state, self.tables, ARRAY_OPS)
        gt.update(self.robot.truth())  # the arm's joints (B, n); nothing for the free camera
        return gt

    @property
    def _s(self) -> np.ndarray:
        """(B, N, 2) float64 current features (tests compare them with the single env's)."""
        return self.state.s

    def close_extras(self, **kwargs):
        self._started = False
