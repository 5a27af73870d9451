"""The typed configuration layer: every env kwarg and reset option is parsed once, and bad input
is refused with a ValueError that names the parameter.

Each named case below is one of the "silently wrong" or "wrong message" findings of the new-user
probe (issue 23): it failed before the typed layer and passes after. The property tests draw
random values for every constructor kwarg and reset option: each either builds/resets, or raises
ValueError whose message names the parameter; any other exception fails.

CI runs the properties derandomized (tests/conftest.py); a long exploratory run:

    HYPOTHESIS_PROFILE=explore python -m pytest -q tests/test_typed_inputs.py
"""

import math
import os

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import vs_env  # noqa: F401
from vs_env._checks import as_bool, as_float, as_int, as_seed, as_vector
from vs_env.envs.config import EnvConfig

EXAMPLES = 2_000 if os.environ.get("HYPOTHESIS_PROFILE") == "explore" else 60
prop_settings = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# -- the parsers ------------------------------------------------------------------------------

def test_booleans_take_true_false_and_their_text_only():
    assert as_bool(True, "b") is True and as_bool(np.bool_(False), "b") is False
    assert as_bool("false", "b") is False and as_bool(" TRUE ", "b") is True
    for bad in ("no", "0", "", 0, 1, 0.0, None, [True]):
        with pytest.raises(ValueError, match="^b must be a boolean"):
            as_bool(bad, "b")


def test_integers_refuse_non_integral_numbers_and_booleans():
    assert as_int(640, "width") == 640 and as_int(640.0, "width") == 640 and as_int(np.int32(3), "n") == 3
    assert as_int("12", "n", text=True) == 12
    for bad in (640.7, math.nan, math.inf, True, "12", None, 1 + 0j, [3]):
        with pytest.raises(ValueError, match="^width must be an integer"):
            as_int(bad, "width")
    with pytest.raises(ValueError, match=r"in \[1, inf\]"):
        as_int(0, "width", lo=1)


def test_floats_refuse_text_complex_and_out_of_range():
    assert as_float(2, "dt") == 2.0 and as_float("0.5", "dt", text=True) == 0.5
    for bad in ("0.8", 1j, None, math.nan, math.inf, True):
        with pytest.raises(ValueError, match="^xi must be a finite real number"):
            as_float(bad, "xi", lo=0.0, hi=1.0)
    with pytest.raises(ValueError, match=r"xi must be a finite real number in \[0, 1\], got -0.5"):
        as_float(-0.5, "xi", lo=0.0, hi=1.0)


def test_vectors_have_checked_lengths():
    assert as_vector(0.3, "e", (0, 4)).shape == ()
    assert as_vector([0.1, 0.2, 0.3, 0.4], "e", (0, 4)).shape == (4,)
    for bad in ([0.1, 0.2], "abc", None, [1j, 0, 0, 0], [True] * 4, {"a": 1}):
        with pytest.raises(ValueError, match="^e must be a number or 4 numbers"):
            as_vector(bad, "e", (0, 4))


def test_seeds_lie_in_0_to_2_pow_32():
    assert as_seed(0) == 0 and as_seed(2**32 - 1) == 2**32 - 1
    for bad in (-1, 2**32, 1.5, "3"):
        with pytest.raises(ValueError, match="^seed must be an integer"):
            as_seed(bad)


# -- the probe's cases, through gym.make ------------------------------------------------------

FREE = "vs_env/FreeCamera-v1"


def test_string_booleans_are_parsed_not_truthy():
    env = gym.make(FREE, reference_limits="false", allow_feature_loss="False")
    assert env.unwrapped.config.reference_limits is False and env.unwrapped.config.allow_feature_loss is False
    obs, info = env.reset(seed=0)
    assert info["plan_duration"] == env.unwrapped.config.plan_duration  # no time-scaled plan
    with pytest.raises(ValueError, match="allow_feature_loss must be a boolean"):
        gym.make(FREE, allow_feature_loss="no")


@pytest.mark.parametrize("kwargs, name", [
    ({"width": 640.7}, "width"),
    ({"height": True}, "height"),
    ({"max_episode_steps_": 1}, "unknown env kwargs"),
    ({"xi": -0.5, "camera": "unified"}, "xi"),
    ({"xi": -5, "camera": "unified"}, "xi"),
    ({"xi": math.nan, "camera": "unified"}, "xi"),
    ({"xi": "0.8", "camera": "unified"}, "xi"),
    ({"calibration_error": "abc"}, "calibration_error"),
    ({"calibration_error": [0.1, 0.2]}, "calibration_error"),
    ({"calibration_error": -1.0}, "calibration_error"),
    ({"dt": 10}, "dt"),
    ({"time_limit": 5.0, "max_episode_steps": 100}, "time_limit"),
    ({"max_tries": 2.5}, "max_tries"),
    ({"noise_px": -1}, "noise_px"),
    ({"depth_error": 0}, "depth_error"),
    ({"fov_deg": 180}, "fov_deg"),
    ({"robot": "ur5"}, "robot"),
])
def test_bad_kwargs_are_refused_naming_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        EnvConfig.from_kwargs(**{"robot": "free", **kwargs})


def test_integral_floats_are_integers_and_stored_as_int():
    cfg = EnvConfig.from_kwargs(robot="free", width=320.0, height=240, max_episode_steps=50.0)
    assert type(cfg.width) is int and cfg.width == 320 and type(cfg.max_episode_steps) is int


@pytest.mark.parametrize("options, name", [
    ({"noise_px": "abc"}, "noise_px"),
    ({"noise_px": -0.1}, "noise_px"),
    ({"axis": "z"}, "axis"),
    ({"axis": [0, 0, 0]}, "axis"),
    ({"depth_error": None}, "depth_error"),
    ({"calibration_error": 1j}, "calibration_error"),
    ({"motion": "spin"}, "motion"),
    ("str", "reset options must be a dict"),
    ([1, 2], "reset options must be a dict"),
])
def test_bad_reset_options_are_refused_naming_the_option(options, name):
    env = gym.make(FREE).unwrapped
    with pytest.raises(ValueError, match=name):
        env.reset(seed=0, options=options)


# -- properties ---------------------------------------------------------------------------------

_values = st.one_of(
    st.none(), st.booleans(), st.integers(-5, 2000), st.floats(allow_nan=True, allow_infinity=True),
    st.complex_numbers(max_magnitude=2), st.sampled_from(["", "true", "false", "abc", "0.5", "7"]),
    st.lists(st.floats(-2, 2), max_size=5), st.sampled_from([(0.45, 0.55), {"a": 1}]),
)
_KWARGS = ("width", "height", "xi", "fov_deg", "dt", "plan_duration", "max_episode_steps", "time_limit", "noise_px",
           "reward_scale", "success_bonus", "failure_penalty", "success_tol_px", "settle_time", "v_max", "w_max",
           "min_depth", "calibration_error", "depth_error", "allow_feature_loss", "max_tries", "reference_limits",
           "target", "motion", "timing", "reward")


@prop_settings
@given(st.dictionaries(st.sampled_from(_KWARGS), _values, min_size=1, max_size=3),
       st.sampled_from(["pinhole", "unified"]))
def test_any_kwargs_build_or_raise_value_error_naming_one(kwargs, camera):
    try:
        cfg = EnvConfig.from_kwargs(robot="free", camera=camera, **kwargs)
    except ValueError as exc:
        assert any(k in str(exc) for k in kwargs) or "plan" in str(exc) or "episode" in str(exc), str(exc)
        return
    for name in ("width", "height", "max_tries"):
        assert type(getattr(cfg, name)) is int
    for name in ("allow_feature_loss", "reference_limits"):
        assert type(getattr(cfg, name)) is bool
    assert 0.0 <= cfg.xi <= 1.0 and cfg.calibration_error.shape == (4,)


_OPTIONS = ("noise_px", "axis", "depth_error", "calibration_error", "rotation_deg", "translation", "motion")


@prop_settings
@given(st.dictionaries(st.sampled_from(_OPTIONS), _values, min_size=1, max_size=2))
def test_any_reset_options_reset_or_raise_value_error_naming_one(options):
    env = _ENV.unwrapped
    try:
        obs, info = env.reset(seed=0, options=options)
    except ValueError as exc:
        text = str(exc)
        assert any(k in text for k in options) or "no scenario" in text or "draw" in text, text
        return
    assert env.observation_space.contains(obs)


_ENV = gym.make(FREE, max_tries=20)
