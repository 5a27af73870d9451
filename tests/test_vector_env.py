"""The native vector env against the single env, Gymnasium's vector conventions and SB3.

Oracles: B single envs reset with ``seed + i`` and stepped with the same actions (lockstep),
Gymnasium's batched spaces, a second vector env with the same seed, and SB3's PPO and
``evaluate_policy`` on the SB3 wrapper.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import vs_env
from controllers import make_controller
from vs_env.envs.vector_env import VisualServoVectorEnv
from vs_env.sim.kinematics import se3_exp_batch
from vs_env.sim.kinematics import twist_exp_fast

B = 6


def make_vec(env_id="vs_env/FreeCamera-v1", n=B, **kwargs):
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def test_make_vec_returns_the_native_vector_env_with_batched_spaces():
    venv = make_vec()
    assert isinstance(venv, VisualServoVectorEnv)
    single = gym.make("vs_env/FreeCamera-v1")
    assert venv.single_observation_space == single.observation_space
    assert venv.observation_space == batch_space(single.observation_space, B)
    assert venv.action_space == batch_space(single.action_space, B)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = venv.reset(seed=0)
    assert obs in venv.observation_space
    rng = np.random.default_rng(0)
    for _ in range(50):
        obs, reward, terminated, truncated, info = venv.step(rng.uniform(-1, 1, (B, 6)).astype(np.float32))
        assert obs in venv.observation_space
        assert reward.shape == terminated.shape == truncated.shape == (B,) and reward.dtype == np.float64
        assert terminated.dtype == truncated.dtype == bool
        assert set(info["_termination"].tolist()) <= {True, False}


def test_batched_se3_exponential_equals_the_scalar_one():
    rng = np.random.default_rng(1)
    tw = np.concatenate([rng.normal(size=(64, 6)), np.zeros((2, 6)), 1e-9 * rng.normal(size=(2, 6))])
    E = se3_exp_batch(tw, 0.01)
    for e, t in zip(E, tw):
        np.testing.assert_allclose(e, twist_exp_fast(t[:3], t[3:], 0.01), rtol=0, atol=4 * np.finfo(float).eps)


LOCKSTEP = [
    ("vs_env/FreeCamera-v1", {}, {}),
    ("vs_env/FreeCamera-v0", {}, {"rotation_deg": (60.0, 170.0), "translation": 0.1}),
    ("vs_env/FreeCamera-v1", {"target": "lines4"}, {}),
    ("vs_env/FreeCamera-v1", {"target": "plane8", "noise_px": 0.5}, {}),
    ("vs_env/FreeCamera-v1", {"reward": "goal", "timing": "min_energy"}, {"calibration_error": 0.3, "depth_error": 2.0}),
    ("vs_env/FreeCamera-v1", {}, {"motion": "rotation", "rotation_deg": 120.0, "translation": 0.0}),
]


@pytest.mark.parametrize("env_id, kwargs, options", LOCKSTEP)
def test_sub_env_i_equals_the_single_env_reset_with_seed_plus_i(env_id, kwargs, options):
    """Features and reference to 1e-6 px (float64), float32 observations, rewards, ends: equal until each first end."""
    venv = make_vec(env_id, **kwargs)
    singles = [gym.make(env_id, **kwargs).unwrapped for _ in range(B)]
    obs, info = venv.reset(seed=100, options=options)
    s_obs = [e.reset(seed=100 + i, options=options)[0] for i, e in enumerate(singles)]
    for i, e in enumerate(singles):
        for key in obs:  # float32 rows; the batched plan rounds differently by ~1e-9 px
            np.testing.assert_allclose(obs[key][i], s_obs[i][key], rtol=1e-6, atol=1e-4, err_msg=key)
        assert info["plan_ok"][i] == (e.path is not None)
        np.testing.assert_array_equal(info["assumed_camera"][i].K, e._episode.assumed.K)
    agent = make_controller("planned-ibvs")
    agent.reset(obs, info)
    live = np.ones(B, bool)
    rng = np.random.default_rng(7)
    for _ in range(700):
        actions = np.clip(agent.act(obs) + rng.normal(0, 0.02, (B, 6)), -1, 1).astype(np.float32)
        obs, reward, terminated, truncated, info = venv.step(actions)
        for i in np.flatnonzero(live):
            o, r, te, tr, inf = singles[i].step(actions[i])
            np.testing.assert_allclose(venv._s[i], singles[i].current_features, rtol=0, atol=1e-6)
            np.testing.assert_allclose(obs["features"][i], o["features"], rtol=0, atol=1e-4)
            np.testing.assert_allclose(obs["reference"][i], o["reference"], rtol=0, atol=1e-4)
            assert reward[i] == pytest.approx(r, rel=1e-9, abs=1e-9)
            assert (terminated[i], truncated[i]) == (te, tr)
            assert info["termination"][i] == inf["termination"]
            if te or tr:
                live[i] = False
        if not live.any():
            break
    assert not live.any()


def test_later_episodes_are_reproducible_from_the_seed():
    def run():
        venv = make_vec(time_limit=0.5)
        obs, _ = venv.reset(seed=3)
        rng = np.random.default_rng(0)
        trace = []
        for _ in range(160):  # three episodes of 50 steps and their auto-resets
            obs, r, te, tr, info = venv.step(rng.uniform(-0.2, 0.2, (B, 6)).astype(np.float32))
            trace.append((obs["features"].copy(), r.copy(), te.copy(), tr.copy()))
        return trace

    for a, b in zip(run(), run()):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_next_step_autoreset_restarts_on_the_following_call_with_masked_reset_infos():
    venv = make_vec(time_limit=0.05)  # 5 steps
    obs, info = venv.reset(seed=0)
    a = np.zeros((B, 6), np.float32)
    for k in range(5):
        obs, r, te, tr, info = venv.step(a)
    assert tr.all() and "assumed_camera" not in info
    obs, r, te, tr, info = venv.step(np.ones((B, 6), np.float32))  # ignored: this call resets
    assert not (te | tr).any() and not r.any() and info["_assumed_camera"].all()
    np.testing.assert_array_equal(obs["phase"], 0.0)
    # The agent protocol restarts exactly the sub-envs the info marks.
    agent = make_controller("ibvs")
    agent.reset(obs, info)
    assert agent.act(obs).shape == (B, 6)


def test_same_step_autoreset_returns_the_final_observation():
    venv = make_vec(time_limit=0.05, autoreset_mode="same_step")
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    venv.reset(seed=0)
    for _ in range(5):
        obs, r, te, tr, info = venv.step(np.zeros((B, 6), np.float32))
    assert tr.all() and info["_final_obs"].all()
    np.testing.assert_array_equal(obs["phase"], 0.0)
    np.testing.assert_allclose(info["final_obs"]["phase"], 0.05 / 4.0, rtol=1e-6)


def test_reset_mask_and_per_sub_env_options():
    venv = make_vec()
    obs, info = venv.reset(seed=0, options={"episodes": [{"rotation_deg": 10.0 * (i + 1)} for i in range(B)]})
    single = gym.make("vs_env/FreeCamera-v1").unwrapped
    for i in range(B):
        s_obs, _ = single.reset(seed=i, options={"rotation_deg": 10.0 * (i + 1)})
        np.testing.assert_array_equal(obs["features"][i], s_obs["features"])
    mask = np.zeros(B, bool)
    mask[2] = True
    obs2, info2 = venv.reset(seed=50, options={"reset_mask": mask})
    np.testing.assert_array_equal(obs2["features"][0], obs["features"][0])
    assert info2["_assumed_camera"].tolist() == mask.tolist()


@pytest.mark.parametrize("kwargs, message", [
    ({"robot": "xarm6"}, "arm_model='numpy'"),
    ({"features": "rendered"}, "renderer='planar'"),
    ({"autoreset_mode": "never"}, "autoreset_mode"),
    ({"bogus": 1}, "unknown env kwargs"),
])
def test_settings_the_vector_env_cannot_batch_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_vec(**kwargs)


def test_bad_actions_raise_value_error():
    venv = make_vec()
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((B + 1, 6)))
    a = np.zeros((B, 6))
    a[3, 2] = np.nan
    with pytest.raises(ValueError, match=r"sub-envs \[3\]"):
        venv.step(a)


def test_sb3_ppo_trains_and_evaluate_policy_runs_on_the_sb3_wrapper():
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecMonitor

    venv = vs_env.make_sb3_vec_env("vs_env/FreeCamera-v1", 8, seed=0, time_limit=0.2)
    model = PPO("MultiInputPolicy", venv, n_steps=32, batch_size=128, n_epochs=1, seed=0, device="cpu")
    model.learn(512)
    mean, std = evaluate_policy(model, VecMonitor(vs_env.make_sb3_vec_env("vs_env/FreeCamera-v1", 4, seed=1, time_limit=0.2)),
                                n_eval_episodes=8)
    assert np.isfinite(mean) and np.isfinite(std)
    # SB3's same-step conventions.
    obs = venv.reset()
    for _ in range(20):
        obs, rewards, dones, infos = venv.step(np.zeros((8, 6), np.float32))
        if dones.any():
            break
    i = int(np.flatnonzero(dones)[0])
    assert infos[i]["TimeLimit.truncated"] is True and set(infos[i]["terminal_observation"]) == set(obs)
    assert venv.reset_infos[i]["assumed_camera"] is not None
    with pytest.raises(ValueError, match="no native vector env"):
        vs_env.make_sb3_vec_env("vs_env/EyeInHand-v1", 2)


def test_planned_ibvs_on_the_batch_succeeds_like_on_single_envs():
    venv = make_vec(n=16)
    obs, info = venv.reset(seed=0)
    agent = make_controller("planned-ibvs")
    agent.reset(obs, info)
    ended = np.zeros(16, bool)
    success = np.zeros(16, bool)
    for _ in range(700):
        obs, r, te, tr, step_info = venv.step(np.where(ended[:, None], 0.0, agent.act(obs)).astype(np.float32))
        success |= ~ended & step_info["is_success"]
        ended |= te | tr
        if ended.all():
            break
    singles = []
    for i in range(16):
        env = gym.make("vs_env/FreeCamera-v1")
        o, inf = env.reset(seed=i)
        a = make_controller("planned-ibvs")
        a.reset(o, inf)
        done = False
        while not done:
            o, _, te, tr, inf = env.step(a.act(o))
            done = te or tr
        singles.append(inf["termination"] == "success")
    assert success.tolist() == singles


@pytest.mark.parametrize("camera,target", [("pinhole", "plane8"), ("pinhole", "lines4"), ("unified", "square4")])
def test_batched_scenario_checks_give_each_pose_its_own_answer_and_agree_with_the_camera(camera, target):
    """The reset checks many rows' candidates at once (ScenarioSampler.feasible_many). Oracles: each pose alone
    gives the same reason whatever the batch around it, and a pose it accepts has every feature in front beyond
    1.5 min_depth, inside the image by the margin in the camera's own project(), and at least the spacing apart."""
    from vs_env.envs.config import EnvConfig, make_camera, target_pose
    from vs_env.envs.scenarios import MIN_FEATURE_SPACING_PX, VISIBILITY_MARGIN_PX, ScenarioSampler
    from vs_env.geometry.se3 import exp_so3, inverse_pose, make_pose
    from vs_env.sim.robots import FreeCamera
    from vs_env.sim.targets import make_target

    cfg = EnvConfig.from_kwargs(camera=camera, target=target)
    cam, tgt = make_camera(cfg), make_target(target)
    sampler = ScenarioSampler(cam, tgt, target_pose(cfg), FreeCamera(), cfg.scenario, cfg.min_depth, 10, cfg.is_unified)
    rng = np.random.default_rng(5)
    poses = np.stack([inverse_pose(make_pose(exp_so3(rng.normal(size=3) * rng.uniform(0.0, 0.6)) @ np.diag([1.0, -1.0, -1.0]),
                                             [*rng.normal(0.0, 0.15, 2), rng.uniform(0.05, 1.2)])) for _ in range(400)])
    got = sampler.feasible_many(poses)
    assert got[:7] == sampler.feasible_many(poses[:7]) and got[100:101] == sampler.feasible_many(poses[100:101])
    assert 50 < got.count(None) < 350  # both answers are exercised
    P = np.concatenate([tgt.points, tgt.line_ends.reshape(-1, 3)])
    for cMo, why in zip(poses, got):
        assert why == sampler.feasible(cMo)
        if why is None:
            X = P @ cMo[:3, :3].T + cMo[:3, 3]
            dist = np.linalg.norm(X[: tgt.n_points], axis=1) if cfg.is_unified else X[: tgt.n_points, 2]
            assert dist.min() >= 1.5 * cfg.min_depth
            uv = cam.project(X)
            m = VISIBILITY_MARGIN_PX
            assert (uv >= m).all() and (uv[:, 0] <= cam.width - 1 - m).all() and (uv[:, 1] <= cam.height - 1 - m).all()
            pts = uv[: tgt.n_points]
            assert min(np.linalg.norm(a - b) for i, a in enumerate(pts) for b in pts[i + 1:]) >= MIN_FEATURE_SPACING_PX


def test_relative_rotation_vectors_agree_with_scipy():
    """The plan's angular speeds (reference._camera_speeds) come from relative_rotation_vectors(Ra, Rb), the
    rotation vector of Ra Rb^T; oracle: scipy's Rotation on the full product, to rounding of the angle (<= pi/2)."""
    from scipy.spatial.transform import Rotation

    from vs_env.envs.reference import relative_rotation_vectors, rotation_vectors

    Ra = Rotation.random(500, random_state=1)
    step = Rotation.from_rotvec(np.random.default_rng(2).normal(size=(500, 3)) * np.geomspace(1e-9, 1.5, 500)[:, None])
    Rb = step.inv() * Ra  # Ra Rb^T = step
    got = relative_rotation_vectors(Ra.as_matrix(), Rb.as_matrix())
    ref = (Ra * Rb.inv()).as_rotvec()
    np.testing.assert_allclose(got, ref, rtol=0, atol=64 * np.finfo(float).eps)
    np.testing.assert_allclose(got, step.as_rotvec(), rtol=0, atol=64 * np.finfo(float).eps)
    np.testing.assert_allclose(rotation_vectors(Ra.as_matrix() @ np.swapaxes(Rb.as_matrix(), 1, 2)), got, rtol=0,
                               atol=16 * np.finfo(float).eps)
