"""``vs-perf``: every speed figure of the project in one run, each beside its same-run baseline.

* planner: closed-form plan + evaluation vs a per-instant scipy pose + projection loop;
* environment steps/s (analytic, rendered) vs panda-gym's PandaReach-v3 when installable,
  and the renderer's own limit;
* controller latency (act() for 8 points);
* catadioptric planner (100 points, 20 conics, 1,000 instants);
* benchmark episodes/s: the process-pool backend vs the serial one;
* the native vector env (B = 1,024) against the single env, batched resets, SB3 PPO on
  ``make_sb3_vec_env`` against ``SubprocVecEnv``, memory at B = 4,096 (:mod:`benchmarks.perf_vector`);
* the batched planner against ``plan_image_path`` per env (:mod:`benchmarks.perf_planner_batch`).
"""

from __future__ import annotations

import importlib
import os
import tempfile
import time

__all__ = ["run_all", "bench_throughput", "format_table"]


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


def run_all(quick: bool = False, panda_venv: bool = False) -> dict:
    """Every figure; ``panda_venv`` creates the cached panda-gym venv for the PandaReach-v3 baseline if missing."""
    from benchmarks.perf_planner import run as planner

    res = {"planner": planner()}
    res["environment"] = _optional("benchmarks.perf_env", "perf_env", quick=quick, with_lifecycle=not quick,
                                   panda_venv=panda_venv)
    res["controllers"] = _optional("benchmarks.perf_controllers", "run")
    res["catadioptric_planner"] = _optional("benchmarks.perf_catadioptric", "run")
    res["benchmark"] = bench_throughput(episodes=10 if quick else 20)
    res["vector_env"] = _optional("benchmarks.perf_vector", "perf_vector", quick=quick)
    res["batched_planner"] = _optional("benchmarks.perf_planner_batch", "run", batch=256 if quick else 1024)
    res["planar_renderer"] = _optional("benchmarks.perf_render", "run", quick=quick)
    return res


def _fmt(v) -> str:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if isinstance(v, int) or float(v).is_integer() and abs(v) < 1e15:
        return f"{int(v):,}"
    return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.3g}"


def format_table(res: dict, width: int = 44) -> str:
    """``run_all``'s figures as indented text: one line per group of plain figures, a heading per nested group.

    >>> print(format_table({"planner": {"plan_s": 0.00298, "speedup": 5.25}, "PandaReach-v3": {"unavailable": "why"}}))
    planner                                       plan_s 0.00298 | speedup 5.25
    PandaReach-v3                                 unavailable: why
    """
    lines = []

    def walk(name, v, depth):
        label = "  " * depth + str(name)
        if not isinstance(v, dict):
            lines.append(f"{label:<{width}}  {_fmt(v)}")
        elif "unavailable" in v:
            lines.append(f"{label:<{width}}  unavailable: {v['unavailable']}")
        elif all(not isinstance(x, dict) for x in v.values()):
            pairs = [f"{k} {_fmt(x)}" for k, x in v.items()]
            for i in range(0, len(pairs), 4):  # four figures a line
                lines.append(f"{label if i == 0 else '':<{width}}  " + " | ".join(pairs[i:i + 4]))
        else:
            lines.append(label)
            for k, x in v.items():
                walk(k, x, depth + 1)

    for k, v in res.items():
        walk(k, v, 0)
    return "\n".join(lines)
