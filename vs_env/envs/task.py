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

from vs_env.sim.targets import camera_housing_hits_board

__all__ = ["Task", "TERMINATIONS", "distance_sum"]

TERMINATIONS = ("feature_lost", "joint_limit", "singularity", "collision", "too_close", "success")


def distance_sum(achieved, desired, n_points: int):
    """``sum_i |a_i - g_i|`` over the last axis ``(..., 2N)``.

    The per-feature distances are summed in feature order, with plain floats for one row and
    column by column for a batch: the same IEEE operations in the same order, so a batch row
    equals the single-row value bit for bit (SB3's check_env asserts it of the reward).
    """
    if np.ndim(achieved) == 1:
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


def max_sq_distances(uv: list, ref: list, des: list) -> tuple[float, float]:
    """``max_i |s_i - s*_i(t)|^2`` and ``max_i |s_i - s*_i(1)|^2`` of flat plain-float lists, in one pass
    (the fast path's per-step errors)."""
    dd_ref = dd_des = 0.0
    for j in range(0, len(uv), 2):
        u, v = uv[j], uv[j + 1]
        du, dv = u - ref[j], v - ref[j + 1]
        d2 = du * du + dv * dv
        if d2 > dd_ref:
            dd_ref = d2
        du, dv = u - des[j], v - des[j + 1]
        d2 = du * du + dv * dv
        if d2 > dd_des:
            dd_des = d2
    return dd_ref, dd_des


class Task:
    """Success, failures and reward of one env; holds the settle counter of the running episode."""

    def __init__(self, n_points: int, reward: str, reward_scale: float, success_bonus: float, failure_penalty: float,
                 success_tol_px: float, settle_steps: int, min_depth: float, allow_feature_loss: bool, wMo: np.ndarray):
        self.N, self.reward = int(n_points), reward
        self.reward_scale, self.success_bonus, self.failure_penalty = float(reward_scale), float(success_bonus), float(failure_penalty)
        self.success_tol_px, self.settle_steps = float(success_tol_px), int(settle_steps)
        self.min_depth, self.allow_feature_loss = float(min_depth), bool(allow_feature_loss)
        if reward == "progress" and not self.success_bonus + self.failure_penalty > self.reward_scale * self.success_tol_px:
            raise ValueError(
                "reward='progress' needs success_bonus + failure_penalty > reward_scale * success_tol_px, "
                "otherwise quitting can beat reaching the goal"
            )
        self.wMo = np.asarray(wMo, float)
        self._wMo_is_identity = bool(np.array_equal(self.wMo, np.eye(4)))
        self.settle = 0

    @property
    def goal_key(self) -> str:
        """What ``desired_goal`` holds: the planned reference or the desired image."""
        return "reference" if self.reward == "tracking" else "desired"

    def reset(self) -> None:
        self.settle = 0

    def goal_error(self, obs) -> float:
        """``e(s, s*(1))`` (px) on the float32 observation: the potential of ``"progress"``."""
        return distance_sum(obs["achieved_goal"], obs["desired"], self.N) / self.N

    def check(self, robot_reason, t_wc, robot, nearest: float, all_visible: bool, error_px: float):
        """The termination reason of this step, or None (advances the settle counter)."""
        reason = robot_reason if robot_reason is not None else self._failure(t_wc, robot, nearest, all_visible)
        if reason is None:
            if error_px <= self.success_tol_px:
                self.settle += 1
                if self.settle >= self.settle_steps:
                    reason = "success"
            else:
                self.settle = 0
        return reason

    def _failure(self, t_wc, robot, nearest, all_visible):
        # The camera housing against the board, in the object frame.
        c_o = t_wc if self._wMo_is_identity else (t_wc - self.wMo[:3, 3]) @ self.wMo[:3, :3]
        if camera_housing_hits_board(c_o) or robot.collides():
            return "collision"
        if nearest < self.min_depth:
            return "too_close"
        if not all_visible and not self.allow_feature_loss:
            return "feature_lost"
        return None

    def bonus(self, termination) -> float:
        if termination is None:
            return 0.0
        return self.success_bonus if termination == "success" else -self.failure_penalty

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
        if self.reward == "progress":
            if infos is None:
                raise ValueError("reward='progress' needs info['previous_goal_error_px'] (the step's info)")
            prev = np.array([i["previous_goal_error_px"] for i in infos], dtype=np.float64).reshape(np.shape(total))
            r = (prev - total / self.N) * self.reward_scale
            r = float(r) if np.ndim(r) == 0 else r
        else:
            r = total * (-self.reward_scale / self.N)
        if infos is None:
            return r
        if isinstance(info, dict):
            return r + self.bonus(info.get("termination"))
        bonus = np.array([self.bonus(i.get("termination")) for i in infos], dtype=np.float64)
        return r + bonus.reshape(np.shape(r))
