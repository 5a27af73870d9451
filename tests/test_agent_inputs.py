"""Agents check what they are fed: the observation layout of their reset, and the batch size of the info.

Oracle: the env's own observations and infos. A square4 episode (4 points, pinhole camera) and a
plane8 one (8 points, unified camera, with ``reference_distance``) differ in the number of points,
the keys and the camera; an agent reset on one and acting on the other must refuse, naming what
changed, for every registered agent and a learned one, on single and vector envs, through
``act`` and SB3's ``predict``. A vector env's info for 3 sub-envs with an observation batch of 1
or 2 is refused at ``reset``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vs_env  # noqa: F401  (registers the ids)
from controllers import CONTROLLERS, make_controller
from controllers.base import RowByRowAgent, row_of
from controllers.learning.agent import LearnedAgent, shipped_policies

ENV_ID = "vs_env/FreeCamera-v2"
_CACHE: dict = {}


def episode(target: str, camera: str, n: int | None = None, seed: int = 0):
    """(obs, info) of a reset: one env (n None) or a vector env of n sub-envs; one env per layout for the module."""
    key = (target, camera, n)
    if key not in _CACHE:
        if n is None:
            _CACHE[key] = gym.make(ENV_ID, target=target, camera=camera)
        else:
            _CACHE[key] = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", target=target,
                                       camera=camera)
    env = _CACHE[key]
    return env.reset(seed=seed if n is None else [seed + i for i in range(n)])


def square4(n=None):
    return episode("square4", "pinhole", n)


def plane8(n=None):
    return episode("plane8", "unified", n)


def agent_of(name: str):
    if name in CONTROLLERS:
        return make_controller(name)
    return LearnedAgent(shipped_policies()[name])


AGENTS = sorted(CONTROLLERS) + ["ppo"]


@pytest.mark.parametrize("name", AGENTS)
def test_an_agent_reset_on_4_points_refuses_an_observation_of_8(name):
    obs, info = square4()
    agent = agent_of(name)
    agent.reset(obs, info)
    a = agent.act(obs)  # its own episode's observation is fine
    assert a.shape == (6,) and np.all(np.isfinite(a))
    other, _ = plane8()
    with pytest.raises(ValueError, match="reset on 4 points, act got 8") as exc:
        agent.act(other)
    msg = str(exc.value)
    assert "pinhole camera's observation, act got a unified camera's" in msg
    assert "keys added: reference_distance" in msg
    assert "call reset(observation, info)" in msg


@pytest.mark.parametrize("name", ["planned-ibvs", "ibvs", "ibvs-mean", "pbvs"])
def test_a_batched_agent_refuses_another_layout_of_the_same_batch_size(name):
    obs, info = square4(2)
    agent = make_controller(name)
    agent.reset(obs, info)
    assert agent.act(obs).shape == (2, 6)
    other, _ = plane8(2)
    with pytest.raises(ValueError, match="reset on 4 points, act got 8"):
        agent.act(other)
    # A single sub-env's row is another batch size: refused too.
    with pytest.raises(ValueError, match="2 episode contexts but got a batch of 1"):
        agent.act(row_of(obs, 0))


def test_the_same_points_with_another_camera_are_refused():
    obs, info = episode("plane8", "pinhole")
    agent = make_controller("planned-ibvs")
    agent.reset(obs, info)
    with pytest.raises(ValueError, match="pinhole camera's observation, act got a unified camera's.*keys added: "
                                         "reference_distance"):
        agent.act(plane8()[0])


def test_a_reset_on_the_new_layout_is_accepted():
    agent = make_controller("planned-ibvs")
    agent.reset(*square4())
    obs, info = plane8()
    agent.reset(obs, info)
    assert agent.act(obs).shape == (6,)


@pytest.mark.parametrize("name", ["planned-ibvs", "ibvs", "ibvs-mean"])
def test_reset_refuses_an_info_of_another_batch_size(name):
    obs1, _ = square4()
    obs2, _ = square4(2)
    _, info3 = square4(3)
    agent = make_controller(name)
    with pytest.raises(ValueError, match="info for 3 sub-envs, but the observation is a batch of 1"):
        agent.reset(obs1, info3)  # a single env's observation, a vector env's info
    with pytest.raises(ValueError, match="info for 3 sub-envs, but the observation is a batch of 2"):
        agent.reset(obs2, info3)
    with pytest.raises(ValueError, match="info for 3 sub-envs, but the observation is a batch of 2"):
        RowByRowAgent(lambda: make_controller(name)).reset(obs2, info3)


def test_a_partial_reset_keeps_the_layout_of_the_running_episodes():
    obs, info = square4(2)
    agent = make_controller("planned-ibvs")
    agent.reset(obs, info)
    other, info8 = plane8(2)
    partial = dict(info8, _assumed_camera=np.array([True, False]))  # sub-env 1 keeps its square4 episode
    with pytest.raises(ValueError, match="reset on 4 points, reset got 8"):
        agent.reset(other, partial)


def test_predict_records_the_layout_at_episode_starts_and_checks_it_between():
    obs, info = square4(2)
    agent = make_controller("planned-ibvs")
    agent.reset(obs, info)
    agent.predict(obs, episode_start=np.array([False, False]))
    other, _ = plane8(2)
    with pytest.raises(ValueError, match="reset on 4 points, act got 8"):
        agent.predict(other, episode_start=np.array([True, False]))
    actions, _ = agent.predict(other, episode_start=np.array([True, True]))  # every sub-env starts: a new layout
    assert actions.shape == (2, 6)


def test_row_by_row_agent_refuses_another_batch_size():
    obs, info = square4(2)
    agent = RowByRowAgent(lambda: make_controller("planned-ibvs"))
    agent.reset(obs, info)
    with pytest.raises(ValueError, match="reset on a batch of 2, act got 3"):
        agent.act(square4(3)[0])
    with pytest.raises(ValueError, match="reset on 4 points, act got 8"):  # each row's agent checks its own layout
        agent.act(plane8(2)[0])


# -- policy files: a damaged description is named, not a bare JSONDecodeError or AttributeError -------------


def _policy_zip(tmp_path, name: str, members: dict) -> str:
    """A copy of the shipped ppo policy with some members replaced (None: removed)."""
    import zipfile

    src = shipped_policies()["ppo"]
    dst = str(tmp_path / name)
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w") as out:
        for n in z.namelist():
            if n not in members:
                out.writestr(n, z.read(n))
        for n, data in members.items():
            if data is not None:
                out.writestr(n, data)
    return dst


@pytest.mark.parametrize("members, words", [
    ({"vs_env_policy.json": b"{not json"}, "member 'vs_env_policy.json' is not valid JSON"),
    ({"vs_env_policy.json": b"\xff\xfe\x00"}, "member 'vs_env_policy.json' is not valid JSON"),
    ({"vs_env_policy.json": b"[1, 2]"}, "member 'vs_env_policy.json' must be a JSON object, got list"),
    ({"vs_env_policy.json": None, "data": b"[1, 2]"}, "member 'data' must be a JSON object, got list"),
    ({"vs_env_policy.json": None, "data": b"{\"policy_class\": [1]"}, "member 'data' is not valid JSON"),
])
def test_a_damaged_policy_file_is_a_value_error_naming_the_file(tmp_path, members, words):
    path = _policy_zip(tmp_path, "damaged.zip", members)
    with pytest.raises(ValueError, match=f"policy file '{path}': its {words}".replace("[", r"\[").replace("(", r"\(")):
        LearnedAgent(path)


def test_vs_bench_names_the_damaged_policy_file_before_any_work(tmp_path, capsys):
    from benchmarks.cli import bench_main

    path = _policy_zip(tmp_path, "damaged.zip", {"vs_env_policy.json": None, "data": b"[1, 2]"})
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        bench_main(["--controllers", path, "--episodes", "1", "--backend", "serial", "--out", str(out), "--quiet",
                    "--no-figures"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"policy file '{path}': its member 'data' must be a JSON object, got list" in err, err
    assert "Traceback" not in err and not out.exists()


# -- the planner's RANSAC threshold -------------------------------------------------------------------------


@pytest.mark.parametrize("threshold", [float("nan"), float("inf"), -1.0, 0.0, "2"])
@pytest.mark.parametrize("camera", ["pinhole", "unified"])
def test_a_bad_ransac_threshold_is_named(camera, threshold):
    from vs_env.planning import plan_image_path

    obs, info = episode("square4", camera)
    x0, xs = obs["features"].reshape(-1, 2), obs["desired"].reshape(-1, 2)
    cam = info["assumed_camera"]
    plan_image_path(x0, xs, cam, ransac=True)  # the same images plan with the default threshold
    with pytest.raises(ValueError, match="ransac_threshold_px must be a finite real number in \\(0, inf\\]"):
        plan_image_path(x0, xs, cam, ransac=True, ransac_threshold_px=threshold)


def test_the_geometry_estimators_name_a_bad_ransac_threshold():
    from vs_env.geometry.epipolar import fundamental_matrix
    from vs_env.geometry.homography import estimate_collineation

    rng = np.random.default_rng(0)
    x = rng.uniform(0, 400, (10, 2))
    with pytest.raises(ValueError, match="ransac_threshold_px"):
        estimate_collineation(x, x + 1.0, ransac=True, ransac_threshold_px=float("nan"))
    with pytest.raises(ValueError, match="ransac_threshold_px"):
        fundamental_matrix(x, x + 1.0, ransac=True, ransac_threshold_px=float("nan"))
