"""Lockstep: the vector env's sub-env i IS the single env reset with seed + i, for every vectorised id,
target and camera.

Oracle: B single envs (:class:`~vs_env.envs.servo_env.VisualServoEnv`, run one row at a time on plain
floats) against one vector env (the same rules on (B,) arrays), stepped with the same actions over
several episodes each (the vector env's next-step autoreset against the single env's ``reset()``
without seed: both continue the sub-env's own generator). Terminations, truncations and termination
reasons exact; features, ground-truth poses and depths, rewards and reset infos to 1e-9 relative;
float32 observations to float32 rounding. Actions: planned-ibvs (episodes that end in success) and
large random twists (episodes that end in feature_lost, too_close, collision or the time limit).
Also Gymnasium's ``check_environments_match`` (-v1 against -v2, and the vector env at B = 1 seen as
a single env), and Gymnasium's and SB3's env checkers on the -v2 ids.
"""

from __future__ import annotations

import collections
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_match import check_environments_match

import vs_env  # noqa: F401  (registers the ids)
from controllers import make_controller
from lockstep_checks import close_rows, step_singles

# (id, kwargs, reset options): every vectorised id, target and camera, and the batched settings.
CASES = [
    ("vs_env/FreeCamera-v2", {}, {}),
    ("vs_env/FreeCamera-v1", {"target": "plane8", "noise_px": 0.5}, {}),
    ("vs_env/FreeCamera-v0", {"target": "lines4"}, {"rotation_deg": (60.0, 150.0)}),
    ("vs_env/FreeCamera-v2", {"target": "nonplanar9"}, {}),
    ("vs_env/FreeCamera-v2", {"reference_limits": True}, {"rotation_deg": (40.0, 120.0), "translation": 0.15}),
    ("vs_env/FreeCamera-v2", {"camera": "unified"}, {}),
    ("vs_env/FreeCamera-v2", {"camera": "unified", "target": "lines4", "noise_px": 0.3}, {}),
    ("vs_env/FreeCamera-v2", {"camera": "unified", "target": "plane8", "reward": "tracking"},
     {"calibration_error": 0.2, "depth_error": 1.5}),
]


def _check_resets(obs, info, rows, resets):
    """The vector env's reset rows ``rows`` against the single envs' ``resets`` ((obs, info) each)."""
    if not rows:
        return
    for key in resets[0][0]:
        close_rows(obs[key][rows], [o[key] for o, _ in resets], key, rows, rtol=1e-6, atol=1e-4)
    for i, (_, inf) in zip(rows, resets):
        assert info["_plan_ok"][i] and info["plan_ok"][i] == inf["plan_ok"] and info["motion"][i] == inf["motion"]
        assert info["plan_error"][i] == inf["plan_error"]
        np.testing.assert_array_equal(info["assumed_camera"][i].K, inf["assumed_camera"].K)
        feas = info["plan_feasibility"][i]
        assert set(feas) == set(inf["plan_feasibility"])
        for key in ("in_image", "joints_ok"):
            assert feas[key] == inf["plan_feasibility"][key], key
    close_rows([info["d_star_hat"][i] for i in rows], [inf["d_star_hat"] for _, inf in resets], "d_star_hat", rows)
    close_rows([info["plan_duration"][i] for i in rows], [inf["plan_duration"] for _, inf in resets], "plan_duration",
               rows)
    for key in ("max_v_ratio", "max_w_ratio"):  # batched plan: same to ~1e-12
        close_rows([info["plan_feasibility"][i][key] for i in rows],
                   [inf["plan_feasibility"][key] for _, inf in resets], key, rows)


def run_lockstep(env_id, kwargs, options, B, n_steps, policy, seed, until_all_ended=False, **vec_kwargs):
    """Step a vector env and B single envs together (``n_steps``, or until every sub-env ended an episode);
    returns the termination counts. Each step's rows are compared over the sub-envs at once
    (:func:`lockstep_checks.close_rows`, each row to its own tolerance)."""
    venv = gym.make_vec(env_id, num_envs=B, vectorization_mode="vector_entry_point", **kwargs, **vec_kwargs)
    singles = [gym.make(env_id, **kwargs).unwrapped for _ in range(B)]
    obs, info = venv.reset(seed=seed, options=options)
    _check_resets(obs, info, list(range(B)), [e.reset(seed=seed + i, options=options) for i, e in enumerate(singles)])
    agent = make_controller("planned-ibvs") if policy == "planned" else None
    if agent:
        agent.reset(obs, info)
    rng = np.random.default_rng(seed)
    ended, ended_once = np.zeros(B, bool), np.zeros(B, bool)
    ends = collections.Counter()
    for _ in range(n_steps):
        if until_all_ended and ended_once.all():
            break
        if agent:
            actions = np.clip(agent.act(obs), -1, 1).astype(np.float32)
        else:
            actions = rng.uniform(-1.0, 1.0, (B, 6)).astype(np.float32)
        step = venv.step(actions)
        obs, reward, terminated, truncated, info = step

        def restart_check(i):  # the vector env restarted sub-env i in this call: a fresh episode, no reward
            assert info["_assumed_camera"][i] and not (terminated[i] or truncated[i]) and reward[i] == 0.0

        restarted, resets = step_singles(venv, singles, actions, step, ended, ends, ("wMc", "cMo", "depths"),
                                         ("features", "reference", "desired", "visible", "phase"), restart_check)
        _check_resets(obs, info, restarted, resets)
        ended = terminated | truncated
        ended_once |= ended
        if agent and "assumed_camera" in info:
            agent.reset(obs, info)
    return ends


@pytest.mark.parametrize("env_id, kwargs, options", CASES)
def test_planned_ibvs_episodes_are_the_single_envs(env_id, kwargs, options):
    # A 2 s plan (300-step episodes) keeps the test short; every sub-env ends, noise-free ones in success.
    ends = run_lockstep(env_id, {"plan_duration": 2.0, **kwargs}, options, B=3, n_steps=2000, policy="planned", seed=11,
                        until_all_ended=True)
    assert sum(ends.values()) >= 3 and (ends["success"] >= 1 or kwargs.get("noise_px")), ends


@pytest.mark.parametrize("env_id, kwargs, options", CASES)
def test_random_action_episodes_are_the_single_envs(env_id, kwargs, options):
    """Large random twists: failures of every kind and time limits, several episodes per sub-env."""
    ends = run_lockstep(env_id, {**kwargs, "time_limit": 0.3}, options, B=6, n_steps=100, policy="random", seed=23)
    assert sum(ends.values()) >= 6, ends


def test_a_thousand_short_episodes_are_the_single_envs():
    """1,000 episodes of FreeCamera-v2 (5-step time limit, random twists): every reset draw, plan and reset
    info of 20 sub-envs over 50 autoresets each equals the single env's, and so does every step."""
    ends = run_lockstep("vs_env/FreeCamera-v2", {"time_limit": 0.05}, {}, B=20, n_steps=300, policy="random", seed=5)
    assert sum(ends.values()) >= 1000, ends


class _Row0(gym.Env):
    """The vector env at B = 1 seen as a single env (sub-env 0), for Gymnasium's check_environments_match."""

    def __init__(self, env_id, **kwargs):
        self.venv = gym.make_vec(env_id, num_envs=1, vectorization_mode="vector_entry_point", autoreset_mode="disabled",
                                 **kwargs)
        self.observation_space, self.action_space = self.venv.single_observation_space, self.venv.single_action_space
        self.render_mode = None

    def reset(self, *, seed=None, options=None):
        obs, _ = self.venv.reset(seed=seed, options=options)
        return {k: v[0] for k, v in obs.items()}, {}

    def step(self, action):
        obs, r, te, tr, _ = self.venv.step(np.asarray(action)[None])
        return {k: v[0] for k, v in obs.items()}, float(r[0]), bool(te[0]), bool(tr[0]), {}


class _NoInfo(gym.Wrapper):
    def reset(self, **kw):
        return self.env.reset(**kw)[0], {}

    def step(self, action):
        return (*self.env.step(action)[:4], {})


@pytest.mark.parametrize("kwargs", [{}, {"camera": "unified", "target": "lines4"}])
def test_gymnasium_check_environments_match(kwargs):
    """-v2 is -v1 bit for bit (same settings, same rules); the vector env's row equals the single env."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_environments_match(gym.make("vs_env/FreeCamera-v1", **kwargs), gym.make("vs_env/FreeCamera-v2", **kwargs),
                                 num_steps=200, seed=3)
        # float32 observations, rewards, terminations and truncations of sub-env 0 equal the single env's.
        check_environments_match(_NoInfo(gym.make("vs_env/FreeCamera-v2", **kwargs)), _Row0("vs_env/FreeCamera-v2", **kwargs),
                                 num_steps=200, seed=4, skip_rew=True, info_comparison="skip")


@pytest.mark.parametrize("env_id", ["vs_env/FreeCamera-v2", "vs_env/EyeInHand-v2", "vs_env/OmniEyeInHand-v2"])
def test_v2_ids_pass_gymnasium_and_sb3_checkers(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=False)
    finally:
        env.close()


def test_v2_vector_entry_points():
    venv = gym.make_vec("vs_env/FreeCamera-v2", num_envs=4, vectorization_mode="vector_entry_point")
    assert type(venv.unwrapped).__name__ == "VisualServoVectorEnv"
    sb3 = vs_env.make_sb3_vec_env("vs_env/FreeCamera-v2", 2, seed=0)
    assert sb3.reset()["features"].shape == (2, 8)
    for arm_id in ("vs_env/EyeInHand-v2", "vs_env/OmniEyeInHand-v2"):  # the arms: tests/test_arm_lockstep.py
        assert gym.spec(arm_id).vector_entry_point is not None
