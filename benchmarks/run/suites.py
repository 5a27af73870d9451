"""Benchmark suites: fixed, versioned lists of scenarios.

A suite is an env id, env kwargs, a list of scenarios (reset options) and a
size. The episode list is fixed by the suite's definition and version; episode
``i`` uses scenario ``i % len(scenarios)`` and the env seed

    seed_i = SeedSequence([seed, crc32(suite name), suite version, i]).generate_state(1)[0]

so that every agent faces exactly the same episodes, on any backend, in any
order; repeats of a scenario differ by their seed (the env draws the rotation
axis, the desired pose and the noise from it). Cycling through the scenarios
makes the first N episodes a balanced subset, so ``--episodes N`` (at most the
suite's size) gives a smaller run of the same design.

Changing a suite means a new ``version``; every version stays available by
name: ``get_suite("default")`` is the newest, ``get_suite("default@v1")`` the
first, so old results can be reproduced.

Version 2 is sized for statistics (issue 11): 200+ episodes on the free camera,
50+ on the arm and the omnidirectional camera, and the rendered suite sized by
what an episode costs (about 10 minutes per controller on one core, never fewer
than 20). With 200 episodes a Wilson 95% interval on a success rate near 50% is
about +-7 points; with the v1 sizes (4-24) it was +-20 to +-40.

Version 3 of ``arm`` and ``omni`` (issue 22) runs their v2 scenarios on the ``-v2`` ids (the batched numpy arm)
at 200 episodes, sized for the vector backend; ``arm-joints@v3`` is ``arm@v3`` with joint-aware plans, on the same
episodes (``seed_name``). The main job (:data:`MAIN_JOB`) runs ``default`` and ``arm``.
"""

from __future__ import annotations

import warnings
import zlib
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Suite", "Episode", "SUITES", "SUITE_VERSIONS", "MAIN_JOB", "get_suite", "episode_seed", "check_seed",
           "SEED_LIMIT"]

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
    #: The suite name the episode seeds are drawn with (default: ``name``); a variant of a suite that changes only
    #: an env setting names the suite it varies, so that both run the very same episodes (paired rows).
    seed_name: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "env_kwargs", {**_BASE, **self.env_kwargs})

    @property
    def n_default(self) -> int:
        return self.default_episodes or len(self.scenarios)

    @property
    def key(self) -> str:
        return f"{self.name}@v{self.version}"

    def episodes(self, n: int | None = None, seed: int = 0) -> list[Episode]:
        """The first ``n`` episodes (default: all of them); more than the suite holds is refused."""
        check_seed(seed)
        n = self.n_default if n is None else int(n)
        if n < 1:
            raise ValueError(f"--episodes must be >= 1, got {n}")
        if n > self.n_default:
            raise ValueError(f"suite {self.key} has {self.n_default} episodes; --episodes must be at most that "
                             "(a larger suite is a new suite version, not more seeds of this one)")
        out = []
        for i in range(n):
            label, opts = self.scenarios[i % len(self.scenarios)]
            out.append(Episode(self.name, i, episode_seed(self.seed_name or self.name, self.version, i, seed), dict(opts), label))
        return out


#: Run seeds are 32-bit: a larger or negative one is refused, never wrapped onto another run's episodes.
SEED_LIMIT = 2**32


def check_seed(seed) -> int:
    """``seed`` as an int in [0, 2^32); ValueError naming it otherwise."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"--seed must be an integer in [0, 2^32), got {seed!r}")
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(f"--seed must be an integer in [0, 2^32) = [0, {SEED_LIMIT - 1}], got {seed}")
    return int(seed)


def episode_seed(suite: str, version: int, index: int, seed: int) -> int:
    ss = np.random.SeedSequence([check_seed(seed), zlib.crc32(suite.encode()), int(version), int(index)])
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
@contextmanager
def pinned_version():
    """Make a suite's env without gymnasium's "out of date" notice.

    A suite pins its env id's version on purpose (its results are that version's, and a newer
    version of the id gets a new suite version), so the notice that a newer id exists is not
    for its runs; it would also bury the one line that says how to resume a run.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*out of date", category=DeprecationWarning)
        yield


_BASE = {"time_limit": 10.0}  # seconds (gym.make would consume max_episode_steps itself)
#: Rendered episodes of suite v2: about 10 minutes per controller at the 2.5-6 s an episode costs (measured on one core).
RENDERED_EPISODES = 120

_V1 = (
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

# Version 2: the same kinds of scenario on finer grids, each repeated with new seeds up to the
# suite's size (a multiple of the grid, so every scenario has the same weight), on the -v1 ids: scenarios
# drawn from the true geometry alone, so that no agent's model (K-hat, the planner) chooses them.
_ROLLS_V2 = tuple(_roll(d) for d in (30, 60, 90, 120, 150, 160, 170, 175, 178, 180))
_LARGE_V2 = tuple(_large(d, t) for d in (60, 75, 90, 105, 120, 135, 150, 160, 165, 170) for t in (0.05, 0.1))
_NOISE_V2 = tuple(
    (f"{lab}, noise {s:g} px", {**opts, "noise_px": s})
    for s in (0.25, 0.5, 1.0, 2.0)
    for lab, opts in (_roll(90), _roll(160), _large(60), _large(100), _large(140))
)
_V2 = (
    Suite("default", 2, "vs_env/FreeCamera-v1", "a mixed set: rolls, large general motions, calibration and noise",
          _DEFAULT, default_episodes=200),
    Suite("roll", 2, "vs_env/FreeCamera-v1", "rotations about the optical axis, 30-180°", _ROLLS_V2,
          default_episodes=200),
    Suite("large", 2, "vs_env/FreeCamera-v1", "60-170° rotations plus 5 or 10 cm of translation", _LARGE_V2,
          default_episodes=200),
    Suite("calibration", 2, "vs_env/FreeCamera-v1", "large motions with K-hat errors 0/30/50/90% and d-hat* x0.5, x2",
          _CALIB, default_episodes=216),
    Suite("noise", 2, "vs_env/FreeCamera-v1", "0.25-2 px Gaussian feature noise (success within 10 px)", _NOISE_V2,
          env_kwargs={"success_tol_px": 10.0}, default_episodes=200),
    Suite("nonplanar", 2, "vs_env/FreeCamera-v1", "the nonplanar9 target, 3 points as the virtual plane",
          tuple(_large(d, t) for d in (20, 40, 60, 80, 100) for t in (0.05, 0.1)),
          env_kwargs={"target": "nonplanar9"}, default_episodes=200),
    Suite("omni", 2, "vs_env/OmniEyeInHand-v1", "the unified (catadioptric) camera, very large motions",
          tuple(_large(d, 0.05) for d in (60, 90, 120, 150, 170)), default_episodes=50),
    Suite("rendered", 2, "vs_env/FreeCamera-v1", "features detected in rendered 320x240 images",
          (_roll(90), _roll(160), _large(60), _large(100)),
          env_kwargs={"features": "rendered", "width": 320, "height": 240}, default_episodes=RENDERED_EPISODES),
    Suite("arm", 2, "vs_env/EyeInHand-v1", "the xArm6 eye-in-hand: rolls and general motions",
          (_roll(90), _roll(120), _roll(160), _large(60), _large(100)), default_episodes=50),
    # Rendered omnidirectional images (cube map through the unified model, detection on the sphere): the
    # detected discs sit within 0.2 px (median; 0.5 px max) of the unified projection, so the 1 px
    # success tolerance of the analytic suites holds.
    Suite("omni-rendered", 2, "vs_env/OmniEyeInHand-v1", "the unified camera with features detected in rendered images",
          tuple(_large(d, 0.05) for d in (60, 90, 120, 150)),
          env_kwargs={"features": "rendered", "target": "lines4", "width": 320, "height": 240}, default_episodes=20),
)

# Version 3 of the arm and omni suites (issue 22): arm@v2's and omni@v2's scenarios on the -v2 ids (the batched
# numpy arm model with link capsules, so results differ from -v1's PyBullet arm), 200 episodes each, sized for
# the vector backend. arm-joints@v3 is arm@v3 with joint-aware plans (the env kwarg joint_limits=True, see
# vs_env.envs.joint_plans) on arm@v3's very episodes (seed_name="arm": same seeds, same scenarios), so its rows
# pair with arm@v3's episode for episode and the effect of the option is a paired comparison.
_V2_BY_KEY = {s.key: s for s in _V2}
_V3 = (
    Suite("arm", 3, "vs_env/EyeInHand-v2", "the xArm6 eye-in-hand (numpy arm model): rolls and general motions",
          _V2_BY_KEY["arm@v2"].scenarios, default_episodes=200),
    Suite("omni", 3, "vs_env/OmniEyeInHand-v2", "the unified (catadioptric) camera on the arm, very large motions",
          _V2_BY_KEY["omni@v2"].scenarios, default_episodes=200),
    Suite("arm-joints", 3, "vs_env/EyeInHand-v2", "arm@v3's episodes with joint-aware plans (joint_limits=True)",
          _V2_BY_KEY["arm@v2"].scenarios, env_kwargs={"joint_limits": True}, default_episodes=200, seed_name="arm"),
)

#: The main job (``vs-bench`` without ``--suite``): each suite (its newest version) and its folder under ``--out``;
#: the default suite writes into OUT itself (the README's first table), the arm into OUT/arm/ (its second).
MAIN_JOB = (("default", ""), ("arm", "arm"))

#: Every version of every suite, by "name@vN".
SUITE_VERSIONS: dict[str, Suite] = {s.key: s for s in _V1 + _V2 + _V3}
#: The newest version of each suite, by name.
SUITES: dict[str, Suite] = {}
for _s in sorted(_V1 + _V2 + _V3, key=lambda s: s.version):
    SUITES[_s.name] = _s

# -- Rendering on the planar renderer and lens distortion (issue 25) ----------------------------------------------
# rendered@v3 / omni-rendered@v3: v2's designs on the -v3 ids (the planar renderer, batched by the vector backend),
# sized for statistics. omni-rendered@v3 renders at 640x480: at v2's 320x240 the 8 mm discs of lines4 image at
# about 1.3 px radius from 0.6 m and their masks fall under the detector's 4-pixel minimum (docs/rendering.md, "The
# omni feature losses"); on the first 8 episodes planned-ibvs ended 3 feature_lost at 320x240 and none at 640x480.
# distortion@v1: a strong barrel lens (k1 = -0.3, the limit of the range the issue asks for; its fold lies outside
# the 60° field of view) with the assumed lens d-hat exact, 10% and 30% wrong, and ignored (zeros), per episode.
_LENS = (-0.3, 0.09, 0.0005, -0.0005, 0.0)
_DISTORTION = tuple(
    (f"{lab}, d-hat {name}", {**opts, "distortion_hat": tuple(f * k for k in _LENS)})
    for f, name in ((1.0, "exact"), (0.9, "-10%"), (0.7, "-30%"), (0.0, "ignored"))
    for lab, opts in (_roll(90), _roll(160), _large(60), _large(100), _large(140))
)
_RENDERING = (
    Suite("rendered", 3, "vs_env/FreeCamera-v3", "features detected in 320x240 images of the planar renderer",
          (_roll(90), _roll(160), _large(60), _large(100)),
          env_kwargs={"features": "rendered", "width": 320, "height": 240}, default_episodes=200),
    Suite("omni-rendered", 3, "vs_env/OmniEyeInHand-v3",
          "the unified camera with features detected in 640x480 images of the planar renderer",
          tuple(_large(d, 0.05) for d in (60, 90, 120, 150)),
          env_kwargs={"features": "rendered", "target": "lines4", "width": 640, "height": 480}, default_episodes=200),
    Suite("distortion", 1, "vs_env/FreeCamera-v3", "a barrel lens (k1 = -0.3) with the assumed lens exact, 10% or 30% "
          "wrong, or ignored", _DISTORTION, env_kwargs={"distortion": _LENS}, default_episodes=200),
)
for _s in _RENDERING:
    SUITE_VERSIONS[_s.key] = _s
    if _s.version >= SUITES.get(_s.name, _s).version:
        SUITES[_s.name] = _s

# default-pixels@v2 (issue 27): default@v2's very episodes (seed_name, and the version of the suite it varies) on its
# id with the planar renderer and the pixel observation (observation="pixels": 84x84 images; for the free camera
# these settings are FreeCamera-v3's, which a pixel policy trains on), so that a policy that learns from pixels runs
# on default's episodes; the analytic agents read its features and score as on default@v2.
_PIXELS = Suite("default-pixels", 2, "vs_env/FreeCamera-v1", "default@v2's episodes with pixel observations (84x84)",
                _DEFAULT, env_kwargs={"renderer": "planar", "observation": "pixels"}, default_episodes=200,
                seed_name="default")
SUITE_VERSIONS[_PIXELS.key] = SUITES[_PIXELS.name] = _PIXELS


def get_suite(name: str) -> Suite:
    """A suite by name (its newest version) or by ``name@vN``; ValueError names the choices."""
    if name in SUITES:
        return SUITES[name]
    if name in SUITE_VERSIONS:
        return SUITE_VERSIONS[name]
    if "@" in name:
        base = name.split("@")[0]
        have = [k for k in SUITE_VERSIONS if k.startswith(base + "@")]
        if have:
            raise ValueError(f"suite {base!r} has no version {name.split('@', 1)[1]!r}; valid: {', '.join(have)}")
    raise ValueError(f"unknown suite {name!r}; valid choices: {', '.join(SUITES)} (newest version), "
                     "or NAME@vN for an older one")
