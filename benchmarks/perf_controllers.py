"""Controller latency: ``act()`` on one observation of 8 points (the ``plane8`` target).

For every registered controller, the time of one ``act(observation)`` on a
FreeCamera-v0 observation (8 coplanar points, a 90° motion with translation),
best and median over repeated calls; and ``predict`` on a batch of 8 such
observations, per observation.

    python -m benchmarks.perf_controllers
"""

from __future__ import annotations

import json
import time

import gymnasium
import numpy as np

import vs_env  # noqa: F401  (registers the ids)
from controllers import CONTROLLERS, make_controller


def _times(fn, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def run(n_calls: int = 2000, batch: int = 8, seed: int = 0) -> dict:
    env = gymnasium.make("vs_env/FreeCamera-v0", target="plane8")
    obs, info = env.reset(seed=seed, options={"rotation_deg": 90.0, "translation": 0.05})
    n_points = len(obs["visible"])
    batch_obs = {k: np.repeat(v[None], batch, axis=0) for k, v in obs.items()}
    result = {"points": n_points, "calls": n_calls, "batch": batch, "controllers": {}}
    for name in CONTROLLERS:
        agent = make_controller(name)
        agent.reset(obs, info)
        for _ in range(50):  # warm-up (imports, caches)
            agent.act(obs)
        t = _times(lambda: agent.act(obs), n_calls) * 1e6
        batched = make_controller(name)
        batched.reset(batch_obs, [info] * batch)
        tb = _times(lambda: batched.predict(batch_obs), max(n_calls // batch, 20)) * 1e6 / batch
        result["controllers"][name] = {
            "act_best_us": float(t.min()),
            "act_median_us": float(np.median(t)),
            "act_p99_us": float(np.percentile(t, 99)),
            "predict_batched_median_us_per_obs": float(np.median(tb)),
        }
    env.close()
    return result


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
