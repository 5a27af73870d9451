"""The learning report scores free-camera policies only: its suites are free-camera suites."""

import json
import os

from benchmarks.report.learning import discover_runs


def _run(root, name, env_id, **meta):
    path = os.path.join(root, name)
    os.makedirs(path)
    open(os.path.join(path, "policy.zip"), "wb").close()
    with open(os.path.join(path, "train_meta.json"), "w") as f:
        json.dump({"env_id": env_id, **meta}, f)
    return path


def test_runs_trained_on_another_camera_are_left_out(tmp_path):
    root = str(tmp_path)
    ppo0 = _run(root, "ppo_s0", "vs_env/FreeCamera-v1")
    ppo1 = _run(root, "ppo_s1", "vs_env/FreeCamera-v2")
    _run(root, "residual-arm_s0", "vs_env/EyeInHand-v2")
    _run(root, "omni_s0", "vs_env/OmniEyeInHand-v2")
    _run(root, "pixel-ppo_s0", "vs_env/FreeCamera-v3", preprocessing="pixels-v1")  # its input is the pixel observation
    os.makedirs(os.path.join(root, "notarun"))
    assert discover_runs(root) == {"ppo": {0: ppo0, 1: ppo1}}


def test_the_committed_arm_runs_are_not_in_the_free_camera_report():
    root = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "results", "learning")
    runs = discover_runs(root)
    assert "residual-arm" not in runs and "ppo" in runs
