"""Controller latency: ``act()`` on one observation of 8 points, and per sub-env on a batch of 1,024.

For every registered controller:

* ``act_*_us``: one ``act(observation)`` on a FreeCamera-v0 observation (the
  ``plane8`` target: 8 coplanar points, a 90° motion with translation), best,
  median and 99th percentile over repeated calls;
* ``batch_act_*_us_per_env``: one ``act`` on a batch of ``batch`` (default
  1,024) observations from distinct seeded episodes (each sub-env with its
  own assumed camera and d-hat*), divided by ``batch``: the cost of the agent
  inside a vector env's step;
* ``numpy_pinv_us``: ``np.linalg.pinv`` of one (16, 6) matrix on this machine,
  the floor of a law that pseudo-inverts L-hat once per act; and
  ``numpy_pinv_stack_us_per_env``: ``np.linalg.pinv`` of a (batch, 16, 6)
  stack, per matrix, the floor of the batched act.

    python -m benchmarks.perf.controllers
"""

from __future__ import annotations

import time

import gymnasium
import numpy as np

import vs_env  # noqa: F401  (registers the ids)
from controllers import CONTROLLERS, make_controller
from vs_env._json import dumps_json

#: Distinct seeded episodes the batch is tiled from (each with its own calibration and depth errors).
DISTINCT_SCENES = 32


def _times(fn, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def _batch(env, batch: int, seed: int) -> tuple[dict, list]:
    """``batch`` observations (B, .) and their reset infos, tiled from DISTINCT_SCENES seeded episodes."""
    scenes = []
    for k in range(min(batch, DISTINCT_SCENES)):
        opts = {"rotation_deg": 20.0 + 5.0 * k, "translation": 0.05, "calibration_error": 0.2, "depth_error": 1.2}
        scenes.append(env.reset(seed=seed + k, options=opts))
    pick = [scenes[i % len(scenes)] for i in range(batch)]
    obs = {key: np.stack([o[key] for o, _ in pick]) for key in pick[0][0]}
    return obs, [info for _, info in pick]


def run(n_calls: int = 2000, batch: int = 1024, batch_calls: int = 20, seed: int = 0) -> dict:
    env = gymnasium.make("vs_env/FreeCamera-v0", target="plane8")
    obs, info = env.reset(seed=seed, options={"rotation_deg": 90.0, "translation": 0.05})
    n_points = len(obs["visible"])
    batch_obs, batch_infos = _batch(env, batch, seed)
    L = np.random.default_rng(seed).normal(size=(2 * n_points, 6))
    tp = _times(lambda: np.linalg.pinv(L, rtol=1e-6), n_calls) * 1e6
    L_stack = np.random.default_rng(seed).normal(size=(batch, 2 * n_points, 6))
    tps = _times(lambda: np.linalg.pinv(L_stack, rtol=1e-6), batch_calls) * 1e6 / batch
    result = {"points": n_points, "calls": n_calls, "batch": batch, "numpy_pinv_us": float(np.median(tp)),
              "numpy_pinv_stack_us_per_env": float(np.median(tps)), "controllers": {}}
    for name in CONTROLLERS:
        agent = make_controller(name)
        agent.reset(obs, info)
        for _ in range(50):  # warm-up (imports, caches)
            agent.act(obs)
        t = _times(lambda: agent.act(obs), n_calls) * 1e6
        batched = make_controller(name)
        batched.reset(batch_obs, batch_infos)
        batched.act(batch_obs)
        tb = _times(lambda: batched.act(batch_obs), batch_calls) * 1e6 / batch
        result["controllers"][name] = {
            "act_best_us": float(t.min()),
            "act_median_us": float(np.median(t)),
            "act_p99_us": float(np.percentile(t, 99)),
            "batch_act_best_us_per_env": float(tb.min()),
            "batch_act_median_us_per_env": float(np.median(tb)),
        }
    env.close()
    return result


if __name__ == "__main__":
    print(dumps_json(run(), indent=2))
