"""Learning from pixels: the pixels-v1 input, the pixel training envs, and a CNN policy in vs-bench.

Oracles: the pixel env's own observation (``observation="pixels"``, :mod:`vs_env.envs.pixels`), whose
images the vector training env must reproduce bit for bit at every decision while drawing them itself;
gymnasium's ``check_env`` on the single training env; SB3's PPO ``CnnPolicy``, which must accept the VecEnv;
``vs-bench`` on ``default-pixels``, which must give the trained policy the in-training evaluation's
episodes; ``default@v2`` for the suite's episodes (same seeds and scenarios).
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest

from training_checks import assert_bench_matches_training_eval

import vs_env  # noqa: F401
from benchmarks.run.suites import get_suite
from controllers.learning.policy_input import PIXELS, pixel_input, pixel_space
from controllers.learning.training_env import ServoPolicyEnv
from controllers.learning.vector_training_env import VectorPolicyEnv

V3 = "vs_env/FreeCamera-v3"
SHORT = {"time_limit": 1.0}  # 100-step episodes: some end within the test's decisions


def test_pixel_input_stacks_the_two_images_channel_first():
    rng = np.random.default_rng(0)
    im = rng.integers(0, 256, (2, 5, 7, 3), dtype=np.uint8)
    des = rng.integers(0, 256, (2, 5, 7, 3), dtype=np.uint8)
    X = pixel_input({"image": im, "desired_image": des})
    assert X.shape == (2, 6, 5, 7) and X.dtype == np.uint8
    for c in range(3):
        np.testing.assert_array_equal(X[:, c], im[..., c])
        np.testing.assert_array_equal(X[:, 3 + c], des[..., c])
    one = pixel_input({"image": im[1], "desired_image": des[1]})
    np.testing.assert_array_equal(one, X[1])
    # An agent's float64 copy of the observation gives the same input.
    np.testing.assert_array_equal(pixel_input({"image": im.astype(float), "desired_image": des.astype(float)}), X)
    assert pixel_space(5, 7).contains(one)


@pytest.mark.parametrize("obs, match", [
    ({"features": np.zeros(8)}, "observation='pixels'"),
    ({"image": np.full((4, 4, 3), 0.5), "desired_image": np.zeros((4, 4, 3))}, "image"),
    ({"image": np.full((4, 4, 3), 256.0), "desired_image": np.zeros((4, 4, 3))}, "image"),
    ({"image": np.zeros((4, 4, 3), np.uint8), "desired_image": np.zeros((4, 5, 3), np.uint8)}, "one shape"),
    ({"image": np.zeros((4, 4), np.uint8), "desired_image": np.zeros((4, 4), np.uint8)}, "h, w, 3"),
])
def test_pixel_input_refuses_what_is_not_a_pair_of_images(obs, match):
    with pytest.raises(ValueError, match=match):
        pixel_input(obs)


def test_pixel_training_envs_refuse_what_they_cannot_learn_from():
    with pytest.raises(ValueError, match="observation='pixels'"):
        ServoPolicyEnv(gym.make(V3), preprocessing=PIXELS)
    with pytest.raises(ValueError, match="acting alone"):
        ServoPolicyEnv(gym.make(V3, observation="pixels"), preprocessing=PIXELS, residual="gain")
    with pytest.raises(ValueError, match="acting alone"):
        VectorPolicyEnv(V3, 2, residual="gain", preprocessing=PIXELS)
    with pytest.raises(ValueError, match="planar"):  # -v2 has no planar renderer: no pixel observation
        VectorPolicyEnv("vs_env/FreeCamera-v2", 2, preprocessing=PIXELS)


def test_gymnasium_check_env_accepts_the_pixel_training_env():
    """gymnasium's checker on the single training env. SB3's ``check_env`` refuses every ``ServoPolicyEnv``: it finds
    the unwrapped env's ``compute_reward`` (a goal env) and then requires a Dict observation, which a policy input
    is not; SB3's PPO ``CnnPolicy`` accepting the env is the vs-train test below."""
    from gymnasium.utils.env_checker import check_env

    env = ServoPolicyEnv(gym.make(V3, observation="pixels", **SHORT), decision_every=10, preprocessing=PIXELS)
    assert env.observation_space == pixel_space(84, 84)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning of the checker fails the test, but for the wrapper notice
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        check_env(env, skip_render_check=True)
    env.close()


def test_vector_pixel_inputs_are_the_pixel_envs_images_at_every_decision():
    """The training env draws the images itself at decisions only: they must equal the pixel env's, bit for bit."""
    B, seed, every = 3, 5, 4
    venv = VectorPolicyEnv(V3, B, env_kwargs=SHORT, decision_every=every, preprocessing=PIXELS, randomize=None)
    venv.seed(seed)
    X = venv.reset()
    ref = gym.make_vec(V3, num_envs=B, vectorization_mode="vector_entry_point", autoreset_mode="disabled",
                       observation="pixels", **SHORT)
    obs, _ = ref.reset(seed=seed)
    assert X.shape == (B, 6, 84, 84) and X.dtype == np.uint8
    np.testing.assert_array_equal(X, pixel_input(obs))
    assert len(np.unique(X[:, 3:])) > 10  # the desired images show the target, not a black frame
    rng = np.random.default_rng(1)
    ended = 0
    for _ in range(40):
        r = rng.uniform(-0.3, 0.3, (B, 6)).astype(np.float32)
        venv.step_async(r)
        X, _, done, infos = venv.step_wait()
        # The raw pixel env with the training env's actions (the clipped twist); with autoreset disabled a
        # sub-env that ends within the decision stays where it ended, as in the training env.
        for _ in range(every):
            obs = ref.step(np.clip(r, -1, 1))[0]
        for b in range(B):
            got = infos[b]["terminal_observation"] if done[b] else X[b]
            np.testing.assert_array_equal(got, pixel_input({k: obs[k][b] for k in ("image", "desired_image")}))
        if done.any():  # compare the first episodes only: the ended rows restart with new scenarios
            ended = int(done.sum())
            break
    assert ended >= 1
    venv.close()
    ref.close()


def test_default_pixels_runs_defaults_episodes():
    a, b = get_suite("default@v2").episodes(), get_suite("default-pixels").episodes()
    assert [(e.seed, e.options, e.label) for e in a] == [(e.seed, e.options, e.label) for e in b]
    assert get_suite("default-pixels").env_kwargs["observation"] == "pixels"
    # Its settings are FreeCamera-v3's, which a pixel policy trains on (arm_model means nothing to the free camera).
    from vs_env.envs.config import EnvConfig

    s = get_suite("default-pixels")
    here = EnvConfig.from_kwargs(**{**gym.spec(s.env_id).kwargs, **s.env_kwargs})
    v3 = EnvConfig.from_kwargs(**{**gym.spec(V3).kwargs, **s.env_kwargs})
    same = lambda x, y: np.array_equal(np.asarray(x, dtype=object), np.asarray(y, dtype=object))  # noqa: E731
    assert [f.name for f in dataclasses.fields(v3) if not same(getattr(here, f.name), getattr(v3, f.name))] == ["arm_model"]
    assert here.robot == "free"


def test_vs_train_pixels_writes_a_cnn_policy_that_vs_bench_runs_on_default_pixels(tmp_path):
    from benchmarks.cli import bench_main
    from benchmarks.train import main

    out = tmp_path / "train"
    argv = ["--env", V3, "--preprocessing", PIXELS, "--action", "twist", "--vector", "4", "--n-steps", "8",
            "--batch-size", "16", "--n-epochs", "1", "--steps", "400", "--seed", "0", "--eval-episodes", "2",
            "--out", str(out), "--quiet"]
    assert main(argv) == 0
    meta = json.loads((out / "train_meta.json").read_text())
    assert meta["preprocessing"] == PIXELS and meta["cnn"] == "small" and meta["env_kwargs"]["observation"] == "pixels"
    assert meta["eval_suite"] == {"suite": "default-pixels", "env_id": None}
    assert meta["uptime"]["start"] and meta["uptime"]["end"] and meta["git_commit"]
    bench = tmp_path / "bench"
    assert bench_main(["--suite", "default-pixels", "--controllers", f"pix={out / 'policy.zip'}", "--episodes", "2",
                       "--backend", "serial", "--no-figures", "--quiet", "--out", str(bench)]) == 0
    assert_bench_matches_training_eval(meta, bench, episodes=2)


def test_vs_train_refuses_pixels_where_they_do_not_apply(tmp_path, capsys):
    from benchmarks.train import main

    base = ["--env", V3, "--preprocessing", PIXELS, "--vector", "2", "--steps", "10", "--out", str(tmp_path / "x")]
    for extra in (["--residual"], ["--algo", "sac"], ["--cnn", "huge"]):
        with pytest.raises(SystemExit):
            main(base + extra)
        assert "error" in capsys.readouterr().err
