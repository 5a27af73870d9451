"""``vs-perf``: every speed figure of the project in one run, each beside its same-run baseline.

* planner: closed-form plan + evaluation vs a per-instant scipy pose + projection loop;
* environment steps/s (analytic, rendered) vs panda-gym's PandaReach-v3 when installable,
  and the renderer's own limit;
* controller latency (act() for 8 points);
* catadioptric planner (100 points, 20 conics, 1,000 instants);
* benchmark episodes/s: the process-pool backend vs the serial one.
"""

from __future__ import annotations

import importlib
import os
import tempfile
import time

__all__ = ["run_all", "bench_throughput"]


def bench_throughput(episodes: int = 20, workers: int | None = None) -> dict:
    """Episodes/s of the runner on the default suite (planned-ibvs and ibvs): process pool vs serial.

    The process pool starts fresh interpreters (spawn), which costs about a second each, so
    it pays off from a few dozen episodes on; the figure includes that start-up.
    """
    from benchmarks.runner import resolve_controllers, run_benchmark
    from benchmarks.suites import get_suite

    suite, specs = get_suite("default"), resolve_controllers(["planned-ibvs", "ibvs"])
    out = {}
    for backend in ("serial", "process"):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            run_benchmark(suite, specs, d, episodes, 0, backend, workers, progress=False)
            out[f"{backend}_episodes_per_s"] = len(specs) * episodes / (time.perf_counter() - t0)
    out["process_speedup"] = out["process_episodes_per_s"] / out["serial_episodes_per_s"]
    out["workers"] = workers or os.cpu_count()
    return out


def _optional(module: str, fn: str, **kw):
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        return {"unavailable": str(exc)}
    return getattr(mod, fn)(**kw)


def run_all(quick: bool = False) -> dict:
    from benchmarks.perf_planner import run as planner

    res = {"planner": planner()}
    res["environment"] = _optional("benchmarks.perf_env", "perf_env", quick=quick, with_lifecycle=not quick)
    res["controllers"] = _optional("benchmarks.perf_controllers", "run")
    res["catadioptric_planner"] = _optional("benchmarks.perf_catadioptric", "run")
    res["benchmark"] = bench_throughput(episodes=10 if quick else 20)
    return res
