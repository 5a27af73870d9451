"""Episodes end: after ``terminated`` or ``truncated`` the single env's ``step`` raises
``gymnasium.error.ResetNeeded`` until ``reset`` (issue 23: through ``gym.make`` a step after
``success`` returned the +10 bonus again, step after step). The vector env keeps its documented
autoreset modes. And an episode continues exactly after pickling, also with PyBullet's motors.

Oracles: the env's own ``terminated``/``truncated`` flags and ``info["termination"]`` (the task's
rules, tests/test_env.py), gymnasium's and SB3's ``check_env``, and the unpickled env against the
original stepped with the same actions (bit-for-bit, or to rounding of the pixel scale).
"""

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

import vs_env  # noqa: F401
from vs_env.envs.servo_env import VisualServoEnv

FREE = "vs_env/FreeCamera-v2"
ZERO = np.zeros(6)
# A success tolerance wider than the image: the first step succeeds (the task's own rule, settle of one step);
# the "tracking" reward (-v0's), since "progress" refuses a tolerance that would let quitting pay.
AT_ONCE = {"success_tol_px": 1e4, "settle_time": 0.0, "reward": "tracking"}


def _wrappers(env) -> list:
    out = []
    while isinstance(env, gym.Wrapper):
        out.append(type(env))
        env = env.env
    return out


@pytest.mark.parametrize("make", [lambda **kw: gym.make(FREE, **kw), lambda **kw: VisualServoEnv(robot="free", **kw)],
                         ids=["gym.make", "VisualServoEnv"])
def test_a_step_after_success_raises_instead_of_paying_the_bonus_again(make):
    env = make(**AT_ONCE)
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(ZERO)
    assert terminated and not truncated and info["termination"] == "success" and reward > 0
    for _ in range(2):  # and again: nothing moved
        with pytest.raises(ResetNeeded, match=r"the episode has ended \(terminated: success\); call reset\(\) first"):
            env.step(ZERO)
    env.reset(seed=0)  # a reset starts a new episode that steps again
    assert env.step(ZERO)[4]["termination"] == "success"


def test_a_step_after_a_failure_raises():
    env = gym.make(FREE)
    env.reset(seed=0)
    for _ in range(600):  # a fast turn about the camera's x axis: the target leaves the image
        _, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0]))
        if terminated or truncated:
            break
    assert terminated and info["termination"] != "success" and reward < 0
    with pytest.raises(ResetNeeded, match=f"terminated: {info['termination']}"):
        env.step(ZERO)


def test_a_step_after_the_time_limit_raises_and_the_ids_add_no_time_limit_of_their_own():
    env = gym.make(FREE, time_limit=0.05)  # 5 steps of dt = 0.01 s: the env's own limit
    assert TimeLimit not in _wrappers(env) and _wrappers(env) == [OrderEnforcing, PassiveEnvChecker]
    env.reset(seed=0)
    flags = [env.step(ZERO)[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]
    with pytest.raises(ResetNeeded, match=r"truncated: the time limit of 5 steps"):
        env.step(ZERO)
    raw = VisualServoEnv(robot="free", max_episode_steps=3)
    raw.reset(seed=0)
    assert [raw.step(ZERO)[3] for _ in range(3)] == [False, False, True]
    with pytest.raises(ResetNeeded, match="truncated"):
        raw.step(ZERO)


def test_gymnasiums_own_time_limit_keeps_reporting_truncated_until_the_env_itself_ends():
    """``gym.make(id, max_episode_steps=n)`` is gymnasium's TimeLimit around the env (make consumes the name):
    the env cannot see it, so after n steps TimeLimit says ``truncated`` at every step (gymnasium's rule), and
    the env's own end still raises."""
    env = gym.make(FREE, max_episode_steps=2, time_limit=0.04)  # TimeLimit: 2 steps; the env's own: 4
    assert _wrappers(env)[0] is TimeLimit
    env.reset(seed=0)
    assert [env.step(ZERO)[3] for _ in range(4)] == [False, True, True, True]
    with pytest.raises(ResetNeeded, match="truncated: the time limit of 4 steps"):
        env.step(ZERO)


def test_the_refusal_changes_nothing_and_survives_pickling():
    env = VisualServoEnv(robot="free", **AT_ONCE)
    with pytest.raises(ResetNeeded, match=r"call reset\(\) before step\(\)"):  # as gymnasium's OrderEnforcing
        env.step(ZERO)
    env.reset(seed=4)
    env.step(ZERO)
    before = (env.state.copy(), env.np_random.bit_generator.state, env.robot.wMc.copy())
    with pytest.raises(ResetNeeded):
        env.step(np.full(6, 0.5))
    assert env.np_random.bit_generator.state == before[1] and np.array_equal(env.robot.wMc, before[2])
    assert np.array_equal(env.state.s, before[0].s) and env.state.k == before[0].k == 1
    twin = pickle.loads(pickle.dumps(env))
    with pytest.raises(ResetNeeded, match="terminated: success"):
        twin.step(ZERO)
    assert data_equivalence(env.reset(seed=5), twin.reset(seed=5), exact=True)
    env.close(), twin.close()


@pytest.mark.parametrize("env_id", ["vs_env/FreeCamera-v2", "vs_env/EyeInHand-v2", "vs_env/FreeCamera-v0"])
def test_gymnasium_check_env_passes(env_id):
    env = gym.make(env_id, disable_env_checker=True).unwrapped
    check_env(env, skip_render_check=True)


def test_sb3_check_env_passes():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    sb3_check_env(gym.make(FREE).unwrapped, warn=False)


# -- the vector env keeps autoresetting -------------------------------------------------------------

@pytest.mark.parametrize("mode", ["next_step", "same_step", "disabled"])
def test_the_vector_env_steps_on_past_an_end_as_its_autoreset_mode_says(mode):
    B = 2
    venv = gym.make_vec(FREE, num_envs=B, vectorization_mode="vector_entry_point", autoreset_mode=mode, time_limit=0.03)
    venv.reset(seed=0)
    for _ in range(2):
        _, _, term, trunc, _ = venv.step(np.zeros((B, 6)))
        assert not (term | trunc).any()
    obs, reward, term, trunc, info = venv.step(np.zeros((B, 6)))
    assert trunc.all() and not term.any()
    if mode == "same_step":  # restarted within the ending call
        assert info["_final_obs"].all() and "assumed_camera" in info
    obs, reward, term, trunc, info = venv.step(np.zeros((B, 6)))  # no error: the batch goes on
    assert np.array_equal(reward, np.zeros(B)) if mode != "same_step" else True
    if mode == "next_step":  # the call after the end restarts, with the new episode's first observation
        assert info["_assumed_camera"].all() and not (term | trunc).any()
    if mode == "disabled":  # ended rows hold still, not done again, until a masked reset
        assert not (term | trunc).any()
        venv.reset(options={"reset_mask": np.array([True, False])})
        assert venv.step(np.zeros((B, 6)))[4]["_termination"].tolist() == [True, False]
    venv.close()


# -- pickling continues the episode, also under PyBullet's motors -----------------------------------

@pytest.mark.parametrize("env_id, robot", [("vs_env/EyeInHand-v1", "xarm6"), ("vs_env/EyeInHand-v2", "panda")])
def test_pickling_the_dynamic_arm_mid_episode_keeps_its_joint_velocities(env_id, robot):
    """Before: the joint angles alone were saved, so the motors restarted from rest and the features
    drifted by up to 2e-2 px within 30 steps. Oracle: the original env stepped with the same actions."""
    env = gym.make(env_id, control="dynamic", robot=robot).unwrapped
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(10):
        env.step(rng.uniform(-0.5, 0.5, 6))
    twin = pickle.loads(pickle.dumps(env))
    try:
        scale = np.abs(env.current_features).max()
        for _ in range(30):
            a = rng.uniform(-0.5, 0.5, 6)
            (o1, r1, t1, u1, i1), (o2, r2, t2, u2, i2) = env.step(a), twin.step(a)
            np.testing.assert_allclose(twin.current_features, env.current_features, rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(i2["ground_truth"]["q"], i1["ground_truth"]["q"], rtol=0, atol=1e-12)
            assert (t1, u1, i1["termination"]) == (t2, u2, i2["termination"])
            if t1 or u1:
                break
    finally:
        env.close(), twin.close()


# -- SB3's env_method("reset") on the vector adapter --------------------------------------------------

def test_sb3_env_method_reset_restarts_each_indexed_sub_env_once_as_dummy_vec_env_does():
    """Before: the whole batch was reset once per index. Oracle: SB3's DummyVecEnv over single envs (sub-env i
    of the vector env is the single env reset with seed + i), to the float32 rounding of the observation."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    B = 3
    venv = vs_env.make_sb3_vec_env(FREE, B, seed=10)
    dummy = DummyVecEnv([lambda: gym.make(FREE) for _ in range(B)])
    dummy.seed(10)
    venv.reset(), dummy.reset()
    kept = venv.venv.state.s[1].copy()
    for call in ({"indices": [0, 2]}, {"indices": 2, "seed": 7}):
        ours, theirs = venv.env_method("reset", **call), dummy.env_method("reset", **call)
        assert len(ours) == len(theirs) == len(venv._indices(call["indices"]))
        for (o, info), (o_d, info_d) in zip(ours, theirs):
            for key in o_d:
                scale = max(1.0, float(np.abs(o_d[key]).max()))
                np.testing.assert_allclose(o[key], o_d[key], rtol=0, atol=np.finfo(np.float32).eps * scale)
            assert info["plan_duration"] == info_d["plan_duration"]
        assert np.array_equal(venv.venv.state.s[1], kept)  # sub-env 1 was not touched
    assert venv.reset_infos[2]["plan_duration"] == ours[0][1]["plan_duration"]  # SB3's view of sub-env 2 refreshed
    # Another method: called once on the shared vector env, that one answer given to every index.
    first, second = venv.env_method("_observe", indices=[0, 1])
    assert first is second
    venv.close(), dummy.close()


def test_an_adapter_that_cannot_restart_single_rows_refuses_env_method_reset():
    """The learner's vector env (its own restarts draw scenarios) is refused rather than reset once per index."""
    from controllers.learning.vector_training_env import VectorPolicyEnv

    venv = VectorPolicyEnv(FREE, 2)
    venv.reset()
    with pytest.raises(ValueError, match=r"cannot reset single sub-envs through env_method\('reset'\)"):
        venv.env_method("reset", indices=[0])
    venv.close()
