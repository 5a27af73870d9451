"""Training scenarios: a distribution over the env's reset options, drawn like the benchmark's suites."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

__all__ = ["ScenarioRandomizer", "randomizer_config", "draw_training_options"]


class ScenarioRandomizer(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Training scenarios drawn like the benchmark's: large rotations, rolls, wrong K-hat and d-hat*, noise.

    On a reset without options the reset options are drawn from the wrapper's
    own generator (seeded by the reset seed, so a seed fixes the episode):

    * ``rotation_deg ~ U(0, max_rotation_deg)``, ``translation ~ U(0, max_translation)`` m;
      with probability ``p_roll`` the axis is the optical axis (a roll), else random;
    * with probability ``p_calibration``: ``calibration_error ~ U(0, max_calibration)`` (all four of fx, fy, cx, cy);
    * with probability ``p_depth``: ``depth_error = exp(U(-ln 2, ln 2))`` (d-hat*/d* in [0.5, 2]);
    * with probability ``p_noise``: ``noise_px ~ U(0, max_noise_px)``.

    Explicit options are passed through unchanged (the evaluation episodes).
    Defaults cover the ``default`` suite's scenarios.
    """

    def __init__(self, env: gym.Env, max_rotation_deg: float = 180.0, max_translation: float = 0.1, p_roll: float = 0.25,
                 p_calibration: float = 0.3, max_calibration: float = 0.5, p_depth: float = 0.3, p_noise: float = 0.2,
                 max_noise_px: float = 1.0):
        gym.utils.RecordConstructorArgs.__init__(
            self, max_rotation_deg=max_rotation_deg, max_translation=max_translation, p_roll=p_roll,
            p_calibration=p_calibration, max_calibration=max_calibration, p_depth=p_depth, p_noise=p_noise,
            max_noise_px=max_noise_px)
        gym.Wrapper.__init__(self, env)
        self.cfg = randomizer_config(max_rotation_deg=max_rotation_deg, max_translation=max_translation, p_roll=p_roll,
                                     p_calibration=p_calibration, max_calibration=max_calibration, p_depth=p_depth,
                                     p_noise=p_noise, max_noise_px=max_noise_px)
        self._rng = np.random.default_rng()

    def draw_options(self) -> dict:
        return draw_training_options(self._rng, self.cfg)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if options is None:
            # A drawn scenario the sampler cannot realise (e.g. a huge motion with a bad K-hat) is replaced by the next draw.
            for _ in range(RETRIES):
                try:
                    return self.env.reset(seed=seed, options=self.draw_options())
                except ValueError:
                    seed = None
            return self.env.reset(seed=seed)
        return self.env.reset(seed=seed, options=options)


#: RETRIES drawn scenarios are tried before the env's own sampler takes over.
RETRIES = 20


def randomizer_config(max_rotation_deg: float = 180.0, max_translation: float = 0.1, p_roll: float = 0.25,
                      p_calibration: float = 0.3, max_calibration: float = 0.5, p_depth: float = 0.3, p_noise: float = 0.2,
                      max_noise_px: float = 1.0) -> dict:
    """The checked settings of :class:`ScenarioRandomizer` (shared by the vector training env)."""
    for name, p in (("p_roll", p_roll), ("p_calibration", p_calibration), ("p_depth", p_depth), ("p_noise", p_noise)):
        if not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"{name} is a probability and must be in [0, 1], got {p!r}")
    if not 0.0 <= float(max_rotation_deg) <= 180.0:
        raise ValueError(f"max_rotation_deg must be in [0, 180], got {max_rotation_deg!r}")
    for name, x in (("max_translation", max_translation), ("max_calibration", max_calibration), ("max_noise_px", max_noise_px)):
        if not (math.isfinite(float(x)) and float(x) >= 0.0):
            raise ValueError(f"{name} must be a finite number >= 0, got {x!r}")
    return dict(max_rotation_deg=float(max_rotation_deg), max_translation=float(max_translation), p_roll=float(p_roll),
                p_calibration=float(p_calibration), max_calibration=float(max_calibration), p_depth=float(p_depth),
                p_noise=float(p_noise), max_noise_px=float(max_noise_px))


def draw_training_options(rng: np.random.Generator, c: dict) -> dict:
    """One episode's reset options from ``rng`` under the settings ``c`` (:func:`randomizer_config`)."""
    opts = {"rotation_deg": float(rng.uniform(0.0, c["max_rotation_deg"])),
            "translation": float(rng.uniform(0.0, c["max_translation"]))}
    if rng.uniform() < c["p_roll"]:
        opts.update(axis=(0.0, 0.0, 1.0), translation=0.0)
    if rng.uniform() < c["p_calibration"]:
        opts["calibration_error"] = float(rng.uniform(0.0, c["max_calibration"]))
    if rng.uniform() < c["p_depth"]:
        opts["depth_error"] = float(np.exp(rng.uniform(-math.log(2.0), math.log(2.0))))
    if rng.uniform() < c["p_noise"]:
        opts["noise_px"] = float(rng.uniform(0.0, c["max_noise_px"]))
    return opts
