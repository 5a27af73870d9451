"""Speed of the environments: steps per second, reset time, renderer limit, lifecycle leak check.

``perf_env()`` returns a dict of figures; ``python -m benchmarks.perf.env`` prints it as JSON.

* Steps per second are timed around ``env.step`` only (resets excluded and
  reported separately as ``reset_ms``), with small seeded random actions
  (uniform in +-0.05), through ``gymnasium.make`` (so with Gymnasium's
  default wrappers), for every registered id with analytic features and for
  the rendered mode at 320x240 and 640x480.
* ``renderer_limit_320x240``: bare ``getCameraImage`` calls per second on the
  camera's own scene: what the rendered mode can at best approach.
* ``PandaReach-v3`` (panda-gym) runs side by side, timed the same way, in an
  interpreter with panda-gym: ``$VS_PANDA_PYTHON``, else the venv that
  ``vs-perf --panda-venv`` creates and caches (``benchmarks.perf.panda_venv``;
  panda-gym pins an older gymnasium, so it cannot share vs-env's environment).
  Otherwise the entry says why it is missing and how to get it.
* ``lifecycle``: RSS growth over 1000 create/close cycles of an env that owns
  PyBullet clients.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

from vs_env._json import dumps_json

__all__ = ["steps_per_second", "perf_env", "panda_reach_steps_per_second"]


def steps_per_second(env, n_steps: int, seed: int = 0, action_scale: float = 0.05) -> dict:
    """Time ``n_steps`` env steps (resets excluded); returns steps/s and the mean reset time."""
    rng = np.random.default_rng(seed)
    shape = env.action_space.shape
    actions = (rng.uniform(-action_scale, action_scale, (n_steps,) + shape)).astype(env.action_space.dtype)
    t0 = time.perf_counter()
    env.reset(seed=seed)
    reset_times = [time.perf_counter() - t0]
    step_time = 0.0
    for k in range(n_steps):
        t = time.perf_counter()
        _, _, term, trunc, _ = env.step(actions[k])
        step_time += time.perf_counter() - t
        if term or trunc:
            t = time.perf_counter()
            env.reset()
            reset_times.append(time.perf_counter() - t)
    return {"steps_per_s": n_steps / step_time, "reset_ms": 1e3 * float(np.mean(reset_times)), "steps": n_steps}


_PANDA_SNIPPET = r"""
import json, sys, time, numpy as np, gymnasium as gym, panda_gym
sys.path.insert(0, {root!r})
from benchmarks.perf.env import steps_per_second
env = gym.make("PandaReach-v3")
out = steps_per_second(env, {n})
out["panda_gym"] = panda_gym.__version__
print(json.dumps(out))
"""


def panda_reach_steps_per_second(n_steps: int = 2000, create_venv: bool = False) -> dict:
    """PandaReach-v3 timed like our envs, in an interpreter that has panda-gym (see the module docstring).

    ``create_venv``: build the cached panda-gym venv if there is none yet (``vs-perf --panda-venv``).
    """
    from benchmarks.perf.panda_venv import clean_env, panda_python

    python, source = panda_python(create=create_venv)
    if python is None:
        return {"unavailable": source}
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    proc = subprocess.run([python, "-c", _PANDA_SNIPPET.format(root=root, n=n_steps)], capture_output=True, text=True,
                          env=clean_env())
    if proc.returncode != 0:
        why = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"
        return {"unavailable": f"panda-gym failed in {source}: {why}"}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["python"] = source
    return out


def renderer_limit(width: int, height: int, n: int = 50) -> float:
    """Bare TinyRenderer frames per second of the eye-in-hand camera's scene."""
    import gymnasium as gym

    from vs_env.sim.rendering import render_camera

    env = gym.make("vs_env/EyeInHand-v0", features="rendered", width=width, height=height).unwrapped
    env.reset(seed=0)
    wMc = env.robot.wMc
    t = time.perf_counter()
    for _ in range(n):
        render_camera(env.camera_sim, env.camera.K, width, height, wMc)
    fps = n / (time.perf_counter() - t)
    env.close()
    return fps


def lifecycle(n: int = 1000) -> dict:
    from vs_env.envs import VisualServoEnv

    def cycles(k):
        for _ in range(k):
            VisualServoEnv(robot="free", render_mode="rgb_array").close()

    cycles(50)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    cycles(n)
    return {
        "cycles": n,
        "rss_growth_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before,
        "ms_per_cycle": 1e3 * (time.perf_counter() - t) / n,
    }


def perf_env(n_steps: int = 20000, n_rendered: int = 200, quick: bool = False, with_lifecycle: bool = True,
             panda_venv: bool = False) -> dict:
    """All speed figures of the environments (see the module docstring). ``quick`` divides the counts by 10.

    ``panda_venv``: create the cached panda-gym venv for the PandaReach-v3 baseline if missing.
    """
    import gymnasium as gym

    import vs_env

    if quick:
        n_steps, n_rendered = max(200, n_steps // 10), max(20, n_rendered // 10)
    out = {"analytic": {}, "rendered": {}}
    for env_id in vs_env.ENV_IDS:
        env = gym.make(env_id)
        n = n_steps if "Free" in env_id else max(200, n_steps // 4)
        out["analytic"][env_id] = steps_per_second(env, n)
        env.close()
    for env_id in ("vs_env/EyeInHand-v0", "vs_env/FreeCamera-v0"):
        for w, h in ((320, 240), (640, 480)):
            env = gym.make(env_id, features="rendered", width=w, height=h)
            out["rendered"][f"{env_id} {w}x{h}"] = steps_per_second(env, n_rendered)
            env.close()
    out["renderer_limit_fps"] = {"320x240": renderer_limit(320, 240), "640x480": renderer_limit(640, 480)}
    # The rendered eye-in-hand mode as a fraction of the bare renderer on the same scene.
    out["rendered_fraction_of_renderer_limit"] = {
        size: out["rendered"][f"vs_env/EyeInHand-v0 {size}"]["steps_per_s"] / fps
        for size, fps in out["renderer_limit_fps"].items()
    }
    out["PandaReach-v3"] = panda_reach_steps_per_second(max(500, n_steps // 10), create_venv=panda_venv)
    ref = out["PandaReach-v3"].get("steps_per_s")
    if ref:
        out["ratio_to_PandaReach"] = {k: v["steps_per_s"] / ref for k, v in out["analytic"].items()}
    if with_lifecycle:
        out["lifecycle"] = lifecycle(100 if quick else 1000)
    out["machine"] = {"cpus": os.cpu_count(), "loadavg_1min": os.getloadavg()[0], "python": sys.version.split()[0]}
    return out


if __name__ == "__main__":
    print(dumps_json(perf_env(quick="--quick" in sys.argv, panda_venv="--panda-venv" in sys.argv), indent=2))
