"""Learner-side reward shaping: a potential term added to each decision's reward by the training envs.

``--shaping log`` adds ``k (phi(s') - phi(s))`` to the env's reward of every decision, with the
potential ``phi = -ln(e + LOG_EPS_PX)`` and ``e`` the mean goal error in px (the -v1 reward's own
goal error, :func:`vs_env.envs.task.distance_sum`). A potential difference changes no optimal
policy (Ng, Harada & Russell 1999), and over an episode it telescopes to
``k ln((e_0 + eps) / (e_end + eps))``, so quitting still never beats reaching the goal. The
term lives in the training envs (:mod:`controllers.learning.training_env`,
:mod:`controllers.learning.vector_training_env`), not in the env's reward: the env ids are
unchanged.
"""

from __future__ import annotations

import numpy as np

from vs_env.envs.task import distance_sum

__all__ = ["SHAPINGS", "LOG_EPS_PX", "check_shaping", "check_shaping_scale", "log_potential"]

#: Learner-side shaping added to the env's reward: none, or the log potential below.
SHAPINGS = ("none", "log")
#: Offset of the log potential (px): bounds it at the goal, far below the 1 px tolerance.
LOG_EPS_PX = 0.1


def check_shaping(name) -> str:
    if name not in SHAPINGS:
        raise ValueError(f"unknown shaping {name!r}; valid choices: {', '.join(SHAPINGS)}")
    return name


def check_shaping_scale(k) -> float:
    k = float(k)
    if not (np.isfinite(k) and k > 0):
        raise ValueError(f"shaping_scale must be a positive number, got {k!r}")
    return k


def log_potential(features, desired) -> np.ndarray:
    """``phi = -ln(e + LOG_EPS_PX)`` with ``e = mean_i |s_i - s*_i|`` (px), the goal error of the -v1 reward.

    Halving the error earns ``k ln 2`` at 200 px and at 2 px alike, where the env's ``"progress"``
    reward (linear in px) pays a hundred times less for the last pixels. Batch rows equal the
    single-row value bit for bit (``distance_sum``'s own guarantee).
    """
    n = np.shape(features)[-1] // 2
    return -np.log(distance_sum(features, desired, n) / n + LOG_EPS_PX)
