"""The typed configuration layer: every env kwarg and reset option is parsed once, and bad input
is refused with a ValueError that names the parameter.

Each named case below is one of the "silently wrong" or "wrong message" findings of the new-user
probe (issue 23): it failed before the typed layer and passes after. The property tests draw
random values for every constructor kwarg, reset option and ``step`` input (single and vector env):
each either builds/resets/steps, or raises ValueError (TypeError) whose message names the parameter;
any other exception fails.

CI runs the properties derandomized (tests/conftest.py); a long exploratory run:

    HYPOTHESIS_PROFILE=explore python -m pytest -q tests/test_typed_inputs.py
"""

import math
import os

import gymnasium as gym
from gymnasium.utils.env_checker import data_equivalence
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

import vs_env  # noqa: F401
from vs_env._checks import as_bool, as_float, as_int, as_seed, as_vector
from vs_env.envs.config import EnvConfig
from vs_env.envs.core import episode_end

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


# -- step inputs (single and vector env), and the vector and SB3 seeds -------------------------------

@pytest.mark.parametrize("action", [
    "a", "0.5", b"\x00" * 6, ["a"] * 6, [1, "a", 2, 3, 4, 5], 1j * np.ones(6), [0.1 + 0j] * 6, [True] * 6, None, {},
    np.zeros(5), np.zeros((1, 6)), [[0.1, 0.2], [0.3]], [np.nan] * 6, np.full(6, np.inf), [2**70] * 6, object(),
])
def test_bad_actions_are_refused_naming_the_action(action):
    """Before: text raised numpy's "could not convert string to float", a complex action lost its imaginary
    part with a ComplexWarning, booleans stepped as 0/1."""
    env = gym.make(FREE)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="^action (must be a finite real array of shape \\(6,\\)|has NaN or inf)"):
        env.step(action)
    venv = gym.make_vec(FREE, num_envs=2, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    batch = [action, action] if isinstance(action, (list, np.ndarray)) else action  # two rows of the same
    with pytest.raises(ValueError, match="^actions (must be a finite real array of shape \\(2, 6\\)|of sub-envs \\[0, 1\\] have NaN or inf)"):
        venv.step(batch)


def test_actions_of_any_real_dtype_step_as_their_float64_values():
    """Oracle: the float64 action stepped by a twin env (the same seed), bit for bit."""
    a64 = np.array([0.5, -0.25, 0.0, 1.0, -1.0, 0.125])
    for action in (a64.astype(np.float32), a64.tolist(), np.array([1, 0, 0, 0, 0, -1], np.int8)):
        env, twin = gym.make(FREE).unwrapped, gym.make(FREE).unwrapped
        env.reset(seed=1), twin.reset(seed=1)
        out, ref = env.step(action), twin.step(np.asarray(action, np.float64))
        assert data_equivalence(out[:4], ref[:4], exact=True)


@pytest.mark.parametrize("seed", [1.5, [1.7, 2.2], [1, 2, 3], "3", True, -1, [0, 2**32]])
def test_vector_seeds_are_integers_not_rounded(seed):
    """Before: ``reset(seed=[1.7, 2.2])`` seeded 1 and 2, ``seed=1.5`` raised "'float' object is not iterable"."""
    venv = gym.make_vec(FREE, num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="^seed"):
        venv.reset(seed=seed)


def test_make_sb3_vec_env_takes_sb3s_own_autoreset_mode_and_refuses_others_and_float_seeds():
    """Before: any ``autoreset_mode`` gave "got multiple values for keyword", and ``seed=1.5`` became 1."""
    venv = vs_env.make_sb3_vec_env(FREE, 2, seed=3, autoreset_mode="same_step", vectorization_mode="vector_entry_point")
    assert venv.venv.autoreset_mode.value == "SameStep"
    for kwargs, name in (({"autoreset_mode": "next_step"}, "autoreset_mode"), ({"vectorization_mode": "sync"},
                         "vectorization_mode"), ({"seed": 1.5}, "seed"), ({"seed": -2}, "seed")):
        with pytest.raises(ValueError, match=f"{name}"):
            vs_env.make_sb3_vec_env(FREE, 2, **kwargs)


_reals = st.floats(allow_nan=True, allow_infinity=True, width=64)
_scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), _reals, st.complex_numbers(max_magnitude=2),
                     st.text(max_size=3), st.binary(max_size=3))
_dtypes = st.sampled_from([np.float64, np.float32, np.float16, np.int8, np.int64, np.uint8, np.bool_, np.complex128])


def _actions(shape):
    """Arrays of every kind, mostly of the right shape (so the values get exercised), lists and nests of anything."""
    right = arrays(st.sampled_from([np.float64, np.float32]), shape, elements=st.floats(-3, 3, width=32))
    return st.one_of(
        right, right,
        arrays(_dtypes, st.one_of(st.just(shape), array_shapes(min_dims=0, max_dims=3, max_side=7))),
        st.lists(st.one_of(_reals, st.integers(-3, 3)), min_size=5, max_size=7),
        st.lists(st.lists(_scalars, max_size=7), max_size=3),
        st.lists(_scalars, max_size=7), _scalars, st.dictionaries(st.text(max_size=2), _scalars, max_size=2),
    )


@prop_settings
@given(_actions((6,)))
def test_any_action_steps_or_raises_value_error_naming_it(action):
    env = _STEP_ENV
    if env.state is None or episode_end(env.state, env.tables):
        env.reset(seed=0)
    try:
        obs, reward, terminated, truncated, info = env.step(action)
    except (ValueError, TypeError) as exc:
        assert str(exc).startswith("action "), str(exc)
        return
    assert env.observation_space.contains(obs) and math.isfinite(reward)


@prop_settings
@given(_actions((2, 6)))
def test_any_batch_of_actions_steps_or_raises_value_error_naming_it(actions):
    try:
        obs, reward, terminated, truncated, info = _VEC_ENV.step(actions)
    except (ValueError, TypeError) as exc:
        assert str(exc).startswith("actions "), str(exc)
        return
    assert _VEC_ENV.observation_space.contains(obs) and np.isfinite(reward).all()


_STEP_ENV = gym.make(FREE).unwrapped
_VEC_ENV = gym.make_vec(FREE, num_envs=2, vectorization_mode="vector_entry_point")
_VEC_ENV.reset(seed=0)
