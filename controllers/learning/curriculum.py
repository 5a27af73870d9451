"""A success-tolerance curriculum for the training env: the tolerance shrinks as the policy succeeds.

The env's success is every point within ``success_tol_px`` (1 px) of its goal for ``settle_time``
(docs/environment.md). A policy that starts far from that sees success rarely; with
:class:`ToleranceCurriculum` the training env also ends an episode as a success when the same
rule holds at a larger tolerance ``tol`` (paying the env's own success bonus), and ``tol``
shrinks by ``factor`` each time the success rate of the last ``window`` episodes reaches
``target_rate``, down to the env's own tolerance, where the curriculum has no effect left.

It lives in the training env (:class:`~controllers.learning.vector_training_env.VectorPolicyEnv`),
never in the env: the ids keep their success rule, and evaluation uses them unchanged.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ToleranceCurriculum"]


class ToleranceCurriculum:
    """The shrinking success tolerance of B sub-envs (see the module docstring).

    Parameters
    ----------
    start_px : the first tolerance (px), larger than ``final_px``.
    final_px : the env's own ``success_tol_px``.
    num_envs : B.
    settle_steps : consecutive env steps within the tolerance that make a success (the env's own).
    target_rate, factor, window : ``tol <- max(final_px, factor tol)`` when the success rate of the
        last ``window`` ended episodes reaches ``target_rate`` (the window then starts again).
    """

    def __init__(self, start_px: float, final_px: float, num_envs: int, settle_steps: int,
                 target_rate: float = 0.5, factor: float = 0.7, window: int = 256):
        start_px, final_px = float(start_px), float(final_px)
        if not (math.isfinite(start_px) and start_px > final_px > 0):
            raise ValueError(f"curriculum start tolerance must exceed the env's {final_px} px, got {start_px!r}")
        if not 0.0 < target_rate <= 1.0 or not 0.0 < factor < 1.0 or int(window) < 1:
            raise ValueError("curriculum needs target_rate in (0, 1], factor in (0, 1) and window >= 1")
        self.tolerance, self.final_px = start_px, final_px
        self.settle_steps, self.target_rate, self.factor, self.window = int(settle_steps), target_rate, factor, int(window)
        self._settle = np.zeros(int(num_envs), np.int64)
        self._outcomes: list[bool] = []
        self.episodes = 0
        #: (episodes ended so far, tolerance from then on), the first entry the start.
        self.history = [(0, start_px)]

    @property
    def active(self) -> bool:
        return self.tolerance > self.final_px

    def successes(self, error_px, live, ended) -> np.ndarray:
        """Sub-envs that succeed at the curriculum's tolerance this env step (B,) bool.

        ``error_px`` is the env's success error (largest point distance to the goal), ``live`` the
        sub-envs stepped, ``ended`` those the env itself ended this step (they are left to it).
        The settle counter follows the env's rule: it counts consecutive steps within the tolerance.
        """
        near = live & ~ended & (np.asarray(error_px) <= self.tolerance)
        self._settle = np.where(near, self._settle + 1, np.where(live, 0, self._settle))
        if not self.active:
            return np.zeros_like(near)
        return near & (self._settle >= self.settle_steps)

    def restart(self, rows) -> None:
        self._settle[rows] = 0

    def record(self, successes) -> None:
        """The outcomes of the episodes that just ended; shrinks the tolerance when they succeed often enough."""
        for s in np.asarray(successes, bool).reshape(-1):
            self.episodes += 1
            self._outcomes.append(bool(s))
            if len(self._outcomes) >= self.window:
                if self.active and np.mean(self._outcomes) >= self.target_rate:
                    self.tolerance = max(self.final_px, self.factor * self.tolerance)
                    self.history.append((self.episodes, self.tolerance))
                self._outcomes = []
