"""Pixel observations and rendered features on the planar renderer (the -v3 ids), single and vector env.

Oracles:

* Gymnasium's and SB3's env checkers (warnings as errors) on the single pixel env; SB3's own
  ``VecEnv`` protocol (:func:`vs_env.make_sb3_vec_env`) and a short PPO ``MultiInputPolicy`` run on the
  vector pixel env; the batched spaces' ``contains`` on every vector step;
* the image equals an independently built :class:`PlanarSceneRenderer`'s image at the episode's true
  pose (``info["ground_truth"]["wMc"]``), and the desired image the one at the true desired pose
  (``ground_truth["cdMo"]``); the discs found in the full-size image sit at the analytic projection
  (``cameras.project`` of the ground-truth ``cMo``);
* lockstep: sub-env i of the vector env equals the single env reset with seed s + i, images,
  detected features and terminations included (planned-IBVS actions, tests/test_env_lockstep.py's harness);
* planned-IBVS, reading the detected features of the pixel observation, succeeds.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_match import check_environments_match
from test_env_lockstep import _NoInfo, _Row0, run_lockstep

import vs_env
from controllers import make_controller
from vs_env.geometry.se3 import inverse_pose
from vs_env.perception.blobs import ColourFeatureDetector
from vs_env.sim.planar_renderer import PlanarSceneRenderer

SMALL = {"width": 160, "height": 120}


def _oracle_renderer(env, size, supersample=2):
    u = env.unwrapped
    return PlanarSceneRenderer(u.camera, u.target, u.wMo, table=u.config.robot != "free", size=size,
                               supersample=supersample, walls=True)


@pytest.mark.parametrize("env_id, kwargs", [
    ("vs_env/FreeCamera-v3", {}),
    ("vs_env/EyeInHand-v3", {**SMALL, "image_size": None, "features": "rendered"}),
])
def test_single_pixel_env_passes_gymnasium_and_sb3_checkers(env_id, kwargs):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, observation="pixels", **kwargs)
    try:
        space = env.observation_space
        h, w = (84, 84) if "image_size" not in kwargs else (120, 160)
        for key in ("image", "desired_image"):
            assert space[key] == gym.spaces.Box(0, 255, (h, w, 3), np.uint8)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=False)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ["vs_env/FreeCamera-v3", "vs_env/EyeInHand-v3", "vs_env/OmniEyeInHand-v3"])
def test_image_is_the_planar_render_at_the_true_pose(env_id):
    env = gym.make(env_id, observation="pixels", **SMALL)
    oracle = _oracle_renderer(env, (84, 84))
    obs, info = env.reset(seed=3)
    gt = info["ground_truth"]
    np.testing.assert_array_equal(obs["desired_image"], oracle.render(env.unwrapped.wMo @ inverse_pose(gt["cdMo"])))
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs, _, term, trunc, info = env.step(rng.uniform(-0.3, 0.3, 6).astype(np.float32))
        np.testing.assert_array_equal(obs["image"], oracle.render(info["ground_truth"]["wMc"]))
        assert env.observation_space.contains(obs)
        if term or trunc:
            break


def test_full_size_image_shows_the_discs_at_their_analytic_projection():
    """Image size None: the camera's own image, whose disc centroids are the projected feature points."""
    env = gym.make("vs_env/FreeCamera-v3", observation="pixels", image_size=None, image_supersample=1, width=320,
                   height=240)
    u = env.unwrapped
    obs, info = env.reset(seed=5)
    assert obs["image"].shape == (240, 320, 3)
    det = ColourFeatureDetector(u.target.hues[: u.N])
    pts, found, _, _ = det.detect(obs["image"])
    cMo = info["ground_truth"]["cMo"]
    truth = u.camera.project(u.target.points @ cMo[:3, :3].T + cMo[:3, 3])
    assert found.all()
    # Walls drawn (the bodies' geometry): the centroid is the disc's centre at mid-thickness (docs/rendering.md).
    assert np.max(np.linalg.norm(pts - truth, axis=1)) < 0.5


def test_vector_pixel_env_row_is_the_single_env():
    """Gymnasium's check_environments_match: sub-env 0 of the vector pixel env against the single env, images
    included (exact: the same renderer at the same pose)."""
    kw = {"observation": "pixels", "features": "rendered", **SMALL}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_environments_match(_NoInfo(gym.make("vs_env/FreeCamera-v3", **kw)), _Row0("vs_env/FreeCamera-v3", **kw),
                                 num_steps=60, seed=4, skip_rew=True, info_comparison="skip")


@pytest.mark.parametrize("env_id, kwargs", [
    ("vs_env/FreeCamera-v3", {"target": "plane8"}),
    ("vs_env/EyeInHand-v3", {}),
    ("vs_env/OmniEyeInHand-v3", {"target": "lines4"}),
])
def test_rendered_features_on_the_vector_env_are_the_single_envs(env_id, kwargs):
    """Planned-IBVS on detected features: the batch renders and detects as B single envs do."""
    ends = run_lockstep(env_id, {"features": "rendered", "plan_duration": 2.0, "width": 320, "height": 240, **kwargs},
                        {}, B=3, n_steps=700, policy="planned", seed=11, until_all_ended=True)
    assert sum(ends.values()) >= 3, ends


def test_vector_pixel_env_through_sb3():
    from stable_baselines3 import PPO

    venv = vs_env.make_sb3_vec_env("vs_env/FreeCamera-v3", 2, seed=0, observation="pixels")
    obs = venv.reset()
    assert obs["image"].shape == (2, 84, 84, 3) and obs["image"].dtype == np.uint8
    for _ in range(3):
        obs, _, _, _ = venv.step(np.zeros((2, 6), np.float32))
        assert all(venv.observation_space[k].contains(obs[k][0]) for k in obs)
    PPO("MultiInputPolicy", venv, n_steps=8, batch_size=16, n_epochs=1, seed=0, device="cpu").learn(16)
    venv.close()


def test_vector_pixel_env_observations_are_in_the_batched_space():
    venv = gym.make_vec("vs_env/EyeInHand-v3", num_envs=3, vectorization_mode="vector_entry_point",
                        observation="pixels", **SMALL)
    obs, _ = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    rng = np.random.default_rng(1)
    for _ in range(10):
        obs, *_ = venv.step(rng.uniform(-1, 1, (3, 6)).astype(np.float32))
        assert venv.observation_space.contains(obs)


def test_planned_ibvs_succeeds_on_the_pixel_observation():
    env = gym.make("vs_env/EyeInHand-v3", observation="pixels", features="rendered", plan_duration=2.0, width=320,
                   height=240)
    agent = make_controller("planned-ibvs")
    obs, info = env.reset(seed=2)
    agent.reset(obs, info)
    for _ in range(400):
        obs, _, term, trunc, info = env.step(agent.act(obs))
        if term or trunc:
            break
    assert info["termination"] == "success", info["termination"]


def test_pixel_settings_are_checked():
    with pytest.raises(ValueError, match="renderer='planar'"):
        gym.make("vs_env/FreeCamera-v2", observation="pixels")
    with pytest.raises(ValueError, match="image_size"):
        gym.make("vs_env/FreeCamera-v3", observation="pixels", image_size=(84,))
    with pytest.raises(ValueError, match="image_supersample"):
        gym.make("vs_env/FreeCamera-v3", observation="pixels", image_supersample=0)
    with pytest.raises(ValueError, match="observation"):
        gym.make("vs_env/FreeCamera-v3", observation="image")


def test_pixel_episodes_are_deterministic_and_survive_pickling():
    import pickle

    kw = {"observation": "pixels", "features": "rendered", **SMALL}
    a, b = gym.make("vs_env/EyeInHand-v3", **kw).unwrapped, gym.make("vs_env/EyeInHand-v3", **kw).unwrapped
    oa, _ = a.reset(seed=9)
    ob, _ = b.reset(seed=9)
    rng = np.random.default_rng(2)
    for _ in range(5):
        act = rng.uniform(-0.2, 0.2, 6).astype(np.float32)
        oa, ob = a.step(act)[0], b.step(act)[0]
    c = pickle.loads(pickle.dumps(a))
    act = np.full(6, 0.1, np.float32)
    oa, oc = a.step(act)[0], c.step(act)[0]
    for key in oa:
        np.testing.assert_array_equal(oa[key], oc[key], err_msg=key)
    np.testing.assert_array_equal(b.step(act)[0]["image"], oa["image"])
