"""Lockstep on the arm: sub-env i of the vector EyeInHand-v2 / OmniEyeInHand-v2 IS the single env reset with
seed + i, stepped with the same actions.

Oracle: B single envs (:class:`~vs_env.envs.servo_env.VisualServoEnv`, whose -v2 arm is
:class:`~vs_env.sim.arm_batch.ModelArm`, one row of the numpy model) against one vector env (the same model
over B rows), over several episodes each (next-step autoreset against the single env's unseeded ``reset()``).
Terminations, truncations and reasons exact; features, rewards, errors, ground-truth poses, depths and joints,
and the reset's ``plan_feasibility`` (``joints_ok`` exact) to 1e-9 relative. Actions: planned-ibvs (successes),
large random twists (collisions, lost features, time limits), and constant twists that drive the arm into a
joint limit (a roll about the optical axis) or a singularity (a retreat that stretches the arm). Also
Gymnasium's ``check_env`` on the single -v2 arm envs and the batched spaces' ``contains`` on every vector step.
"""

from __future__ import annotations

import collections
import warnings

import gymnasium as gym
import numpy as np
import pytest

import vs_env
from controllers import make_controller
from lockstep_checks import close_rows, step_singles

ARM_IDS = ["vs_env/EyeInHand-v2", "vs_env/OmniEyeInHand-v2"]
#: Constant normalised twists [v; w] (camera frame): a roll (joint 6 reaches its range), a retreat, a sideways
#: retreat and a sideways move (the arm stretches to a singularity), and advances (into the board, with a small
#: min_depth).
CONSTANT = {"limits": np.array([[0, 0, 0, 0, 0, 1], [0, 0, -1, 0, 0, 0], [-1, 0, -1, 0, 0, 0], [0, 1, 0, 0, 0, 0]],
                               np.float32),
            "contact": np.array([[0, 0, 1, 0, 0, 0], [0.5, 0, 1, 0, 0, 0], [0, 0.5, 1, 0, 0, 0]], np.float32)}


def _check_resets(venv, obs, info, rows, resets):
    """The vector env's reset rows ``rows`` against the single envs' ``resets`` ((obs, info) each)."""
    if not rows:
        return
    for key in resets[0][0]:
        close_rows(obs[key][rows], [o[key] for o, _ in resets], key, rows, rtol=1e-6, atol=1e-4)
    for i, (_, inf) in zip(rows, resets):
        assert info["plan_ok"][i] == inf["plan_ok"] and info["plan_error"][i] == inf["plan_error"]
        feas, sfeas = info["plan_feasibility"][i], inf["plan_feasibility"]
        assert feas["in_image"] == sfeas["in_image"] and feas["joints_ok"] == sfeas["joints_ok"]
        assert isinstance(sfeas["joints_ok"], bool)  # reported for every plan on the arm
    for key in ("max_v_ratio", "max_w_ratio"):
        close_rows([info["plan_feasibility"][i][key] for i in rows],
                   [inf["plan_feasibility"][key] for _, inf in resets], key, rows)
    close_rows(info["ground_truth"]["q"][rows], [inf["ground_truth"]["q"] for _, inf in resets], "q at reset", rows)
    assert venv.observation_space.contains(obs)


def run_lockstep(env_id, kwargs, B, n_steps, policy, seed):
    """Step a vector env and B single envs together; returns the termination counts. Each step's rows are
    compared over the sub-envs at once (:func:`lockstep_checks.close_rows`, each row to its own tolerance)."""
    venv = gym.make_vec(env_id, num_envs=B, vectorization_mode="vector_entry_point", **kwargs)
    singles = [gym.make(env_id, **kwargs).unwrapped for _ in range(B)]
    obs, info = venv.reset(seed=seed)
    _check_resets(venv, obs, info, list(range(B)), [e.reset(seed=seed + i) for i, e in enumerate(singles)])
    agent = make_controller("planned-ibvs") if policy == "planned" else None
    if agent:
        agent.reset(obs, info)
    rng = np.random.default_rng(seed)
    ended = np.zeros(B, bool)
    ends = collections.Counter()
    for _ in range(n_steps):
        if agent:
            actions = np.clip(agent.act(obs), -1, 1).astype(np.float32)
        elif policy in CONSTANT:
            actions = CONSTANT[policy][np.arange(B) % len(CONSTANT[policy])]
        else:
            actions = rng.uniform(-1.0, 1.0, (B, 6)).astype(np.float32)
        step = venv.step(actions)
        obs, reward, terminated, truncated, info = step
        restarted, resets = step_singles(venv, singles, actions, step, ended, ends, ("wMc", "cMo", "depths", "q"),
                                         ("features", "reference", "visible", "phase"))
        _check_resets(venv, obs, info, restarted, resets)
        ended = terminated | truncated
        if agent and "assumed_camera" in info:
            agent.reset(obs, info)
    return ends


@pytest.mark.parametrize("env_id", ARM_IDS)
def test_planned_ibvs_on_the_arm_batch_is_the_single_env(env_id):
    ends = run_lockstep(env_id, {"plan_duration": 2.0}, B=3, n_steps=320, policy="planned", seed=11)
    assert ends["success"] >= 2, ends


@pytest.mark.parametrize("env_id", ARM_IDS)
def test_random_twists_on_the_arm_batch_are_the_single_env(env_id):
    """Large random twists over many short episodes: collisions, lost features, time limits."""
    ends = run_lockstep(env_id, {"time_limit": 0.5}, B=8, n_steps=150, policy="random", seed=2)
    assert sum(ends.values()) >= 16, ends


@pytest.mark.parametrize("env_id", ARM_IDS)
def test_joint_limit_and_singularity_episodes_are_the_single_env(env_id):
    ends = run_lockstep(env_id, {"allow_feature_loss": True}, B=4, n_steps=270, policy="limits", seed=1)
    assert ends["joint_limit"] >= 1 and ends["singularity"] >= 2, ends


@pytest.mark.parametrize("env_id", ARM_IDS)
def test_collision_episodes_are_the_single_env(env_id):
    ends = run_lockstep(env_id, {"allow_feature_loss": True, "min_depth": 0.01}, B=3, n_steps=200, policy="contact",
                        seed=1)
    assert ends["collision"] >= 1, ends


@pytest.mark.parametrize("env_id", ARM_IDS)
def test_arm_v2_ids_pass_gymnasium_check_env_and_run_through_make_vec_and_sb3(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()
    venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point")
    assert type(venv.unwrapped).__name__ == "VisualServoVectorEnv"
    sb3 = vs_env.make_sb3_vec_env(env_id, 2, seed=0)
    obs = sb3.reset()
    assert obs["features"].shape == (2, venv.single_observation_space["features"].shape[0])
    sb3.step_async(np.zeros((2, 6), np.float32))
    assert sb3.step_wait()[0]["features"].shape == obs["features"].shape


def test_dynamic_control_and_pybullet_arms_are_refused_by_the_vector_env():
    with pytest.raises(ValueError, match="single env only"):
        gym.make_vec("vs_env/EyeInHand-v2", num_envs=2, vectorization_mode="vector_entry_point", control="dynamic")
    with pytest.raises(ValueError, match="arm_model='numpy'"):
        gym.make_vec("vs_env/EyeInHand-v2", num_envs=2, vectorization_mode="vector_entry_point", arm_model="pybullet")


def test_the_single_v2_arm_uses_the_capsule_model_also_with_dynamic_control():
    """-v2's dynamic arm (PyBullet's motors) is checked by the same capsules as the batch (oracle: ArmModel)."""
    from vs_env.sim.arm_model import ArmModel

    env = gym.make("vs_env/EyeInHand-v2", control="dynamic").unwrapped
    env.reset(seed=0)
    model = ArmModel("xarm6", wMo=env.wMo)
    q = env.robot.q[None] + np.array([[0.0, 1.2, 0.0, 0.0, 0.0, 0.0]])
    assert env.robot.collides(q)[0] == model.collides(q)[0]
    assert env.robot.collides() == bool(model.collides(env.robot.q[None])[0])


def test_the_single_v2_arm_pickles_and_draws_its_pybullet_body_at_the_model_joints():
    """Pickling continues the episode bit for bit; a rendered frame poses the PyBullet body at the model's joints,
    where PyBullet's own forward kinematics (the oracle) gives the model's camera pose back."""
    import pickle

    env = gym.make("vs_env/EyeInHand-v2", render_mode="rgb_array").unwrapped
    env.reset(seed=4)
    a = np.full(6, 0.2, np.float32)
    for _ in range(5):
        env.step(a)
    twin = pickle.loads(pickle.dumps(env))
    for _ in range(5):
        (o1, r1, *_), (o2, r2, *_) = env.step(a), twin.step(a)
        np.testing.assert_array_equal(o1["features"], o2["features"])
        assert r1 == r2
    assert env.render().shape == (env.camera.height, 2 * env.camera.width, 3)
    np.testing.assert_allclose(env.robot.body.wMc, env.robot.wMc, rtol=0, atol=1e-12)
