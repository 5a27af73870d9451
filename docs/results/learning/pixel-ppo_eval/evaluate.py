"""The pixel PPO seeds on default's 200 episodes with pixel observations (``default-pixels@v2``), and what they learn.

    PYTHONPATH=$PWD python docs/results/learning/pixel-ppo_eval/evaluate.py OUT NAME=POLICY.zip[,NAME=POLICY.zip...] [EPISODES]

Runs each policy with the benchmark's vector backend (``run_task_vector``, the rows vs-bench writes to
episodes.csv) keeping each episode's goal-error series, and planned-ibvs on ``default@v2`` (feature
observations; the same episodes) as the reference. Writes OUT/episodes_<name>.csv and OUT/summary.{json,md}:
success (Wilson 95%), terminations, the goal error at the episode's end (10 s unless it ended earlier), the
smallest goal error reached, the share of episodes that ever came within 10 px and the steps (100 Hz) to the
first 10 px, and McNemar's exact test against planned-ibvs.
"""
import csv
import json
import os
import sys
import time

import numpy as np

from benchmarks.report.stats import mcnemar_exact, wilson_interval
from benchmarks.run.agents import ControllerSpec
from benchmarks.run.suites import get_suite
from benchmarks.run.vector_backend import run_task_vector


def run(spec, suite, n):
    eps = suite.episodes(n)
    t0 = time.perf_counter()
    res = run_task_vector(spec, eps, suite.env_id, suite.env_kwargs, keep=True)
    return [r for r, _ in res], [t for _, t in res], time.perf_counter() - t0


def describe(name, rows, trajs, wall):
    term = [r["termination"] for r in rows]
    succ = np.array([r["success"] in ("true", True) for r in rows])
    final = np.array([float(r["final_error_px"]) for r in rows])
    errs = [np.asarray(t["error_px"], float) if t is not None else np.array([np.nan]) for t in trajs]
    first10 = [int(np.argmax(e <= 10.0)) if np.any(e <= 10.0) else None for e in errs]
    reached = [f for f in first10 if f is not None]
    k, n = int(succ.sum()), len(rows)
    lo, hi = wilson_interval(k, n)
    e0 = np.array([e[0] for e in errs])
    return {
        "name": name, "episodes": n, "successes": k, "success_ci95": [lo, hi],
        "terminations": {t: term.count(t) for t in sorted(set(term))},
        "initial_error_px_median": float(np.nanmedian(e0)),
        "final_error_px_median": float(np.nanmedian(final)), "final_error_px_quartiles": np.nanpercentile(final, [25, 75]).tolist(),
        "min_error_px_median": float(np.nanmedian([np.nanmin(e) for e in errs])),
        "final_below_initial": int(np.sum(final < e0)),
        "reached_10px": len(reached),
        "steps_to_10px_median": None if not reached else float(np.median(reached)),
        "steps_to_10px_quartiles": None if not reached else np.percentile(reached, [25, 75]).tolist(),
        "wall_s": round(wall, 1),
    }, succ


def main():
    out = sys.argv[1]
    pols = [x.split("=", 1) for x in sys.argv[2].split(",")]
    n = int(sys.argv[3]) if len(sys.argv) > 3 else None
    os.makedirs(out, exist_ok=True)
    up0 = os.popen("uptime").read().strip()
    ref_rows, ref_trajs, ref_wall = run(ControllerSpec("planned-ibvs"), get_suite("default@v2"), n)
    ref, ref_succ = describe("planned-ibvs (default@v2, features)", ref_rows, ref_trajs, ref_wall)
    results = [ref]
    suite = get_suite("default-pixels")
    for name, path in pols:
        rows, trajs, wall = run(ControllerSpec(name, "policy", {}, os.path.abspath(path)), suite, n)
        with open(os.path.join(out, f"episodes_{name}.csv"), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        d, succ = describe(name, rows, trajs, wall)
        d["vs_planned_ibvs"] = mcnemar_exact(succ, ref_succ)
        results.append(d)
    doc = {"suite": suite.key, "reference_suite": "default@v2", "uptime": {"start": up0, "end": os.popen("uptime").read().strip()},
           "results": results}
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(doc, f, indent=2, default=float)
    lines = [f"`{suite.key}` (default@v2's episodes, 84x84 pixel observations); planned-ibvs on `default@v2`.", "",
             "| agent | success [95% CI] | terminations | goal error at the end (px, median [IQR]) | smallest error (median) | "
             "ended below its start | came within 10 px | steps to the first 10 px (median [IQR]) | vs planned-ibvs b/c, p |",
             "|---|---|---|---|---|---|---|---|---|"]
    for d in results:
        mc = d.get("vs_planned_ibvs")
        q = d["final_error_px_quartiles"]
        s10 = "-" if d["steps_to_10px_median"] is None else f"{d['steps_to_10px_median']:.0f} [{d['steps_to_10px_quartiles'][0]:.0f}, {d['steps_to_10px_quartiles'][1]:.0f}]"
        lines.append(f"| `{d['name']}` | {d['successes']}/{d['episodes']} [{100*d['success_ci95'][0]:.0f}%, {100*d['success_ci95'][1]:.0f}%] | "
                     + ", ".join(f"{k} {v}" for k, v in d["terminations"].items())
                     + f" | {d['final_error_px_median']:.1f} [{q[0]:.1f}, {q[1]:.1f}] | {d['min_error_px_median']:.1f} | "
                     f"{d['final_below_initial']}/{d['episodes']} | {d['reached_10px']}/{d['episodes']} | {s10} | "
                     + ("" if mc is None else f"{mc['b']}/{mc['c']}, {mc['p_value']:.2g}") + " |")
    lines += ["", f"uptime at the start: {up0}", f"uptime at the end: {doc['uptime']['end']}"]
    open(os.path.join(out, "summary.md"), "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
