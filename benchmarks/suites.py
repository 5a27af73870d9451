"""Benchmark suites: fixed, versioned lists of scenarios.

A suite is an env id, env kwargs and a list of scenarios (reset options). The
episode list is fixed by the suite's definition and version; episode ``i``
uses scenario ``i % len(scenarios)`` and the env seed

    seed_i = SeedSequence([seed, crc32(suite name), suite version, i]).generate_state(1)[0]

so that every agent faces exactly the same episodes, on any backend, in any
order. Changing a suite's scenarios means bumping its ``version``.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Suite", "Episode", "SUITES", "get_suite", "episode_seed"]

ROLL = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Episode:
    suite: str
    index: int
    seed: int
    options: dict
    label: str


@dataclass(frozen=True)
class Suite:
    """A named, versioned list of scenarios on one env id."""

    name: str
    version: int
    env_id: str
    description: str
    scenarios: tuple  # of (label, reset options)
    env_kwargs: dict = field(default_factory=dict)
    default_episodes: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "env_kwargs", {**_BASE, **self.env_kwargs})

    @property
    def n_default(self) -> int:
        return self.default_episodes or len(self.scenarios)

    def episodes(self, n: int | None = None, seed: int = 0) -> list[Episode]:
        n = self.n_default if n is None else int(n)
        if n < 1:
            raise ValueError(f"--episodes must be >= 1, got {n}")
        out = []
        for i in range(n):
            label, opts = self.scenarios[i % len(self.scenarios)]
            out.append(Episode(self.name, i, episode_seed(self.name, self.version, i, seed), dict(opts), label))
        return out


def episode_seed(suite: str, version: int, index: int, seed: int) -> int:
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(suite.encode()), int(version), int(index)])
    return int(ss.generate_state(1, np.uint32)[0])


def _roll(deg):
    return (f"roll {deg:g}°", {"rotation_deg": float(deg), "axis": ROLL, "translation": 0.0})


def _large(deg, t=0.1):
    return (f"general {deg:g}° + {t:g} m", {"rotation_deg": float(deg), "translation": float(t)})


_ROLLS = tuple(_roll(d) for d in (30, 60, 90, 120, 150, 160, 170, 175, 180))
_LARGE = tuple(_large(d, t) for d in (60, 80, 100, 120, 140, 160, 170) for t in (0.05, 0.1))

_CALIB = tuple(
    (f"{lab}, K-hat {int(100 * e)}%, d-hat* x{f:g}", {**opts, "calibration_error": e, "depth_error": f})
    for e in (0.0, 0.3, 0.5, 0.9)
    for f in (1.0, 0.5, 2.0)
    for lab, opts in (_large(90), _large(140))
)

_NOISE = tuple(
    (f"{lab}, noise {s:g} px", {**opts, "noise_px": s})
    for s in (0.5, 1.0, 2.0)
    for lab, opts in (_roll(90), _large(60), _large(120))
)

_DEFAULT = (
    _roll(90), _roll(160), _roll(180), _large(60), _large(100), _large(140), _large(170),
    ("general 100° + 0.1 m, K-hat 30%", {"rotation_deg": 100.0, "translation": 0.1, "calibration_error": 0.3}),
    ("general 100° + 0.1 m, d-hat* x2", {"rotation_deg": 100.0, "translation": 0.1, "depth_error": 2.0}),
    ("general 60° + 0.05 m, noise 0.25 px", {"rotation_deg": 60.0, "translation": 0.05, "noise_px": 0.25}),
)

#: Every suite gives agents 10 s (2.5 plan durations): plain IBVS has no plan to finish with,
#: and its exponential tail must not be cut off by a time limit tuned to the planner.
_BASE = {"time_limit": 10.0}  # seconds (gym.make would consume max_episode_steps itself)

SUITES: dict[str, Suite] = {
    s.name: s
    for s in (
        Suite("default", 1, "vs_env/FreeCamera-v0", "a mixed set: rolls, large general motions, calibration and noise",
              _DEFAULT, default_episodes=20),
        Suite("roll", 1, "vs_env/FreeCamera-v0", "rotations about the optical axis, 30-180°", _ROLLS),
        Suite("large", 1, "vs_env/FreeCamera-v0", "60-170° rotations plus translation", _LARGE),
        Suite("calibration", 1, "vs_env/FreeCamera-v0", "large motions with K-hat errors 0/30/50/90% and d-hat* x0.5, x2", _CALIB),
        # Success needs every measured feature within tolerance for the settle time: with 2 px noise
        # per coordinate that is only meaningful at 10 px; compare final and tracking errors here.
        Suite("noise", 1, "vs_env/FreeCamera-v0", "0.5-2 px Gaussian feature noise (success within 10 px)", _NOISE,
              env_kwargs={"success_tol_px": 10.0}),
        Suite("nonplanar", 1, "vs_env/FreeCamera-v0", "the nonplanar9 target, 3 points as the virtual plane",
              tuple(_large(d) for d in (40, 60, 80, 100)), env_kwargs={"target": "nonplanar9"}),
        Suite("omni", 1, "vs_env/OmniEyeInHand-v0", "the unified (catadioptric) camera, very large motions",
              tuple(_large(d, 0.05) for d in (90, 120, 150, 170))),
        Suite("rendered", 1, "vs_env/FreeCamera-v0", "features detected in rendered 320x240 images",
              (_roll(90), _large(60), _large(100)), env_kwargs={"features": "rendered", "width": 320, "height": 240}),
        Suite("arm", 1, "vs_env/EyeInHand-v0", "the xArm6 eye-in-hand: rolls and general motions",
              (_roll(90), _roll(160), _large(60), _large(100))),
    )
}


def get_suite(name: str) -> Suite:
    try:
        return SUITES[name]
    except KeyError:
        raise ValueError(f"unknown suite {name!r}; valid choices: {', '.join(SUITES)}") from None
