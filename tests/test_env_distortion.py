"""Lens distortion in the env: ``distortion`` (the true camera) and ``distortion_hat`` (the assumed one).

Oracles: OpenCV's ``cv2.projectPoints`` of the ground-truth pose (the features); the undistorted pinhole
projection of the ground-truth pose (what an agent's undistortion must give back); finite differences of
the reference tables (its velocity through the distortion's chain rule); the same episodes without
distortion (planned-IBVS succeeds where it succeeded); the single env (the vector env's rows, lockstep).
"""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np
import pytest
from test_env_lockstep import run_lockstep

import vs_env  # noqa: F401  (registers the ids)
from controllers import make_controller
from controllers.contexts import EpisodeContext
from controllers.law_inputs import undistorted

D = (-0.25, 0.08, 0.001, -0.0015, 0.0)
EPS = np.finfo(float).eps


def _project_cv(env, cMo, dist):
    u = env.unwrapped
    rvec, _ = cv2.Rodrigues(cMo[:3, :3])
    uv, _ = cv2.projectPoints(u.target.points.reshape(-1, 1, 3), rvec, cMo[:3, 3].copy(), u.camera.K,
                              np.asarray(dist, float))
    return uv.reshape(-1, 2)


def test_features_are_cv2_project_points_of_the_true_pose():
    env = gym.make("vs_env/FreeCamera-v3", distortion=D, target="plane8")
    obs, info = env.reset(seed=1)
    scale = max(env.unwrapped.camera.width, env.unwrapped.camera.height)
    rng = np.random.default_rng(0)
    for _ in range(20):
        cMo = info["ground_truth"]["cMo"]
        np.testing.assert_allclose(env.unwrapped.current_features, _project_cv(env, cMo, D), rtol=0, atol=64 * EPS * scale)
        obs, _, term, trunc, info = env.step(rng.uniform(-0.2, 0.2, 6).astype(np.float32))
        if term or trunc:
            break


def test_vector_env_features_are_cv2_project_points():
    venv = gym.make_vec("vs_env/FreeCamera-v3", num_envs=3, vectorization_mode="vector_entry_point", distortion=D)
    single = gym.make("vs_env/FreeCamera-v3", distortion=D)
    venv.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = venv.step(np.full((3, 6), 0.1, np.float32))
        for i in range(3):
            np.testing.assert_allclose(venv.unwrapped.state.s[i], _project_cv(single, info["ground_truth"]["cMo"][i], D),
                                       rtol=0, atol=64 * EPS * 640)


def test_the_agents_undistortion_gives_the_pinhole_projection_back():
    """With d-hat = d and K-hat = K, the ideal pixels of the features are the undistorted camera's projection."""
    env = gym.make("vs_env/FreeCamera-v3", distortion=D)
    obs, info = env.reset(seed=2)
    ctx = EpisodeContext(camera=info["assumed_camera"])
    assert ctx.distortion is not None and ctx.camera.distortion is None
    ideal = undistorted({k: np.asarray(v, float)[None] for k, v in obs.items()}, [ctx])
    cMo = info["ground_truth"]["cMo"]
    truth = _project_cv(env, cMo, np.zeros(5))
    # The observation is float32: its rounding (eps32 x 640 px), amplified by at most |J_d^-1| < 2 here.
    np.testing.assert_allclose(ideal["features"][0].reshape(-1, 2), truth, rtol=0, atol=4 * np.finfo(np.float32).eps * 640)


def test_reference_ends_at_the_desired_image_and_its_velocity_is_its_derivative():
    env = gym.make("vs_env/FreeCamera-v3", distortion=D, distortion_hat=(-0.2, 0.05, 0.0, 0.0, 0.0))
    env.reset(seed=4)
    ref, dt = env.unwrapped.reference, env.unwrapped.dt
    np.testing.assert_allclose(ref.points[-1], env.unwrapped._episode.sd, rtol=0, atol=1e-7)
    # Central differences of the tabulated points against the velocity (O(dt^2) of the trajectory's curvature).
    fd = (ref.points[2:] - ref.points[:-2]) / (2 * dt)
    v = ref.velocities[1:-1]
    moving = np.arange(1, len(ref.points) - 1) * dt < env.unwrapped.plan_duration - 2 * dt
    scale = np.abs(v[moving]).max()
    np.testing.assert_allclose(fd[moving], v[moving], rtol=0, atol=2e-3 * scale)


def test_planned_ibvs_succeeds_with_the_distortion_known():
    """True = assumed distortion: planned-IBVS succeeds on the episodes where it succeeds without distortion."""
    def run(**kw):
        env = gym.make("vs_env/FreeCamera-v3", **kw)
        out = []
        for seed in range(5):
            agent = make_controller("planned-ibvs")
            obs, info = env.reset(seed=seed)
            agent.reset(obs, info)
            while True:
                obs, _, term, trunc, info = env.step(agent.act(obs))
                if term or trunc:
                    break
            out.append(info["termination"] == "success")
        return np.array(out)

    plain = run()
    assert plain.sum() >= 4
    assert run(distortion=D)[plain].all()


def test_rendered_features_with_distortion_sit_at_the_distorted_projection():
    env = gym.make("vs_env/FreeCamera-v3", distortion=D, features="rendered", width=320, height=240)
    obs, info = env.reset(seed=3)
    truth = _project_cv(env, info["ground_truth"]["cMo"], D)
    assert np.median(np.linalg.norm(env.unwrapped.current_features - truth, axis=1)) < 0.15


def test_vector_env_with_distortion_is_the_single_env():
    ends = run_lockstep("vs_env/FreeCamera-v3", {"distortion": D, "distortion_hat": (-0.2, 0.06, 0, 0, 0),
                                                 "plan_duration": 2.0}, {}, B=3, n_steps=2000, policy="planned", seed=11,
                        until_all_ended=True)
    assert ends["success"] >= 1, ends


@pytest.mark.parametrize("kwargs, message", [
    ({"distortion": D, "camera": "unified"}, "pinhole"),
    ({"distortion": D, "target": "lines4"}, "curves"),
    ({"distortion": (0.1, 0.0)}, "5 coefficients"),
    ({"distortion": (np.nan, 0, 0, 0, 0)}, "NaN"),
    ({"distortion_hat": (0.1, 0, 0, 0)}, "distortion_hat"),
    ({"distortion": D, "features": "rendered", "renderer": "pybullet"}, "TinyRenderer"),
])
def test_bad_distortion_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("vs_env/FreeCamera-v3", **kwargs)


def test_distortion_hat_reset_option_sets_the_episodes_assumed_lens():
    env = gym.make("vs_env/FreeCamera-v3", distortion=D)
    _, info = env.reset(seed=0, options={"distortion_hat": (0.1, 0, 0, 0, 0)})
    np.testing.assert_array_equal(info["assumed_camera"].distortion, (0.1, 0, 0, 0, 0))
    _, info = env.reset(seed=0, options={"distortion_hat": (0, 0, 0, 0, 0)})
    assert info["assumed_camera"].distortion is None
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["assumed_camera"].distortion, D)
    with pytest.raises(ValueError, match="distortion_hat"):
        env.reset(options={"distortion_hat": (1.0, 2.0)})
    # A batch mixing rows planned by the batched planner (no d-hat) and row by row (d-hat): each row is the single env's.
    opts = [{"distortion_hat": (0, 0, 0, 0, 0)}, {}, {"distortion_hat": (-0.2, 0.0, 0.0, 0.0, 0.0)}]
    venv = gym.make_vec("vs_env/FreeCamera-v3", num_envs=3, vectorization_mode="vector_entry_point", distortion=D)
    obs, _ = venv.reset(seed=7, options={"episodes": opts})
    for i, o in enumerate(opts):
        single, _ = env.reset(seed=7 + i, options=o)
        for key in ("features", "reference", "reference_velocity", "desired"):
            np.testing.assert_allclose(obs[key][i], single[key], rtol=1e-6, atol=1e-4, err_msg=key)


def test_distortion_suite_episodes_reset():
    """Every scenario of the distortion suite is a valid reset of its env (d-hat per episode in the reset info)."""
    from benchmarks.run.suites import get_suite, pinned_version

    suite = get_suite("distortion@v1")
    with pinned_version():
        env = gym.make(suite.env_id, **suite.env_kwargs)
    assert suite.n_default % len(suite.scenarios) == 0
    for ep in suite.episodes(len(suite.scenarios)):
        _, info = env.reset(seed=ep.seed, options=ep.options)
        want = ep.options["distortion_hat"]
        got = info["assumed_camera"].distortion
        assert (got is None and not np.any(want)) or np.array_equal(got, want), ep.label
