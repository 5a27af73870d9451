"""Training on the native vector env: VectorPolicyEnv against the single training env, and the error-scaled action.

Oracles: the single training env (:class:`ServoPolicyEnv` over :class:`ScenarioRandomizer`,
reset with ``seed + b``) for every sub-env's first episode; :func:`policy_vector` for every row
of :func:`policy_matrix`; a second VectorPolicyEnv with the same seed (determinism); SB3's PPO
and SAC, which must accept the VecEnv; the LearnedAgent on the raw env, which must act as the
policy did in training.
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

import vs_env  # noqa: F401
from controllers.learning.actions import ERROR_SCALE_PX, error_gain, scale_action
from controllers.learning.agent import LearnedAgent
from controllers.learning.policy_input import E_FLOOR, LATEST, goal_rms_px, policy_matrix, policy_space, policy_vector
from controllers.learning.training_env import ServoPolicyEnv
from controllers.learning.vector_training_env import VectorPolicyEnv
from vs_env.envs.randomizer import ScenarioRandomizer

V1 = "vs_env/FreeCamera-v1"
RANDOMIZE = {"max_rotation_deg": 150.0}
# Float32 observations: the vector env's agree with the single env's to 1e-4 px (vs_env.envs.vector_env);
# the inputs divide pixels by TRACK_SCALE S = 12.8 px at the finest, and the goal direction by e_rms.
INPUT_ATOL = 1e-4 / 12.8


def _single(b_seed, **kw):
    env = ServoPolicyEnv(ScenarioRandomizer(gym.make(V1), **RANDOMIZE), **kw)
    return env, env.reset(seed=b_seed)[0]


@pytest.mark.parametrize("kw", [
    dict(decision_every=10, preprocessing=LATEST, action="error-scaled"),
    dict(decision_every=10, residual="gain", residual_bound=2.0),
    dict(decision_every=3, preprocessing="image-relative-v1"),
    dict(decision_every=10, preprocessing=LATEST, action="error-scaled", shaping="log", shaping_scale=2.0),
], ids=["error-scaled-v2", "residual-gain", "twist-v1", "log-shaping"])
def test_every_sub_envs_first_episode_is_the_single_training_envs(kw):
    B, seed = 4, 11
    venv = VectorPolicyEnv(V1, B, randomize=RANDOMIZE, **kw)
    venv.seed(seed)
    X = venv.reset()
    singles = [_single(seed + b, **kw) for b in range(B)]
    for b, (_, x) in enumerate(singles):
        assert X[b].shape == x.shape and X[b].dtype == np.float32
        np.testing.assert_allclose(X[b], x, rtol=0, atol=INPUT_ATOL)
    rng = np.random.default_rng(0)
    live = np.ones(B, bool)
    compared = 0
    for _ in range(25):
        r = rng.uniform(-0.4, 0.4, (B, venv.action_space.shape[0])).astype(np.float32)
        venv.step_async(r)
        X, rew, done, infos = venv.step_wait()
        for b in np.flatnonzero(live):
            env, _ = singles[b]
            x, reward, term, trunc, info = env.step(r[b])
            assert infos[b]["env_steps"] == info["env_steps"]
            assert bool(done[b]) == (term or trunc)
            # Rewards are px differences times 0.1 summed over a decision: float32 rounding of ~300 px features.
            assert rew[b] == pytest.approx(reward, rel=0, abs=1e-4)
            got = infos[b]["terminal_observation"] if done[b] else X[b]
            np.testing.assert_allclose(got, x, rtol=0, atol=INPUT_ATOL)
            if done[b]:
                assert infos[b]["termination"] == info["termination"]
                assert infos[b]["TimeLimit.truncated"] == (trunc and not term)
                live[b] = False
            compared += 1
        if not live.any():
            break
    assert compared >= 25  # at least a few decisions per sub-env were compared
    venv.close()


def test_same_seed_same_training_stream_and_ended_episodes_restart():
    def stream():
        venv = VectorPolicyEnv(V1, 8, decision_every=10, preprocessing=LATEST, action="error-scaled", randomize=RANDOMIZE,
                               env_kwargs={"max_episode_steps": 60})
        venv.seed(3)
        out = [venv.reset()]
        rng = np.random.default_rng(1)
        ends = 0
        for _ in range(14):  # 60-step episodes, 10 steps a decision: every sub-env restarts at least twice
            venv.step_async(rng.uniform(-1, 1, (8, 6)))
            X, rew, done, infos = venv.step_wait()
            out += [X, rew, done]
            ends += int(done.sum())
            for b in np.flatnonzero(done):
                assert venv.reset_infos[b]["d_star_hat"] > 0  # the new episode's assumed values
        venv.close()
        return out, ends

    a, ends = stream()
    b, _ = stream()
    assert ends >= 16
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_policy_matrix_rows_are_policy_vector():
    venv = gym.make_vec(V1, num_envs=5, vectorization_mode="vector_entry_point")
    obs, info = venv.reset(seed=2, options={"rotation_deg": 90.0, "calibration_error": 0.3})
    W = np.array([c.width for c in info["assumed_camera"]])
    H = np.array([c.height for c in info["assumed_camera"]])
    T = np.asarray(info["plan_duration"], float)
    extra = np.random.default_rng(0).normal(size=(5, 12))
    for prep in ("image-relative-v1", LATEST):
        for ex in (None, extra):
            M = policy_matrix(obs, W, H, T, ex, prep)
            assert M.shape[1] == policy_space(4, ex is not None, prep).shape[0]
            for b in range(5):
                one = {k: v[b] for k, v in obs.items()}
                np.testing.assert_array_equal(M[b], policy_vector(one, W[b], H[b], T[b], None if ex is None else ex[b], prep))
                assert policy_space(4, ex is not None, prep).contains(M[b])
    venv.close()


def test_goal_direction_block_is_scale_free_and_the_error_scaled_action_vanishes_at_the_goal():
    rng = np.random.default_rng(5)
    des = rng.uniform(100, 500, (3, 8))
    e = rng.normal(size=(3, 8))
    obs = lambda s: {"features": s, "reference": s, "reference_velocity": 0 * s, "desired": des,  # noqa: E731
                     "reference_depth": np.full((3, 4), 0.5), "phase": np.ones((3, 1)), "visible": np.ones((3, 4))}
    n = 8  # the goal direction block of the v2 layout: after the 10N + 1 entries of v1
    far = policy_matrix(obs(des + 100.0 * e), 640, 480, 4.0, None, LATEST)[:, 41:41 + n]
    near = policy_matrix(obs(des + 0.5 * e), 640, 480, 4.0, None, LATEST)[:, 41:41 + n]
    np.testing.assert_allclose(far, near, rtol=0, atol=4 * np.finfo(np.float32).eps * np.abs(far).max())
    # e_rms from its definition; the gain is e_rms / ERROR_SCALE_PX below the scale, 1 above.
    s = des + 0.5 * e
    rms = np.sqrt(((s - des) ** 2).reshape(3, 4, 2).sum(axis=2).mean(axis=1))
    np.testing.assert_allclose(goal_rms_px(s, des), rms, rtol=1e-14)
    np.testing.assert_allclose(error_gain(s, des), rms / ERROR_SCALE_PX, rtol=1e-14)
    assert np.all(error_gain(des + 100.0 * e, des) == 1.0)
    r = np.ones((3, 6))
    np.testing.assert_array_equal(scale_action(r, des, des), np.zeros((3, 6), np.float32))
    assert np.all(np.isfinite(policy_matrix(obs(des.copy()), 640, 480, 4.0, None, LATEST)))  # e_rms = 0 -> E_FLOOR
    assert E_FLOOR < 1e-2


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="native vector env"):
        VectorPolicyEnv("vs_env/Xarm6-v1", 2)
    with pytest.raises(ValueError, match="acting alone"):
        VectorPolicyEnv(V1, 2, residual="gain", action="error-scaled")
    with pytest.raises(ValueError, match="preprocessing"):
        VectorPolicyEnv(V1, 2, preprocessing="image-relative-v9")
    with pytest.raises(ValueError, match="probability"):
        VectorPolicyEnv(V1, 2, randomize={"p_roll": 2.0})
    venv = VectorPolicyEnv(V1, 2, action="error-scaled", preprocessing=LATEST)
    venv.reset()
    with pytest.raises(ValueError, match="NaN"):
        venv.step_async(np.full((2, 6), np.nan))
    venv.close()


@pytest.fixture(scope="module")
def vector_trained(tmp_path_factory):
    from benchmarks.train import main

    out = tmp_path_factory.mktemp("vtrain")
    argv = ["--algo", "ppo", "--vector", "8", "--n-steps", "16", "--steps", "3000", "--seed", "1",
            "--eval-episodes", "2", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    return out


def test_vs_train_vector_writes_an_error_scaled_policy_that_acts_as_in_training(vector_trained):
    import json

    meta = json.loads((vector_trained / "train_meta.json").read_text())
    assert meta["vector"] and meta["n_envs"] == 8 and meta["action"] == "error-scaled" and meta["preprocessing"] == LATEST
    assert 3000 <= meta["steps"] < 3000 + 8 * 10
    agent = LearnedAgent(vector_trained / "policy.zip")
    assert agent.meta["action"] == "error-scaled" and agent.meta["decision_every"] == 10
    opts = {"rotation_deg": 60.0, "translation": 0.05}
    wrapped = ServoPolicyEnv(gym.make(V1), decision_every=10, preprocessing=LATEST, action="error-scaled")
    vec, _ = wrapped.reset(seed=4, options=opts)
    raw = gym.make(V1)
    obs, info = raw.reset(seed=4, options=opts)
    agent.reset(obs, info)
    for _ in range(20):
        r, _ = agent.model.predict(vec, deterministic=True)
        vec, _, term_w, trunc_w, info_w = wrapped.step(r)
        for _ in range(info_w["env_steps"]):
            obs, _, term, trunc, info = raw.step(agent.act(obs))
        np.testing.assert_array_equal(wrapped.unwrapped.current_features, raw.unwrapped.current_features)
        assert (term_w, trunc_w) == (term, trunc)
        if term or trunc:
            break
    wrapped.close()
    raw.close()


def test_sac_learns_on_the_vector_env_without_errors(tmp_path):
    from stable_baselines3 import SAC

    venv = VectorPolicyEnv(V1, 4, decision_every=10, preprocessing=LATEST, action="error-scaled", randomize=RANDOMIZE)
    model = SAC("MlpPolicy", venv, learning_starts=50, batch_size=32, seed=0, device="cpu", gradient_steps=2)
    model.learn(200)
    assert model.num_timesteps >= 200 and model.replay_buffer.size() > 0
    assert np.all(np.isfinite(model.replay_buffer.observations[: model.replay_buffer.size()]))
    venv.close()


def test_expert_outputs_drive_the_env_as_planned_ibvs_does():
    """Oracle: the planned-ibvs agent on the single env, same scenario, same seed."""
    from controllers import make_controller

    opts = {"rotation_deg": 100.0, "translation": 0.1, "calibration_error": 0.3}
    for action, atol in (("twist", 0.0), ("error-scaled", 1e-3)):
        venv = VectorPolicyEnv(V1, 2, decision_every=1, preprocessing=LATEST, action=action, expert=True)
        venv.seed(7)
        venv.reset()
        # the same scenario in both sub-envs, from reset options
        venv._rngs = [None, None]
        venv.venv.reset(seed=[7, 8], options=opts)
        obs, info = venv.venv.reset(seed=[7, 8], options=opts)
        venv._take_infos(info, np.ones(2, bool))
        venv._obs = obs
        venv._update_twists()
        single = gym.make(V1)
        o, inf = single.reset(seed=7, options=opts)
        agent = make_controller("planned-ibvs")
        agent.reset(o, inf)
        for _ in range(150):
            venv.step_async(venv.expert_outputs())
            _, _, done, _ = venv.step_wait()
            o, _, term, trunc, _ = single.step(agent.act(o))
            # The float32 round trip a* -> a*/g -> g(a*/g) moves the twist by ~1e-7: the paths part by ~1e-4 px.
            np.testing.assert_allclose(venv._obs["features"][0], o["features"], rtol=0, atol=atol)
            assert not done[0] and not (term or trunc)
        venv.close()
        single.close()


def test_dagger_fits_planned_ibvs_labels_and_aggregates_the_learners_states():
    from stable_baselines3 import PPO

    from controllers.learning.imitation import dagger

    def make():
        venv = VectorPolicyEnv(V1, 16, decision_every=10, preprocessing=LATEST, action="error-scaled",
                               randomize=RANDOMIZE, expert=True)
        venv.seed(0)
        return venv, PPO("MlpPolicy", venv, n_steps=16, seed=0, device="cpu", policy_kwargs={"net_arch": [64, 64]})

    seen = []

    venv, model = make()
    original = venv.expert_outputs

    def labelled():
        y = original()
        seen.append((venv._inputs(venv._obs), y))
        return y

    venv.expert_outputs = labelled
    _, untrained = make()
    hist = dagger(model, venv, rounds=1, decisions=30, epochs=40, batch_size=128, lr=1e-3, seed=0)
    assert [h["samples"] for h in hist] == [16 * 30, 2 * 16 * 30]
    X = np.concatenate([x for x, _ in seen])
    Y = np.concatenate([y for _, y in seen])
    # Oracle: the same network untrained, on the same (input, planned-ibvs label) pairs.
    err = lambda m: float(np.mean((m.predict(X, deterministic=True)[0] - Y) ** 2))  # noqa: E731
    assert np.isfinite(hist[-1]["loss"]) and err(model) < 0.5 * err(untrained)
    venv.close()


def test_log_shaping_telescopes_to_the_log_error_ratio_of_the_episode():
    """Oracle: the env's own rewards (shaping off) and the goal errors it reports at both ends of the episode."""
    from controllers.learning.shaping import LOG_EPS_PX

    opts = {"rotation_deg": 60.0, "translation": 0.05}
    plain = ServoPolicyEnv(gym.make(V1), decision_every=10, preprocessing=LATEST, action="error-scaled")
    shaped = ServoPolicyEnv(gym.make(V1), decision_every=10, preprocessing=LATEST, action="error-scaled",
                            shaping="log", shaping_scale=1.5)
    plain.reset(seed=3, options=opts)
    shaped.reset(seed=3, options=opts)
    mean_err = lambda env: float(np.mean(np.linalg.norm(  # noqa: E731
        np.float64(env._obs["features"]).reshape(-1, 2) - np.float64(env._obs["desired"]).reshape(-1, 2), axis=1)))
    e0 = mean_err(shaped)
    diff = 0.0
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = rng.uniform(-0.5, 0.5, 6).astype(np.float32)
        _, rp, tp, up, _ = plain.step(r)
        _, rs, ts, us, _ = shaped.step(r)
        diff += rs - rp
        assert (tp, up) == (ts, us)
        if tp or up:
            break
    expected = 1.5 * np.log((e0 + LOG_EPS_PX) / (mean_err(shaped) + LOG_EPS_PX))
    assert diff == pytest.approx(expected, rel=1e-9, abs=1e-9)
    with pytest.raises(ValueError, match="shaping"):
        ServoPolicyEnv(gym.make(V1), shaping="exp")


def test_learning_report_scores_every_seed_as_the_runner_does(vector_trained, tmp_path):
    """Oracle: the benchmark runner on the same policy and episodes, called directly."""
    import json
    import shutil

    from benchmarks.report import learning as learning_report
    from benchmarks.run.agents import ControllerSpec
    from benchmarks.run.runner import run_benchmark
    from benchmarks.report.stats import iqm
    from benchmarks.run.suites import get_suite

    for seed in (0, 1):
        shutil.copytree(vector_trained, tmp_path / f"ppo_s{seed}", ignore=shutil.ignore_patterns("eval", "checkpoints"))
    assert learning_report.main(["--runs", str(tmp_path), "--episodes", "2", "--backend", "serial"]) == 0
    rec = json.loads((tmp_path / "summary.json").read_text())
    rates = []
    for suite in learning_report.SUITES:
        spec = ControllerSpec("direct", "policy", {}, str(vector_trained / "policy.zip"))
        rows = run_benchmark(get_suite(suite), [spec], str(tmp_path / "direct" / suite), 2, seed=0, backend="serial",
                             progress=False)
        rates.append(sum(r["success"] == "true" for r in rows) / 2)
        for run in ("ppo_s0", "ppo_s1"):
            assert rec["runs"][run]["suites"][suite]["successes"] == 2 * rates[-1]
    s = rec["summary"]["ppo"]
    assert s["seeds"] == [0, 1] and s["scores"] == [rates, rates]
    assert s["iqm"] == pytest.approx(iqm([rates, rates]), abs=1e-15)
    assert "| ppo_s0 |" in (tmp_path / "summary.md").read_text()


def test_vs_train_seeds_runs_every_seed_and_records_its_commit_and_budget(tmp_path):
    """--seeds: one folder per seed, each the single-seed run; the record names the commit (git itself is the oracle)."""
    import json
    import subprocess

    from benchmarks.train import main

    root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True,
                          cwd=os.path.dirname(os.path.abspath(__file__)))
    argv = ["--algo", "ppo", "--vector", "4", "--n-steps", "8", "--batch-size", "32", "--steps", "600",
            "--eval-episodes", "1", "--seeds", "2,5", "--out", str(tmp_path / "ppo"), "--quiet"]
    assert main(argv) == 0
    for seed in (2, 5):
        meta = json.loads((tmp_path / f"ppo_s{seed}" / "train_meta.json").read_text())
        assert meta["seed"] == seed and meta["command"].endswith(f"--seed {seed} --out {tmp_path / f'ppo_s{seed}'}")
        assert "--seeds" not in meta["command"] and meta["driver_command"].startswith("vs-train ") and "--seeds 2,5" in meta["driver_command"]
        assert meta["budget"] == {"env_steps": 600, "train_minutes": None} and meta["stopped_by"] == "env_steps"
        assert 600 <= meta["env_steps"] == meta["steps"] < 600 + 4 * 10
        if root.returncode == 0:
            head = subprocess.run(["git", "-C", root.stdout.strip(), "rev-parse", "HEAD"], capture_output=True, text=True)
            assert meta["git_commit"] == head.stdout.strip() and isinstance(meta["git_dirty"], bool)
        assert (tmp_path / f"ppo_s{seed}" / "policy.zip").is_file()
    with pytest.raises(SystemExit):
        main(["--seeds", "1,1", "--out", str(tmp_path / "x")])


def test_vs_train_init_keeps_the_loaded_policy_or_sets_its_exploration_std(tmp_path):
    """--init: the clone's network is PPO's start; --log-std-init replaces only its std (a run stopped before any update)."""
    import torch
    from stable_baselines3 import PPO

    from benchmarks.train import main

    bc = tmp_path / "bc"
    assert main(["--algo", "bc", "--vector", "4", "--dagger-rounds", "0", "--bc-decisions", "3", "--bc-epochs", "1",
                 "--eval-episodes", "1", "--out", str(bc), "--quiet"]) == 0
    base = PPO.load(bc / "policy.zip", device="cpu").policy.state_dict()
    for extra, want in (([], None), (["--log-std-init", "-2.0"], -2.0)):
        out = tmp_path / f"ft{len(extra)}"
        # 10 env steps: the first vector step (4 sub-envs x 10 steps) ends the run before PPO's first update.
        assert main(["--algo", "ppo", "--init", str(bc / "policy.zip"), "--vector", "4", "--steps", "10",
                     "--eval-episodes", "1", "--out", str(out), "--quiet", *extra]) == 0
        got = PPO.load(out / "policy.zip", device="cpu").policy.state_dict()
        for name, value in base.items():
            if name == "log_std" and want is not None:
                assert torch.all(got[name] == want)
            else:
                assert torch.equal(got[name], value), name
