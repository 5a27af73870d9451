"""Every learning run evaluated on the unchanged suites, summarised over seeds: ``docs/results/learning.md``.

    python -m benchmarks.report.learning [--runs docs/results/learning] [--episodes N] [--backend process]

A run is a folder ``<algo>_s<seed>`` holding what ``vs-train`` wrote (``policy.zip``,
``train_meta.json``, ``eval.csv``). Each run's final policy runs the v2 ``default`` and
``large`` suites (all their episodes unless ``--episodes``), beside planned-ibvs on the same
episodes; the residual runs and the imitation runs (``vs-train --algo bc`` and PPO fine-tuned from one with
``--init``) also run ``calibration`` (216 episodes), compared with planned-ibvs episode by episode.

Written to ``RUNS/summary.json`` and ``RUNS/summary.md``:

* every seed's success (Wilson 95% interval) on each suite, its env steps and wall time;
* per algorithm, the interquartile mean over (seeds x suites) of the success rates with its
  stratified-bootstrap 95% interval (:func:`benchmarks.report.stats.iqm_interval`, as rliable);
* per algorithm and suite, the IQM over seeds with its bootstrap interval;
* per run on ``calibration``, and on every suite for those runs: the paired success difference against
  planned-ibvs with its bootstrap interval (:func:`benchmarks.report.stats.paired_difference_interval`)
  and McNemar's exact test (:func:`benchmarks.report.stats.compare_paired`).

Episodes are cached under ``RUNS/bench/`` (the runner resumes), so a re-run only computes
what is new.
"""

from __future__ import annotations

import argparse
import json
import os
import re

import numpy as np

from vs_env._json import dump_json

__all__ = ["main", "discover_runs", "summarise"]

SUITES = ("default", "large")
RUN_NAME = re.compile(r"^(?P<algo>[a-z0-9-]+)_s(?P<seed>\d+)$")


def discover_runs(root: str) -> dict:
    """{algo: {seed: run folder}} of the folders ``<algo>_s<seed>`` under ``root`` that hold a policy trained on
    the free camera: the report's suites are free-camera suites, so a policy trained on another id (the arm's
    ``residual-arm_s0``, evaluated on its own camera's suite, docs/learning.md "On the arm") is left out, and so is a
    pixel policy (``pixel-ppo_s0``: its input is the pixel observation, evaluated on ``default-pixels``)."""
    out = {}
    for name in sorted(os.listdir(root)):
        m = RUN_NAME.match(name)
        path = os.path.join(root, name)
        if m and os.path.isfile(os.path.join(path, "policy.zip")) and _free_camera_run(path):
            out.setdefault(m["algo"], {})[int(m["seed"])] = path
    return out


def _free_camera_run(path: str) -> bool:
    try:
        with open(os.path.join(path, "train_meta.json")) as f:
            meta = json.load(f)
    except (OSError, ValueError):
        return True  # no readable record: main() reports it
    return str(meta.get("env_id", "")).startswith("vs_env/FreeCamera") and meta.get("preprocessing") != "pixels-v1"


def _rows(suite_name, spec, out_dir, episodes, backend):
    from benchmarks.run.runner import run_benchmark
    from benchmarks.run.suites import get_suite

    suite = get_suite(suite_name)
    return run_benchmark(suite, [spec], out_dir, episodes, seed=0, backend=backend, progress=False)


def _episode_arrays(rows):
    succ = np.array([r["success"] == "true" for r in rows])
    f = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
    return succ, f("final_error_px"), f("max_tracking_error_px")


def summarise(results: dict) -> dict:
    """Per-algorithm IQM and interval from ``results[algo][seed][suite] = success rate``."""
    from benchmarks.report.stats import iqm, iqm_interval

    out = {}
    for algo, seeds in results.items():
        order = sorted(seeds)
        M = np.array([[seeds[s][k] for k in SUITES] for s in order])
        lo, hi = iqm_interval(M)
        out[algo] = {"seeds": order, "scores": M.tolist(), "iqm": iqm(M), "iqm_ci": [lo, hi],
                     "per_suite": {k: {"iqm": iqm(M[:, j]), "iqm_ci": list(iqm_interval(M[:, j]))} for j, k in enumerate(SUITES)},
                     "best_seed": int(order[int(np.argmax(M[:, 0]))])}
    return out


def main(argv=None) -> int:
    from benchmarks.run.agents import ControllerSpec
    from benchmarks.report.stats import compare_paired, paired_difference_interval, wilson_interval

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="docs/results/learning")
    ap.add_argument("--episodes", type=int, default=None, help="episodes per suite (default: the suite's size)")
    ap.add_argument("--backend", default="process", help="runner backend (default: process)")
    a = ap.parse_args(argv)
    runs = discover_runs(a.runs)
    if not runs:
        raise SystemExit(f"no runs (<algo>_s<seed>/policy.zip) under {a.runs}")
    bench = os.path.join(a.runs, "bench")
    base = ControllerSpec("planned-ibvs")
    record = {"episodes": a.episodes, "runs": {}, "planned-ibvs": {}}
    base_eps = {}  # planned-ibvs's episodes of every suite: the reference row and every paired comparison
    for suite in SUITES + ("calibration",):
        base_eps[suite] = s, _, _ = _episode_arrays(
            _rows(suite, base, os.path.join(bench, "planned-ibvs", suite), a.episodes, a.backend))
        record["planned-ibvs"][suite] = {"n": int(s.size), "successes": int(s.sum()), "ci": wilson_interval(int(s.sum()), s.size)}
    results = {}
    for algo, seeds in runs.items():
        for seed, path in sorted(seeds.items()):
            run = os.path.basename(path)
            with open(os.path.join(path, "train_meta.json")) as f:
                meta = json.load(f)
            spec = ControllerSpec(run, "policy", {}, os.path.abspath(os.path.join(path, "policy.zip")))
            entry = {"algo": algo, "seed": seed, "command": meta["command"], "steps": meta["steps"],
                     "wall_time_s": meta["wall_time_s"], "eval_wall_time_s": meta.get("eval_wall_time_s", 0.0),
                     "time_budget_min": meta.get("time_budget_min"), "suites": {}}
            calibration = meta.get("residual") or meta.get("algo") == "BC" or meta.get("init")
            for suite in SUITES + (("calibration",) if calibration else ()):
                s, fe, te = _episode_arrays(_rows(suite, spec, os.path.join(bench, run, suite), a.episodes, a.backend))
                entry["suites"][suite] = {"n": int(s.size), "successes": int(s.sum()),
                                          "ci": wilson_interval(int(s.sum()), s.size),
                                          "final_error_px_median": float(np.nanmedian(fe)),
                                          "max_tracking_error_px_median": float(np.nanmedian(te))}
                bs, bf, bt = base_eps[suite]
                paired = compare_paired(s, bs, fe, bf, te, bt)
                difference = {"difference": float(s.mean() - bs.mean()), "difference_ci": paired_difference_interval(s, bs)}
                entry["suites"][suite]["versus_planned_ibvs"] = {
                    **difference, "mcnemar_b": paired["success"]["b"], "mcnemar_c": paired["success"]["c"],
                    "p_value": paired["success"]["p_value"], "verdict": paired["verdict"]}
                if suite == "default" and meta.get("policy_is") == "best":
                    # --keep-best chose the checkpoint on default's first episodes: the rest are held out from that choice
                    k = int(meta["best_eval"]["episodes"])
                    p = compare_paired(s[k:], bs[k:], fe[k:], bf[k:], te[k:], bt[k:])
                    entry["suites"][suite]["held_out"] = {
                        "first_episode": k, "n": int(s[k:].size), "successes": int(s[k:].sum()),
                        "planned_ibvs_successes": int(bs[k:].sum()), "difference": float(s[k:].mean() - bs[k:].mean()),
                        "difference_ci": paired_difference_interval(s[k:], bs[k:]), "mcnemar_b": p["success"]["b"],
                        "mcnemar_c": p["success"]["c"], "p_value": p["success"]["p_value"], "verdict": p["verdict"]}
                if suite == "calibration":  # the residual's headline comparison, with every paired test
                    entry["versus_planned_ibvs"] = {**difference, **paired}
            record["runs"][run] = entry
            results.setdefault(algo, {})[seed] = {k: entry["suites"][k]["successes"] / entry["suites"][k]["n"]
                                                  for k in SUITES}
    record["summary"] = summarise(results)
    with open(os.path.join(a.runs, "summary.json"), "w") as f:
        dump_json(record, f, indent=2)
    md = _markdown(record)
    with open(os.path.join(a.runs, "summary.md"), "w") as f:
        f.write(md)
    print(md)
    return 0


def _markdown(rec) -> str:
    pct = lambda x: f"{100 * x:.0f}%"  # noqa: E731
    lines = ["# Learning runs on the unchanged v2 suites", "",
             "Generated by `python -m benchmarks.report.learning`; every seed, final policies, "
             "success with its Wilson 95% interval; training wall time without the evaluations.", "",
             "| run | env steps | training wall (min) | " + " | ".join(f"`{s}` success" for s in SUITES)
             + " | `default` vs planned-ibvs: won/lost, McNemar p |",
             "|---|---|---|" + "---|" * len(SUITES) + "---|"]
    pib = rec["planned-ibvs"]
    lines.append("| planned-ibvs (reference) | - | - | " + " | ".join(
        f"{pib[s]['successes']}/{pib[s]['n']} [{pct(pib[s]['ci'][0])}, {pct(pib[s]['ci'][1])}]" for s in SUITES) + " | |")
    for run, e in rec["runs"].items():
        cells = [f"{e['suites'][s]['successes']}/{e['suites'][s]['n']} [{pct(e['suites'][s]['ci'][0])}, "
                 f"{pct(e['suites'][s]['ci'][1])}]" for s in SUITES]
        train_min = (e["wall_time_s"] - e["eval_wall_time_s"]) / 60
        v = e["suites"]["default"]["versus_planned_ibvs"]
        lines.append(f"| {run} | {e['steps']:,} | {train_min:.1f} | " + " | ".join(cells)
                     + f" | {v['mcnemar_b']}/{v['mcnemar_c']}, {v['p_value']:.2g} |")
    lines += ["", "Per algorithm: interquartile mean of the success rates over (seeds x suites), "
              "stratified-bootstrap 95% interval over seeds.", "",
              "| algorithm | seeds | IQM | 95% interval | " + " | ".join(f"`{k}` IQM [95%]" for k in SUITES)
              + " | best seed (on `default`) |", "|---|---|---|---|" + "---|" * len(SUITES) + "---|"]

    def interval(ci):
        return "n/a (one seed)" if ci[0] is None or ci[0] != ci[0] else f"[{pct(ci[0])}, {pct(ci[1])}]"

    for algo, s in rec["summary"].items():
        per = [f"{pct(s['per_suite'][k]['iqm'])} {interval(s['per_suite'][k]['iqm_ci'])}" for k in SUITES]
        lines.append(f"| {algo} | {len(s['seeds'])} | {pct(s['iqm'])} | {interval(s['iqm_ci'])} | " + " | ".join(per)
                     + f" | {s['best_seed']} |")
    calib = [(run, e) for run, e in rec["runs"].items() if "versus_planned_ibvs" in e]
    if calib:
        lines += ["", "Against planned-ibvs on every suite, paired (same episodes), for the runs that also ran "
                  "`calibration` (difference in success points, bootstrap 95% interval; McNemar's exact test; the "
                  "verdict compares success first, then the final error: a verdict without a significant success difference "
                  "was decided by the final error):", "",
                  "| run | suite | successes | planned-ibvs | difference [95% CI] | McNemar b/c, p | verdict |",
                  "|---|---|---|---|---|---|---|"]
        for run, e in calib:
            for suite in SUITES + ("calibration",):
                v, c, p = e["suites"][suite]["versus_planned_ibvs"], e["suites"][suite], pib[suite]
                lo, hi = v["difference_ci"]
                lines.append(f"| {run} | `{suite}` | {c['successes']}/{c['n']} | {p['successes']}/{p['n']} | "
                             f"{100 * v['difference']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] | "
                             f"{v['mcnemar_b']}/{v['mcnemar_c']}, {v['p_value']:.2g} | {_named(v['verdict'])} |")
                h = c.get("held_out")
                if h:  # the default episodes the best-checkpoint choice did not see
                    lo, hi = h["difference_ci"]
                    lines.append(f"| {run} | `{suite}` held out (episodes {h['first_episode']}+) | {h['successes']}/{h['n']} | "
                                 f"{h['planned_ibvs_successes']}/{h['n']} | {100 * h['difference']:+.1f} [{100 * lo:+.1f}, "
                                 f"{100 * hi:+.1f}] | {h['mcnemar_b']}/{h['mcnemar_c']}, {h['p_value']:.2g} | {_named(h['verdict'])} |")
    return "\n".join(lines) + "\n"


def _named(verdict: str) -> str:
    """compare_paired's verdict with the run as A and planned-ibvs as B, in words."""
    from benchmarks.report.stats import A_BETTER, B_BETTER

    return {A_BETTER: "run better", B_BETTER: "planned-ibvs better"}.get(verdict, verdict)


if __name__ == "__main__":
    raise SystemExit(main())
