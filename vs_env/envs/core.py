"""The one set of per-step rules of an episode, over a leading batch axis (after Gymnasium's ``FuncEnv``).

The vector env (:mod:`vs_env.envs.vector_env`) runs these rules on B rows at once; the single env
(:mod:`vs_env.envs.servo_env`) runs the very same functions on one row. Each quantity of a step is
a *column*: a plain float for one env (:data:`~vs_env.sim.kinematics.FLOAT_OPS`, where numpy's
per-call cost would dominate) or a (B,) array for a batch (:data:`~vs_env.sim.kinematics.ARRAY_OPS`).
The rules below are written once over columns, with Python's operators and the backend's
``sqrt``/``where``/``minimum``/``maximum``; the point axis is a loop over N <= 9 points.

Per step, in order (:meth:`ServoCore.step`):

1. the robot moves the camera (:mod:`vs_env.sim.robots`: free camera or arm, batched protocol);
2. :func:`vs_env.perception.sensors.project_columns` projects the target through the TRUE camera
   (pinhole or unified), visibility = in front and inside the image;
3. Gaussian pixel noise from each row's own generator (:meth:`AnalyticSensor.add_noise`); a
   feature that is not visible keeps its last seen value; lines or conics;
4. the reference look-up ``s*(t_k)``, ``k`` clipped to the row's own plan end (padded tables);
5. the task (:class:`~vs_env.envs.task.Task`): failures, success, truncation, reward;
6. the observation rows (:meth:`~vs_env.envs.observation.ObservationLayout.fill`) and the ground truth.

The episode state is :class:`EpisodeState`, a dataclass of arrays whose leading shape is ``()``
for the single env and ``(B,)`` for the vector env; the per-episode tables are
:class:`~vs_env.envs.episodes.EpisodeTables`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from vs_env.envs.task import NAMES, Task, max_sq_distances
from vs_env.perception.sensors import project_columns
from vs_env.sim.kinematics import ARRAY_OPS, FLOAT_OPS, inverse_pose_columns, pose_columns, pose_from_columns
from vs_env.sim.targets import camera_housing_hits_board, camera_housing_hits_board_batch

__all__ = ["EpisodeState", "ServoCore", "ground_truth", "check_action", "episode_end"]


@dataclass(slots=True)
class EpisodeState:
    """The dynamic state of one episode (leading shape ``()``) or of B episodes (leading shape ``(B,)``)."""

    s: np.ndarray  # (..., N, 2) current features (last seen value of a feature that is not visible)
    vis: np.ndarray  # (..., N) bool
    depths: np.ndarray  # (..., N) true depths Z of the points
    lines: np.ndarray | None  # (..., M, 3) lines or (..., M, 3, 3) conics; None without lines
    k: np.ndarray  # (...,) int, steps since the reset
    settle: np.ndarray  # (...,) int, consecutive steps within success_tol_px
    code: np.ndarray  # (...,) int, termination code of the last step (0: none; task.CODES)
    prev_goal_error: np.ndarray  # (...,) float, the "progress" potential of the last observation (px)
    noise: np.ndarray  # (...,) float, the episode's noise_px

    def row(self, b: int) -> "EpisodeState":
        """Row b of a batched state, as a single env's state."""
        return EpisodeState(**{f.name: _row(getattr(self, f.name), b) for f in dataclasses.fields(self)})

    def set_row(self, b: int, one: "EpisodeState") -> None:
        for f in dataclasses.fields(self):
            a = getattr(self, f.name)
            if a is not None:
                a[b] = getattr(one, f.name)

    def copy(self) -> "EpisodeState":
        return EpisodeState(**{f.name: _copy(getattr(self, f.name)) for f in dataclasses.fields(self)})

    @classmethod
    def zeros(cls, lead: tuple, N: int, line_shape: tuple | None) -> "EpisodeState":
        return cls(np.zeros(lead + (N, 2)), np.ones(lead + (N,), bool), np.zeros(lead + (N,)),
                   None if line_shape is None else np.zeros(lead + line_shape), np.zeros(lead, np.int64),
                   np.zeros(lead, np.int64), np.zeros(lead, np.int64), np.zeros(lead), np.zeros(lead))


def check_action(action, shape: tuple, name: str = "action") -> np.ndarray:
    """``action`` as a float64 array of ``shape``, finite; anything else is a ValueError naming ``name``.

    Refused rather than coerced: text (numpy would parse ``"0.5"``), complex numbers (numpy would drop
    the imaginary part), booleans, objects and ragged nests, a wrong shape, NaN or inf. Values outside
    [-1, 1] are accepted and clipped by the step (:meth:`ServoCore.twist`), as the ``Box`` documents.
    """
    if isinstance(action, (str, bytes, dict)) or action is None:
        _refuse_action(name, shape, f"{type(action).__name__} {action!r:.60}")
    try:
        a = np.asarray(action)
    except (TypeError, ValueError, OverflowError) as exc:  # ragged nests
        _refuse_action(name, shape, f"{type(action).__name__}: {exc}")
    if a.dtype.kind not in "iuf":
        _refuse_action(name, shape, f"an array of dtype {a.dtype} ({type(action).__name__})")
    if a.shape != shape:
        _refuse_action(name, shape, f"shape {a.shape}")
    a = a.astype(np.float64, copy=False)
    # One env's six floats are cheaper to check one by one than through a numpy reduction (7 us against 1).
    if not (all(map(math.isfinite, a.tolist())) if a.ndim == 1 else np.isfinite(a).all()):
        if a.ndim > 1:  # the vector env's (num_envs, 6): say which sub-envs
            bad = np.flatnonzero(~np.isfinite(a).all(axis=1)).tolist()
            raise ValueError(f"{name} of sub-envs {bad} have NaN or inf values; they must be finite (they are clipped "
                             "to [-1, 1])")
        raise ValueError(f"{name} has NaN or inf values: {a.tolist()}; it must be finite (it is clipped to [-1, 1])")
    return a


def _refuse_action(name: str, shape: tuple, got: str):
    raise ValueError(f"{name} must be a finite real array of shape {shape} (the normalised twist [v; w], clipped to "
                     f"[-1, 1]), got {got}")


def episode_end(state: "EpisodeState", tables) -> str | None:
    """Why one row's episode has ended (``"terminated: success"``, ``"truncated: ..."``), or None while it runs.

    The state says it: a termination code, or the step count at the time limit (the rule of :meth:`ServoCore.step`).
    """
    if state.code:
        return f"terminated: {NAMES[int(state.code)]}"
    if state.k >= tables.max_steps:
        return f"truncated: the time limit of {int(tables.max_steps)} steps"
    return None


def _row(a, b):
    return None if a is None else (a[b].copy() if isinstance(a[b], np.ndarray) else a[b].item())


def _copy(a):
    return a.copy() if isinstance(a, np.ndarray) else a


def ground_truth(wMc: np.ndarray, wMo: np.ndarray, wMo_is_identity: bool, K: np.ndarray, depths, cdMo, d_star) -> dict:
    """``info["ground_truth"]``, for one pose (4, 4) or a batch (B, 4, 4): wMc, cMo = wMc^-1 wMo, K, depths, cdMo, d*."""
    ops = FLOAT_OPS if wMc.ndim == 2 else ARRAY_OPS
    cMw = pose_from_columns(inverse_pose_columns(pose_columns(wMc, ops)), ops)
    return {"wMc": wMc.copy(), "cMo": cMw if wMo_is_identity else cMw @ wMo,
            "K": K.copy() if ops is FLOAT_OPS else np.repeat(K[None], len(wMc), axis=0), "depths": depths.copy(),
            "cdMo": cdMo.copy(), "d_star": d_star if ops is FLOAT_OPS else d_star.copy()}


class ServoCore:
    """The per-step rules of one env configuration, for one row or a batch (see the module docstring).

    Built once per env from its parts: the sensor (true camera, target in the world frame),
    the task, the observation layout and ``wMo``.
    """

    def __init__(self, cfg, camera, sensor, task: Task, layout, wMo: np.ndarray):
        self.config, self.camera, self.sensor, self.task, self.layout = cfg, camera, sensor, task, layout
        self.N, self.M = sensor.N, sensor.M
        self.unified = bool(cfg.is_unified)
        self.wMo = np.asarray(wMo, float)
        self.wMo_is_identity = bool(np.array_equal(self.wMo, np.eye(4)))
        self.dt, self.action_scale = cfg.dt, cfg.action_scale
        self.scale_list = self.action_scale.tolist()
        self.progress = cfg.reward == "progress"
        self._K = camera.K.copy()
        self._K.setflags(write=False)
        self._all_visible = np.ones(self.N, bool)  # shared by every step that sees every feature (read-only)
        self._all_visible.setflags(write=False)

    # -- the rules ---------------------------------------------------------------------------

    def twist(self, a_cols, ops) -> list:
        """``clip(a, -1, 1) * action_scale``, per component (six columns)."""
        return [ops.clip(x, -1.0, 1.0) * s for x, s in zip(a_cols, self.scale_list)]

    def measure(self, state: EpisodeState, wMc, pose, rngs, live, ops, rendered=None):
        """Project, add noise, keep the last seen values: ``(su, sv, vis, all_ok, nearest, Z, lines)`` (columns).

        ``rendered`` (rendered features): ``(uv, vis)`` detected in the camera image(s),
        used instead of the projection (depths and nearest stay those of the true geometry).
        """
        u, v, Z, vis, nearest = project_columns(pose, self.sensor.Xw_list, self.sensor.intrinsics, self.sensor.xi, ops)
        N = self.N
        if rendered is not None:  # (N, 2) and (N,) for one env; (B, N, 2) and (B, N) for a batch
            uv, vis_arr = rendered
            if ops is FLOAT_OPS:
                u, v, vis = uv[:, 0].tolist(), uv[:, 1].tolist(), vis_arr.tolist()
            else:
                u, v, vis = list(uv[..., 0].T), list(uv[..., 1].T), list(vis_arr.T)
        noisy = state.noise > 0 if ops is FLOAT_OPS else np.flatnonzero(live & (state.noise > 0))
        if ops is FLOAT_OPS and noisy:
            uv = self.sensor.add_noise(np.array([u, v]).T, rngs, state.noise)
            u, v = uv[:, 0].tolist(), uv[:, 1].tolist()
        elif ops is ARRAY_OPS and len(noisy):
            uv = np.stack([np.stack(u, axis=1), np.stack(v, axis=1)], axis=2)
            for i in noisy:  # each row's own generator, in the single env's order
                uv[i] = self.sensor.add_noise(uv[i], rngs[i], state.noise[i])
            u, v = list(uv[..., 0].T), list(uv[..., 1].T)
        all_in = vis[0]
        for j in range(1, N):
            all_in = all_in & vis[j]
        # A feature that is not visible keeps its last seen value (nothing to keep when every one is seen).
        if all_in is True:
            su, sv = u, v
        else:
            su, sv = _point_columns(state.s, ops)
            su = [ops.where(vis[j], u[j], su[j]) for j in range(N)]
            sv = [ops.where(vis[j], v[j], sv[j]) for j in range(N)]
        lines = None
        if self.M:  # the rendered sensor answers from its last detection
            lines = self.sensor.lines(wMc)
            all_in = all_in & (self.sensor.lines_found(wMc) if rendered is not None else self.sensor.end_columns(pose, ops))
        return su, sv, vis, all_in, nearest, Z, lines

    def step(self, state: EpisodeState, tables, wMc, robot_code, robot_hits, rngs, live, ops, rendered=None):
        """One step of every live row: the new state, the observation, reward, termination code, truncation, errors.

        ``robot_code`` (0 or a ``task.CODES`` value) and ``robot_hits`` (the robot's own collisions) come
        from the robot's move; ``live`` masks the rows that step (a batch's ended rows hold still).
        """
        pose = pose_columns(wMc, ops)
        su, sv, vis, all_ok, nearest, Z, lines = self.measure(state, wMc, pose, rngs, live, ops, rendered)
        k = state.k + live if ops is ARRAY_OPS else state.k + 1
        i = ops.minimum(k, tables.n_plan)
        dd_ref, dd_des = max_sq_distances(su, sv, (tables.reference_columns(i, ops), tables.desired), ops)
        tracking, error = ops.sqrt(dd_ref), ops.sqrt(dd_des)
        hits = self.housing_hits(pose, ops) | robot_hits
        code, settle = self.task.judge(robot_code, hits, nearest, all_ok, error, state.settle, ops)
        truncated = (code == 0) & (k >= tables.max_steps)
        new = EpisodeState(_stack_points(su, sv, ops), self._all_visible if all_ok is True else _stack_list(vis, ops),
                           _stack_list(Z, ops), lines,
                           k, settle, code, state.prev_goal_error, state.noise)
        if ops is ARRAY_OPS and not live.all():
            new = _keep_rows(new, state, live)
            code, truncated = np.where(live, code, 0), truncated & live
            tracking, error = np.where(live, tracking, 0.0), np.where(live, error, 0.0)
        obs = self.observe(new, tables, ops)
        reward, goal_error = self.task.step_reward(obs, new.prev_goal_error, code)
        if self.progress:
            new.prev_goal_error = goal_error if ops is FLOAT_OPS else np.where(live, goal_error, state.prev_goal_error)
        if ops is ARRAY_OPS:
            reward = np.where(live, reward, 0.0)
        return new, obs, reward, code, truncated, tracking, error

    def housing_hits(self, pose, ops):
        """The camera housing against the board, in the object frame (``pose``: the columns of wMc)."""
        t = (pose[3], pose[7], pose[11])
        if ops is ARRAY_OPS:
            t = np.stack(t, axis=-1)
        if not self.wMo_is_identity:
            t = (np.asarray(t) - self.wMo[:3, 3]) @ self.wMo[:3, :3]
        return camera_housing_hits_board(t) if ops is FLOAT_OPS else camera_housing_hits_board_batch(t)

    def observe(self, state: EpisodeState, tables, ops) -> dict:
        """The observation dict: the template row of the plan instant, with the current features written in."""
        i = ops.minimum(state.k, tables.n_plan)
        return self.layout.fill(tables.template_rows(i, ops), state.s, state.vis, state.lines, state.vis is self._all_visible)

    def ground_truth(self, wMc, state: EpisodeState, tables, ops) -> dict:
        b = 0 if ops is FLOAT_OPS else slice(None)
        d_star = tables.d_star[b]
        return ground_truth(wMc, self.wMo, self.wMo_is_identity, self._K, state.depths, tables.cdMo[b],
                            float(d_star) if ops is FLOAT_OPS else d_star)

    def start_state(self, lead: tuple, s0, wMc0, lines0, noise, ops) -> EpisodeState:
        """The state at a reset: the measured initial image (the one the plan was computed from)."""
        pose = pose_columns(wMc0, ops)
        _, _, Z, vis, _ = project_columns(pose, self.sensor.Xw_list, self.sensor.intrinsics, self.sensor.xi, ops)
        zero_i = 0 if ops is FLOAT_OPS else np.zeros(lead, np.int64)
        return EpisodeState(np.array(s0, float), _stack_list(vis, ops), _stack_list(Z, ops),
                            None if lines0 is None else np.array(lines0, float), zero_i, zero_i, zero_i,
                            0.0 if ops is FLOAT_OPS else np.zeros(lead), noise)


def _point_columns(s, ops):
    """u and v columns of (N, 2) features (floats) or (B, N, 2) ((B,) columns)."""
    if ops is FLOAT_OPS:
        flat = s.reshape(-1).tolist()
        return flat[0::2], flat[1::2]
    return list(s[..., 0].T), list(s[..., 1].T)


def _stack_points(u, v, ops):
    if ops is FLOAT_OPS:
        flat = u + v
        flat[0::2], flat[1::2] = u, v
        return np.array(flat).reshape(-1, 2)
    return np.stack([np.stack(u, axis=1), np.stack(v, axis=1)], axis=2)


def _stack_list(cols, ops):
    return np.array(cols) if ops is FLOAT_OPS else np.stack(cols, axis=1)


def _keep_rows(new: EpisodeState, old: EpisodeState, live) -> EpisodeState:
    """Rows that did not step keep their state."""
    out = {}
    for f in dataclasses.fields(new):
        a, b = getattr(new, f.name), getattr(old, f.name)
        if a is None:
            out[f.name] = None
            continue
        m = live.reshape(live.shape + (1,) * (np.ndim(a) - 1))
        out[f.name] = np.where(m, a, b)
    return EpisodeState(**out)
