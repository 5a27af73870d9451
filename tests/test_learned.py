"""Learned policies: vs-train end to end, the agent against the training wrapper, residual composition, errors.

Oracles: the planned-ibvs agent itself (a zero residual must reproduce it), the
training wrapper (the agent must act exactly as the policy did in training),
an env at half the resolution (the policy input is image-relative), SB3's
``check_env`` and ``evaluate_policy``.
"""

from __future__ import annotations

import json
import warnings
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import vs_env  # noqa: F401
from controllers import make_controller
from controllers.learning.agent import META_MEMBER, LearnedAgent, read_policy_meta, write_policy_meta
from controllers.learning.policy_input import policy_size, policy_vector
from controllers.learning.residual import PlannerParts, compose_action
from controllers.learning.training_env import ServoPolicyEnv
from vs_env.envs.randomizer import ScenarioRandomizer

FREE = "vs_env/FreeCamera-v0"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A few thousand steps of vs-train (residual PPO, SubprocVecEnv with 2 envs, evaluations on the default suite)."""
    from benchmarks.train import main

    out = tmp_path_factory.mktemp("train")
    # 64 decisions per env and rollout: two PPO updates (at 1280 and 2560 env steps) within 3000 steps.
    argv = ["--env", FREE, "--residual", "--steps", "3000", "--n-envs", "2", "--n-steps", "64", "--seed", "3",
            "--eval-every", "1500", "--eval-episodes", "2", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    return out, argv


def test_vs_train_writes_a_policy_that_loads_with_its_record(trained):
    out, argv = trained
    meta = json.loads((out / "train_meta.json").read_text())
    assert meta["command"] == "vs-train " + " ".join(argv)
    assert meta["seed"] == 3 and 3000 <= meta["steps"] < 3020 and meta["wall_time_s"] > 0
    assert meta["decisions"] >= 256  # at least two rollouts of 2 x 64 decisions, so two PPO updates
    assert {"stable_baselines3", "torch", "gymnasium", "numpy", "pybullet"} <= set(meta["versions"])
    rows = (out / "eval.csv").read_text().splitlines()
    assert rows[0].startswith("steps,wall_s,train_wall_s,episodes,success_rate")
    steps = [int(r.split(",")[0]) for r in rows[1:]]
    assert steps[0] == 0 and 1500 <= steps[1] < 1520 and steps[2] == meta["steps"] and len(steps) == 3
    assert (out / "learning_curve.png").stat().st_size > 0
    agent = LearnedAgent(out / "policy.zip")
    assert agent.meta["residual"] == "gain" and agent.meta["preprocessing"] == "image-relative-v2"
    env = gym.make(FREE)
    obs, info = env.reset(seed=1)
    agent.reset(obs, info)
    a = agent.act(obs)
    assert a.shape == (6,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1.0)
    env.close()


def test_the_agent_acts_exactly_as_the_policy_did_in_the_training_wrapper(trained):
    """Same episode twice: SB3 model on ServoPolicyEnv, LearnedAgent on the raw env -> bit-identical features."""
    out, _ = trained
    agent = LearnedAgent(out / "policy.zip")
    k = agent.meta["decision_every"]
    assert k == 10
    opts = {"rotation_deg": 120.0, "translation": 0.05, "calibration_error": 0.2}
    wrapped = ServoPolicyEnv(gym.make(FREE), residual="gain", residual_bound=agent.residual_bound, decision_every=k,
                             preprocessing=agent.meta["preprocessing"])
    vec, _ = wrapped.reset(seed=5, options=opts)
    raw = gym.make(FREE)
    obs, info = raw.reset(seed=5, options=opts)
    agent.reset(obs, info)
    done, steps = False, 0
    for _ in range(30):
        r, _ = agent.model.predict(vec, deterministic=True)
        vec, _, term_w, trunc_w, info_w = wrapped.step(r)
        for _ in range(info_w["env_steps"]):
            obs, _, term, trunc, info = raw.step(agent.act(obs))
            steps += 1
        np.testing.assert_array_equal(wrapped.unwrapped.current_features, raw.unwrapped.current_features)
        assert (term_w, trunc_w) == (term, trunc)
        if term or trunc:
            done = True
            break
    assert done or steps == 300
    wrapped.close()
    raw.close()


def test_zero_residual_is_planned_ibvs():
    """compose_action(r = 0) in both modes against the planned-ibvs agent along a miscalibrated episode."""
    env = gym.make(FREE)
    obs, info = env.reset(seed=2, options={"rotation_deg": 100.0, "translation": 0.1, "depth_error": 2.0})
    base = make_controller("planned-ibvs")
    base.reset(obs, info)
    parts = PlannerParts()
    ctx = parts.context(info)
    for k in range(300):
        expected = base.act(obs)
        one = {key: np.asarray(v, float) for key, v in obs.items()}
        T_ff, T_fb = parts.twists(ctx, one)
        for mode, n in (("gain", 2), ("additive", 6)):
            a = compose_action(np.zeros(n), 2.0, mode, T_ff, T_fb, action_scale=ctx.action_scale)
            np.testing.assert_allclose(a, expected, rtol=0, atol=1e-6)
        obs, _, term, trunc, _ = env.step(expected)
        if term or trunc:
            break
    assert k > 100
    env.close()


def test_gain_residual_keeps_the_goal_and_is_bounded():
    """With a zero feedback twist (s = s*(t)) any gain output leaves the feed-forward; else T_fb is scaled by 2^(b r)."""
    rng = np.random.default_rng(0)
    scale = np.array([0.25] * 3 + [1.5] * 3)
    for _ in range(50):
        r = rng.uniform(-3, 3, 2)
        T_ff = rng.normal(0, 0.01, 6)
        np.testing.assert_array_equal(compose_action(r, 2.0, "gain", T_ff, np.zeros(6), action_scale=scale),
                                      (T_ff / scale).astype(np.float32))
        T_fb = rng.normal(0, 0.01, 6)
        a = compose_action(r, 2.0, "gain", T_ff, T_fb, action_scale=scale)
        k = np.exp2(2.0 * np.clip(r, -1, 1))
        np.testing.assert_allclose(a * scale, T_ff + np.concatenate([k[0] * T_fb[:3], k[1] * T_fb[3:]]), atol=1e-7)
        r6 = rng.uniform(-3, 3, 6)
        assert np.all(np.abs(compose_action(r6, 0.3, "additive", np.zeros(6), np.zeros(6), action_scale=scale)) <= 0.3 + 1e-7)


def test_policy_input_does_not_depend_on_the_image_size():
    """The same camera poses at 640x480 and 320x240 (same field of view) give the same policy vector."""
    big, small = gym.make(FREE), gym.make(FREE, width=320, height=240)
    obs_b, info_b = big.reset(seed=4, options={"rotation_deg": 90.0, "translation": 0.05})
    gt = info_b["ground_truth"]
    obs_s, info_s = small.reset(seed=4, options={"cdMo": gt["cdMo"], "cMo": gt["cMo"]})
    for _ in range(40):
        vb = policy_vector(obs_b, 640, 480, 4.0)
        vs = policy_vector(obs_s, 320, 240, 4.0)
        assert vb.shape == (policy_size(4, False),)
        np.testing.assert_allclose(vs, vb, atol=2e-4)
        a = np.array([0.1, -0.05, 0.02, 0.1, 0.05, 0.2], np.float32)
        obs_b = big.step(a)[0]
        obs_s = small.step(a)[0]
    big.close()
    small.close()


def test_training_env_passes_gymnasium_check_env_and_randomizer_is_seeded():
    # gymnasium's checker: SB3's takes the env's compute_reward for a GoalEnv's, which the flat wrapper is not.
    from gymnasium.utils.env_checker import check_env

    env = ServoPolicyEnv(ScenarioRandomizer(gym.make(FREE)), residual="gain")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # The one expected warning: the checker is given a wrapper, which is the point here.
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
        check_env(env, skip_render_check=True)
    a = ScenarioRandomizer(gym.make(FREE))
    b = ScenarioRandomizer(gym.make(FREE))
    for seed in (0, 1, 7):
        oa, ia = a.reset(seed=seed)
        ob, ib = b.reset(seed=seed)
        np.testing.assert_array_equal(oa["features"], ob["features"])
        np.testing.assert_array_equal(ia["ground_truth"]["cMo"], ib["ground_truth"]["cMo"])
    env.close()
    a.close()
    b.close()


def test_batched_predict_with_an_attached_vec_env_matches_single_envs(trained):
    """SB3 evaluate_policy on a 2-env DummyVecEnv; the batch action equals each env's own action."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    out, _ = trained
    agent = LearnedAgent(out / "policy.zip")
    from stable_baselines3.common.monitor import Monitor

    vec = DummyVecEnv([lambda: Monitor(gym.make(FREE, max_episode_steps=60))] * 2)
    vec.seed(11)
    rewards, lengths = evaluate_policy(agent.attach(vec), vec, n_eval_episodes=2, return_episode_rewards=True)
    assert len(rewards) == 2 and all(np.isfinite(rewards)) and all(n == 60 for n in lengths)
    singles = [gym.make(FREE) for _ in range(2)]
    obs, infos = zip(*(e.reset(seed=20 + i) for i, e in enumerate(singles)))
    batch = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
    agent.reset(batch, list(infos))
    solo = [LearnedAgent(out / "policy.zip") for _ in range(2)]
    for s, o, i in zip(solo, obs, infos):
        s.reset(o, i)
    np.testing.assert_array_equal(agent.act(batch), np.stack([s.act(o) for s, o in zip(solo, obs)]))
    vec.close()


def test_agent_never_needs_the_ground_truth(trained):
    out, _ = trained
    env = gym.make(FREE)
    obs, info = env.reset(seed=8)
    a, b = LearnedAgent(out / "policy.zip"), LearnedAgent(out / "policy.zip")
    a.reset(obs, info)
    b.reset(obs, {k: v for k, v in info.items() if k != "ground_truth"})
    for _ in range(20):
        act = a.act(obs)
        np.testing.assert_array_equal(act, b.act(obs))
        obs = env.step(act)[0]
    env.close()


def test_bad_policy_files_are_refused_clearly(tmp_path, trained):
    out, _ = trained
    with pytest.raises(ValueError, match="no such file"):
        LearnedAgent(tmp_path / "missing.zip")
    (tmp_path / "junk.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="not a stable-baselines3 policy zip"):
        LearnedAgent(tmp_path / "junk.zip")
    bad = tmp_path / "bad.zip"
    bad.write_bytes((out / "policy.zip").read_bytes())
    write_policy_meta(bad, {"algo": "DQN", "preprocessing": "image-relative-v1"})
    with pytest.raises(ValueError, match="supported: PPO, SAC"):
        read_policy_meta(str(bad))
    write_policy_meta(bad, {"algo": "PPO", "preprocessing": "image-relative-v1", "residual": "gain", "residual_bound": -1})
    with pytest.raises(ValueError, match="residual_bound"):
        LearnedAgent(bad)
    # A gain-residual policy (2 outputs) described as additive (6): refused, not silently misread.
    write_policy_meta(bad, {"algo": "PPO", "preprocessing": "image-relative-v1", "residual": "additive", "residual_bound": 0.3})
    with pytest.raises(ValueError, match=r"needs \(6,\)"):
        LearnedAgent(bad)
    with zipfile.ZipFile(bad) as z:
        assert z.namelist().count(META_MEMBER) == 1
    agent = LearnedAgent(out / "policy.zip")
    env = gym.make(FREE)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="reset"):
        agent.act(obs)
    env.close()


def test_vs_train_rejects_bad_arguments(tmp_path):
    from benchmarks.train import main

    for args, needle in ((["--algo", "dqn"], "valid choices: ppo, sac"), (["--env", "CartPole-v1"], "unknown env"),
                         (["--residual", "multiply"], "unknown residual mode"), (["--reward", "x"], "tracking, goal"),
                         (["--net-arch", "a,b"], "--net-arch")):
        with pytest.raises(SystemExit) as exc:
            main(args + ["--out", str(tmp_path)])
        assert exc.value.code == 2


def test_plain_sb3_zip_on_the_dict_observation_loads(tmp_path):
    """A policy trained by SB3 directly on the env's Dict observation (no description member) still acts."""
    from stable_baselines3 import PPO

    env = gym.make(FREE, max_episode_steps=50)
    model = PPO("MultiInputPolicy", env, n_steps=64, batch_size=64, n_epochs=1, policy_kwargs={"net_arch": [16]},
                seed=0, device="cpu")
    path = tmp_path / "plain.zip"
    model.save(path)
    agent = LearnedAgent(path)
    assert agent.meta == {"algo": "PPO", "preprocessing": "none", "residual": None, "decision_every": 1,
                          "action": "twist"}
    obs, info = env.reset(seed=0)
    agent.reset(obs, info)
    a = agent.act(obs)
    np.testing.assert_array_equal(a, np.clip(model.predict(obs, deterministic=True)[0], -1, 1))
    env.close()


def test_the_algorithm_of_a_plain_zip_is_detected(tmp_path):
    """A plain SB3 SAC zip is loaded as SAC (read from its policy_class), and acts as its own predict does."""
    from stable_baselines3 import SAC

    env = gym.make(FREE, max_episode_steps=50)
    model = SAC("MultiInputPolicy", env, buffer_size=100, policy_kwargs={"net_arch": [16]}, seed=0, device="cpu")
    path = tmp_path / "sac.zip"
    model.save(path)
    agent = LearnedAgent(path)
    assert agent.meta["algo"] == "SAC" and type(agent.model) is SAC
    obs, info = env.reset(seed=0)
    agent.reset(obs, info)
    np.testing.assert_array_equal(agent.act(obs), np.clip(model.predict(obs, deterministic=True)[0], -1, 1))
    env.close()
