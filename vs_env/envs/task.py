"""The servoing task: success, failures and the reward.

Termination (``info["termination"]``): ``success`` (every feature within
``success_tol_px`` of the desired one for ``settle_time`` s), or a failure:
``feature_lost`` (a feature outside the image or behind the camera),
``joint_limit``, ``singularity`` (both from the robot), ``collision`` (the camera
housing inside the board, or an arm link touching the table or the target),
``too_close`` (a feature nearer than ``min_depth``). Truncation at the episode's step limit.

Rewards (``reward=``), with ``e(s, g) = mean_i |s_i - g_i|`` in px and ``k = reward_scale``:

* ``"tracking"`` (the ``-v0`` default): ``r = -k e(s, s*(t))``, the distance to the planned reference;
* ``"goal"``: ``r = -k e(s, s*(1))``, the distance to the desired image;
* ``"progress"`` (the ``-v1`` default): potential-based shaping (Ng, Harada & Russell 1999)
  with ``phi = -k e(s, s*(1))``: ``r = phi(s') - phi(s) = k (e_prev - e)``.

Each adds ``success_bonus`` at success and subtracts ``failure_penalty`` at a failure.
The per-step cost of ``"tracking"`` and ``"goal"`` makes quitting pay: at 100 px of
error continuing costs ``k 100`` a step (1 at the default k = 0.01) while a failure costs
``failure_penalty`` (10) once, so a learner that can end the episode learns to. Under
``"progress"`` the shaping terms telescope: an episode returns
``k (e_0 - e_end) + bonus``, so quitting at any step returns at most
``k e_0 - failure_penalty`` while reaching success returns at least
``k (e_0 - success_tol_px) + success_bonus``: quitting never beats success when
``success_bonus + failure_penalty > k success_tol_px`` (checked at construction).
"""

from __future__ import annotations

import math

import numpy as np

from vs_env.sim.kinematics import ARRAY_OPS, FLOAT_OPS

__all__ = ["Task", "TERMINATIONS", "CODES", "NAMES", "distance_sum", "max_sq_distances"]

TERMINATIONS = ("feature_lost", "joint_limit", "singularity", "collision", "too_close", "success")
#: Termination codes of the batched rules: 0 for none, then TERMINATIONS in order; NAMES maps them back.
CODES = {None: 0, **{name: i + 1 for i, name in enumerate(TERMINATIONS)}}
NAMES = (None,) + TERMINATIONS
_LOST, _COLLISION, _TOO_CLOSE, _SUCCESS = CODES["feature_lost"], CODES["collision"], CODES["too_close"], CODES["success"]


def distance_sum(achieved, desired, n_points: int):
    """``sum_i |a_i - g_i|`` over the last axis ``(..., 2N)``.

    The per-feature distances are summed in feature order, with plain floats for one row and
    column by column for a batch: the same IEEE operations in the same order, so a batch row
    equals the single-row value bit for bit (SB3's check_env asserts it of the reward).
    """
    if getattr(achieved, "ndim", None) == 1 or np.ndim(achieved) == 1:
        a, g = np.asarray(achieved).tolist(), np.asarray(desired).tolist()
        if len(a) != 2 * n_points or len(g) != 2 * n_points:
            raise ValueError(f"achieved_goal and desired_goal must hold 2N = {2 * n_points} values")
        total = 0.0
        for i in range(0, 2 * n_points, 2):
            du, dv = a[i] - g[i], a[i + 1] - g[i + 1]
            total += math.sqrt(du * du + dv * dv)
        return total
    d = np.subtract(achieved, desired, dtype=np.float64)
    if d.shape[-1] != 2 * n_points:
        raise ValueError(f"achieved_goal and desired_goal must hold 2N = {2 * n_points} values on their last axis")
    d = d.reshape(d.shape[:-1] + (n_points, 2))
    d *= d
    dist = np.sqrt(d[..., 0] + d[..., 1])
    total = dist[..., 0].copy()
    for i in range(1, n_points):
        total += dist[..., i]
    return total


def max_sq_distances(su, sv, targets, ops) -> list:
    """``max_i |s_i - g_i|^2`` over the points for each target ``(gu, gv)``, from u and v columns
    (floats or (B,) arrays, :mod:`vs_env.envs.core`): the tracking and the goal errors in one pass."""
    maximum, out = ops.maximum, []
    for gu, gv in targets:
        m = 0.0
        for a, b, g, h in zip(su, sv, gu, gv):
            du, dv = a - g, b - h
            m = maximum(m, du * du + dv * dv)
        out.append(m)
    return out


class Task:
    """Success, failures and reward of an env configuration (``cfg``: :class:`~vs_env.envs.config.EnvConfig`),
    for one row or a batch; the counters live in the episode state (:class:`~vs_env.envs.core.EpisodeState`)."""

    def __init__(self, cfg, n_points: int):
        self.N, self.reward = int(n_points), cfg.reward
        self.reward_scale, self.success_bonus = float(cfg.reward_scale), float(cfg.success_bonus)
        self.failure_penalty = float(cfg.failure_penalty)
        self.success_tol_px, self.settle_steps = float(cfg.success_tol_px), int(cfg.settle_steps)
        self.min_depth, self.allow_feature_loss = float(cfg.min_depth), bool(cfg.allow_feature_loss)
        reward = self.reward
        if reward == "progress" and not self.success_bonus + self.failure_penalty > self.reward_scale * self.success_tol_px:
            raise ValueError(
                "reward='progress' needs success_bonus + failure_penalty > reward_scale * success_tol_px, "
                "otherwise quitting can beat reaching the goal"
            )

    @property
    def goal_key(self) -> str:
        """What ``desired_goal`` holds: the planned reference or the desired image."""
        return "reference" if self.reward == "tracking" else "desired"

    def goal_error(self, obs) -> float:
        """``e(s, s*(1))`` (px) on the float32 observation: the potential of ``"progress"``."""
        return distance_sum(obs["achieved_goal"], obs["desired"], self.N) / self.N

    def judge(self, robot_code, hits, nearest, all_visible, error_px, settle, ops):
        """``(code, settle)`` of a step, over columns (one row: floats; a batch: (B,) arrays).

        In order: the robot's own reason (``joint_limit``, ``singularity``), ``collision`` (``hits``:
        the camera housing in the board, or the arm's links), ``too_close`` (``nearest`` below
        ``min_depth``), ``feature_lost``; with none of them, ``success`` once the error stayed within
        ``success_tol_px`` for ``settle_steps`` steps (the counter restarts when it leaves).
        """
        lost = ops.not_(all_visible) & (not self.allow_feature_loss)
        fail = ops.where(robot_code > 0, robot_code,
                         ops.where(hits, _COLLISION, ops.where(nearest < self.min_depth, _TOO_CLOSE, ops.where(lost, _LOST, 0))))
        ok = fail == 0
        near = ok & (error_px <= self.success_tol_px)
        settle = ops.where(near, settle + 1, ops.where(ok, 0, settle))
        return ops.where(near & (settle >= self.settle_steps), _SUCCESS, fail), settle

    def bonus_of(self, code, ops=FLOAT_OPS):
        """``success_bonus`` at success, ``-failure_penalty`` at a failure, else 0 (termination codes)."""
        return ops.where(code == _SUCCESS, self.success_bonus, ops.where(code > 0, -self.failure_penalty, 0.0))

    def bonus(self, termination) -> float:
        return self.bonus_of(CODES[termination])

    def _shaped(self, total, prev):
        """The reward without bonus, from ``sum_i |s_i - g_i|`` (and the previous potential for "progress")."""
        if self.reward == "progress":
            return (prev - total / self.N) * self.reward_scale
        return total * (-self.reward_scale / self.N)

    def step_reward(self, obs, prev_goal_error, code):
        """``(reward, goal error)`` of a step on its float32 observation (one row or a batch)."""
        total = distance_sum(obs["achieved_goal"], obs["desired_goal"], self.N)
        ops = FLOAT_OPS if isinstance(total, float) else ARRAY_OPS
        return self._shaped(total, prev_goal_error) + self.bonus_of(code, ops), total / self.N

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        """Vectorised reward over the last axis ``(..., 2N)`` (see the module docstring).

        The goal-conditioned convention (SB3's HER): ``achieved_goal`` is the current features
        and ``desired_goal`` the observation's goal. With ``info`` (a dict, or a sequence of dicts
        with one per row) the success bonus or failure penalty of ``info["termination"]`` is
        added; ``"progress"`` also reads ``info["previous_goal_error_px"]`` (so it does not
        suit HER's goal relabelling: use ``"goal"`` there). ``step`` computes its reward with
        this very function on the float32 observation, so the two agree exactly.
        """
        total = distance_sum(achieved_goal, desired_goal, self.N)
        infos = None if info is None else ([info] if isinstance(info, dict) else list(info))
        prev = None
        if self.reward == "progress":
            if infos is None:
                raise ValueError("reward='progress' needs info['previous_goal_error_px'] (the step's info)")
            prev = np.array([i["previous_goal_error_px"] for i in infos], dtype=np.float64).reshape(np.shape(total))
            prev = float(prev) if np.ndim(prev) == 0 else prev
        r = self._shaped(total, prev)
        if infos is None:
            return r
        if isinstance(info, dict):
            return r + self.bonus(info.get("termination"))
        codes = np.array([CODES[i.get("termination")] for i in infos]).reshape(np.shape(r))
        return r + self.bonus_of(codes, ARRAY_OPS)
