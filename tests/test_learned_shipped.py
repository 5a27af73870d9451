"""The shipped pretrained policies: they load, act deterministically, reach their documented figures, transfer to the arm.

The figures are docs/learning.md's ("The shipped policies"), measured by the benchmark's
own runner on the v2 ``default`` suite's first ``N_EPISODES`` episodes (FreeCamera-v1,
serial backend, seed 0); the assertions keep a margin of one episode.
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

import vs_env  # noqa: F401
from benchmarks.runner import ControllerSpec, resolve_controllers, run_benchmark
from benchmarks.suites import get_suite
from controllers.learning.agent import LearnedAgent, shipped_policies

N_EPISODES = 10
#: name -> (documented successes out of N_EPISODES, documented median final error in px).
DOCUMENTED = {"ppo": (1, 5.71), "sac": (0, 12.6), "residual-ppo": (10, 0.221), "bc-dagger": (5, 1.25)}
SHIPPED = shipped_policies()


def _run(name, tmp_path, env_id=None, episodes=N_EPISODES):
    spec = ControllerSpec(name, "policy", {}, SHIPPED[name])
    return run_benchmark(get_suite("default"), [spec], str(tmp_path / name), episodes, seed=0, backend="serial",
                         env_id=env_id, progress=False)


def test_every_policy_is_shipped_small_with_its_record_and_in_the_default_benchmark():
    import json

    from controllers.learning.agent import POLICY_DIR, SHIPPED as FILES

    assert set(SHIPPED) == {"ppo", "sac", "residual-ppo", "bc-dagger"}
    for name, path in SHIPPED.items():
        assert os.path.getsize(path) < 2_000_000
        record = os.path.join(POLICY_DIR, FILES[name].replace(".zip", ".train_meta.json"))
        meta = json.load(open(record))
        assert meta["env_id"] == "vs_env/FreeCamera-v1" and meta["steps"] > 0 and meta["command"].startswith("vs-train")
        assert LearnedAgent(path).meta["preprocessing"] == "image-relative-v2"
    names = [s.name for s in resolve_controllers(["all"])]
    assert set(SHIPPED) | {"planned-ibvs"} <= set(names)


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_shipped_policy_reaches_its_documented_figures(name, tmp_path):
    rows = _run(name, tmp_path)
    successes = sum(r["success"] == "true" for r in rows)
    final = float(np.median([float(r["final_error_px"]) for r in rows]))
    n_doc, err_doc = DOCUMENTED[name]
    assert len(rows) == N_EPISODES
    assert abs(successes - n_doc) <= 1, f"{name}: {successes}/{N_EPISODES} successes, documented {n_doc}"
    assert final == pytest.approx(err_doc, rel=0.25), f"{name}: median final error {final:.3g} px, documented {err_doc}"


def test_shipped_policy_acts_deterministically(tmp_path):
    """Two agents on the same seeded episode: identical actions at every step."""
    env_a, env_b = gym.make("vs_env/FreeCamera-v1"), gym.make("vs_env/FreeCamera-v1")
    a, b = LearnedAgent(SHIPPED["residual-ppo"]), LearnedAgent(SHIPPED["residual-ppo"])
    opts = {"rotation_deg": 100.0, "translation": 0.1, "calibration_error": 0.3}
    (oa, ia), (ob, ib) = env_a.reset(seed=9, options=opts), env_b.reset(seed=9, options=opts)
    a.reset(oa, ia)
    b.reset(ob, ib)
    for _ in range(200):
        act_a, act_b = a.act(oa), b.act(ob)
        np.testing.assert_array_equal(act_a, act_b)
        oa, _, term, trunc, _ = env_a.step(act_a)
        ob = env_b.step(act_b)[0]
        if term or trunc:
            break
    env_a.close()
    env_b.close()


def test_free_camera_policy_transfers_to_the_arm(tmp_path):
    """Same observation space on EyeInHand-v1; the residual policy servos the xArm6 on the first default episodes."""
    free, arm = gym.make("vs_env/FreeCamera-v1"), gym.make("vs_env/EyeInHand-v1")
    assert free.observation_space == arm.observation_space
    free.close()
    arm.close()
    rows = _run("residual-ppo", tmp_path, env_id="vs_env/EyeInHand-v1", episodes=2)
    assert [r["termination"] for r in rows] == ["success", "success"]
    assert all(float(r["final_error_px"]) < 1.0 for r in rows)


def test_benchmark_rows_of_a_shipped_policy_repeat_exactly(tmp_path):
    """The same three default episodes twice through the runner: identical rows apart from wall time."""
    a = _run("residual-ppo", tmp_path / "a", episodes=3)
    b = _run("residual-ppo", tmp_path / "b", episodes=3)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]  # noqa: E731
    assert strip(a) == strip(b)
