"""The shipped pretrained policies: they load, act deterministically, reach their recorded figures, transfer to the arm.

The figures are measured by the benchmark's own runner on the v2 ``default`` suite's first
``kernel_figures.EPISODES`` episodes (FreeCamera-v1, serial backend, seed 0) under each OpenBLAS
kernel, and recorded beside each policy (``controllers/policies/<stem>.kernels.json``, written by
``tests/kernel_figures.py``). A from-scratch policy's figure depends on the CPU's BLAS kernels
(docs/reproducibility.md), so a run must land within the range over the recorded kernels, widened
by the cross-kernel spread: ``kernel_figures.accepted_range``.
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest

import vs_env  # noqa: F401
from benchmarks.run.agents import resolve_controllers
from controllers.learning.agent import LearnedAgent, shipped_policies
from kernel_figures import EPISODES as N_EPISODES
from kernel_figures import accepted_range, load_record, measure, run_rows

SHIPPED = shipped_policies()


def _run(name, tmp_path, env_id=None, episodes=N_EPISODES):
    return run_rows(name, str(tmp_path / name), episodes, env_id)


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


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_policy_lands_within_its_recorded_cross_kernel_range(name):
    """Successes and median final error within the recorded kernels' range, widened by their spread.

    Meaningful, not merely wide: the record is of this very policy file (sha256), covers both kernel
    families, and a different or broken policy moves the figures by far more than the margin.
    """
    record = load_record(name)
    got = measure(name)
    assert got["episodes"] == N_EPISODES
    seen = {ct: (k["loaded"], k["successes"], round(k["median_final_error_px"], 6))
            for ct, k in record["kernels"].items() if "loaded" in k}
    for key in ("successes", "median_final_error_px"):
        lo, hi = accepted_range(record, key)
        assert lo <= got[key] <= hi, (f"{name} under OpenBLAS {got['loaded']}: {key} {got[key]:.6g}, accepted "
                                      f"[{lo:.6g}, {hi:.6g}]; recorded (loaded, successes, median): {seen}")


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


def test_the_loaded_kernel_is_the_one_openblas_reports():
    """kernel_figures.loaded_kernel() against OpenBLAS's own report (OPENBLAS_VERBOSE=2 prints "Core: X" at load)."""
    import subprocess
    import sys

    for ct in ("Sandybridge", "Haswell"):
        env = dict(os.environ, OPENBLAS_CORETYPE=ct, OPENBLAS_VERBOSE="2")
        p = subprocess.run([sys.executable, "-c", "import kernel_figures as k; print('loaded', k.loaded_kernel())"],
                           env=env, capture_output=True, text=True, cwd=os.path.dirname(__file__))
        if p.returncode != 0:  # a kernel this CPU cannot execute
            continue
        reported = {ln.split()[1] for ln in (p.stdout + p.stderr).split("\n") if ln.startswith("Core: ")}
        if not reported:
            pytest.skip("numpy is not on a DYNAMIC_ARCH OpenBLAS: it reports no kernel")
        assert f"loaded {ct}" in p.stdout and ct in reported, p.stdout + p.stderr


def _record(kernels, sha=None, name="ppo"):
    import kernel_figures as k

    return {"policy_sha256": sha or k.sha256(k.policy_file(name)), "suite": k.SUITE, "episodes": k.EPISODES,
            "seed": k.SEED, "kernels": kernels}


def test_accepted_range_is_the_recorded_range_widened_by_its_spread():
    import kernel_figures as k

    rec = _record({"Prescott": {"loaded": "Katmai", "successes": 1, "median_final_error_px": 5.0},
                   "Haswell": {"loaded": "Haswell", "successes": 2, "median_final_error_px": 4.0},
                   "SkylakeX": {"skipped": "signal 4"}})
    assert k.accepted_range(rec, "successes") == (0, 3)
    assert k.accepted_range(rec, "median_final_error_px") == (3.0, 6.0)
    # Kernels that agree: the margin is MIN_REL of the figure, not zero; successes exactly.
    rec = _record({"Prescott": {"loaded": "Katmai", "successes": 10, "median_final_error_px": 0.25},
                   "Haswell": {"loaded": "Haswell", "successes": 10, "median_final_error_px": 0.25}})
    assert k.accepted_range(rec, "successes") == (10, 10)
    assert k.accepted_range(rec, "median_final_error_px") == pytest.approx((0.25 * (1 - k.MIN_REL), 0.25 * (1 + k.MIN_REL)))


def test_a_record_of_another_policy_or_of_one_kernel_family_is_refused(tmp_path, monkeypatch):
    import json

    import kernel_figures as k

    both = {"Prescott": {"loaded": "Katmai", "successes": 1, "median_final_error_px": 5.0},
            "Zen": {"loaded": "Haswell", "successes": 2, "median_final_error_px": 4.0}}
    path = tmp_path / "ppo.kernels.json"
    monkeypatch.setattr(k, "record_path", lambda name: str(path))
    with pytest.raises(ValueError, match="no record"):
        k.load_record("ppo")
    for rec, why in [(_record(both, sha="0" * 64), "another policy file"),
                     (_record({"Haswell": both["Zen"]}), r"covers the kernel families \['avx2'\] only"),
                     (dict(_record(both), episodes=3), "another run")]:
        path.write_text(json.dumps(rec))
        with pytest.raises(ValueError, match=why):
            k.load_record("ppo")
    path.write_text(json.dumps(_record(both)))
    assert k.load_record("ppo")["kernels"] == both
