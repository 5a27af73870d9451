"""Learning on the eye-in-hand arm (``EyeInHand-v2``, the numpy arm model, batched by the native vector env).

Oracles: the reward's definition (:mod:`vs_env.envs.task`: ``k (e_prev - e) - failure_penalty`` at a
failure) recomputed by hand from the raw observations of arm episodes that end at a joint limit and a
singularity; the single training env (:class:`ServoPolicyEnv` over :class:`ScenarioRandomizer`, reset with
``seed + b``) for every arm sub-env's first episode of :class:`VectorPolicyEnv`; and ``vs-bench`` on the arm,
which must give the trained policy the same episodes as the in-training evaluation.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from training_checks import assert_bench_matches_training_eval

import vs_env  # noqa: F401
from benchmarks.run.suites import get_suite
from controllers import make_controller
from controllers.learning.training_env import ServoPolicyEnv
from controllers.learning.vector_training_env import VectorPolicyEnv
from vs_env.envs.randomizer import ScenarioRandomizer

ARM = "vs_env/EyeInHand-v2"
RANDOMIZE = {"max_rotation_deg": 180.0}
INPUT_ATOL = 1e-4 / 12.8  # as tests/test_vector_training.py: float32 features over the finest input scale


def _goal_error(obs) -> float:
    """``e(s, s*(1)) = mean_i |s_i - g_i|`` (px), written out from the definition."""
    d = np.asarray(obs["achieved_goal"], np.float64).reshape(-1, 2) - np.asarray(obs["desired"], np.float64).reshape(-1, 2)
    return float(np.mean(np.hypot(d[:, 0], d[:, 1])))


# arm@v2 episodes (general 100 deg + 0.1 m) whose plans leave the arm's joint space: planned-ibvs ends them at a
# joint limit (episode 9) and at a singularity (episode 24) on the numpy arm of -v2.
@pytest.mark.parametrize("index, ending", [(9, "joint_limit"), (24, "singularity")])
def test_arm_failures_cost_the_failure_penalty_in_the_v2_reward(index, ending):
    ep = get_suite("arm@v2").episodes(index + 1)[index]
    env = gym.make(ARM, time_limit=10.0)
    cfg = env.unwrapped.config
    agent = make_controller("planned-ibvs")
    obs, info = env.reset(seed=ep.seed, options=ep.options)
    agent.reset(obs, info)
    e_prev = _goal_error(obs)
    for _ in range(1000):
        obs, reward, term, trunc, info = env.step(agent.act(obs))
        e = _goal_error(obs)
        penalty = cfg.failure_penalty if term and info["termination"] != "success" else 0.0
        # float32 features of ~300 px: the shaped term to 1e-4 px times k
        assert reward == pytest.approx(cfg.reward_scale * (e_prev - e) - penalty, rel=0, abs=1e-4 * cfg.reward_scale)
        e_prev = e
        if term or trunc:
            break
    assert term and info["termination"] == ending
    assert cfg.failure_penalty > 0 and cfg.reward == "progress"
    env.close()


def test_every_arm_sub_envs_first_episode_is_the_single_training_envs():
    B, seed = 4, 3
    kw = dict(decision_every=10, residual="gain", residual_bound=2.0)
    short = {"time_limit": 2.0}  # 200-step episodes: every first episode ends within 20 decisions
    venv = VectorPolicyEnv(ARM, B, env_kwargs=short, randomize=RANDOMIZE, **kw)
    venv.seed(seed)
    X = venv.reset()
    singles = []
    for b in range(B):
        env = ServoPolicyEnv(ScenarioRandomizer(gym.make(ARM, **short), **RANDOMIZE), **kw)
        singles.append(env)
        np.testing.assert_allclose(X[b], env.reset(seed=seed + b)[0], rtol=0, atol=INPUT_ATOL)
    rng = np.random.default_rng(0)
    live = np.ones(B, bool)
    endings = []
    for _ in range(20):
        r = rng.uniform(-1.0, 1.0, (B, 2)).astype(np.float32)
        venv.step_async(r)
        X, rew, done, infos = venv.step_wait()
        for b in np.flatnonzero(live):
            x, reward, term, trunc, info = singles[b].step(r[b])
            assert infos[b]["env_steps"] == info["env_steps"] and bool(done[b]) == (term or trunc)
            assert rew[b] == pytest.approx(reward, rel=0, abs=1e-4)
            np.testing.assert_allclose(infos[b]["terminal_observation"] if done[b] else X[b], x, rtol=0, atol=INPUT_ATOL)
            if done[b]:
                assert infos[b]["termination"] == info["termination"]
                endings.append(info["termination"])
                live[b] = False
        if not live.any():
            break
    assert not live.any() and len(endings) == B
    venv.close()
    for env in singles:
        env.close()


def test_vs_train_vector_on_the_arm_evaluates_on_the_arm_and_the_policy_runs_in_vs_bench(tmp_path):
    from benchmarks.cli import bench_main
    from benchmarks.train import main

    out = tmp_path / "train"
    argv = ["--env", ARM, "--residual", "--vector", "8", "--n-steps", "16", "--batch-size", "64", "--steps", "3000",
            "--seed", "0", "--eval-episodes", "2", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    meta = json.loads((out / "train_meta.json").read_text())
    assert meta["env_id"] == ARM and meta["vector"] and meta["residual"] == "gain"
    assert meta["env_steps"] >= 3000 and meta["budget"]["env_steps"] == 3000 and meta["git_commit"]
    assert meta["eval_suite"] == {"suite": "arm", "env_id": ARM}
    bench = tmp_path / "bench"
    assert bench_main(["--suite", get_suite("arm").key, "--env", ARM, "--controllers", f"arm={out / 'policy.zip'}",
                       "--episodes", "2", "--backend", "serial", "--no-figures", "--quiet", "--out", str(bench)]) == 0
    assert_bench_matches_training_eval(meta, bench, episodes=2)
