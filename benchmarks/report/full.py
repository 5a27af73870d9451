"""Run every suite and write one benchmark report (Markdown) with each suite's tables and paired verdicts.

    python -m benchmarks.report.full --out docs/results [--suites default,roll,...|default@v1,...] [--controllers all]

Each suite's raw outputs (episodes.csv, summary.json, summary.md, figures) go to
``OUT/suites/NAME@vN/``; the combined report is ``OUT/benchmark.md``. Per suite it
gives success rates with Wilson 95% intervals, medians with bootstrap 95%
intervals, success split by plan feasibility, and every agent compared with
``planned-ibvs`` on the same episodes (McNemar, Wilcoxon, verdict at 95%).
Reruns resume (finished episodes are kept).
"""

from __future__ import annotations

import argparse
import os
import time

from benchmarks.report.summary import comparison_table, feasibility_table, markdown_table, representative_episodes, \
    write_figures, write_summary
from benchmarks.run.agents import check_specs, resolve_controllers
from benchmarks.run.runner import record_trajectories, run_benchmark
from benchmarks.run.suites import SUITES, get_suite


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/results")
    ap.add_argument("--suites", default=",".join(SUITES), help="suite names (newest version) or NAME@vN")
    ap.add_argument("--controllers", default="all")
    ap.add_argument("--backend", default="auto", help="auto (default: the vector env where there is one), serial, process, ray, vector")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-figures", action="store_true")
    a = ap.parse_args(argv)
    specs = resolve_controllers(a.controllers.split(","))
    check_specs(specs)
    suites = [get_suite(n) for n in a.suites.split(",")]
    command = "python -m benchmarks.report.full --out " + a.out + (
        "" if a.suites == ",".join(SUITES) else f" --suites {a.suites}")
    parts = ["# vs-env benchmark report", "",
             f"Seed {a.seed}, controllers: {', '.join(s.name for s in specs)}. Reproduce with `{command}` "
             "(or one suite with `vs-bench --suite NAME@vN`; compare two agents of finished runs with "
             "`vs-bench compare A B --out DIR...`).", "",
             "Every success rate has its Wilson 95% interval and every median its bootstrap 95% interval "
             "(`benchmarks/report/stats.py`). Episodes an agent could not run (`controller_error`) count as failures and "
             "are left out of the medians. Each suite ends with paired comparisons against `planned-ibvs` on the "
             "same episodes: McNemar's exact test on success, Wilcoxon signed-rank tests on the errors of the "
             "episodes both completed, and a verdict at 95% (success first, then final error; the deciding "
             "endpoint is named).", ""]
    if any(s.version < SUITES[s.name].version for s in suites):
        parts += ["Sections marked `@v1` are first-version suites (4-24 episodes), kept so that older results can "
                  "be reproduced; their wide intervals show how little they can separate. The newest versions are "
                  + ", ".join(f"`{s.key}` ({s.n_default} episodes)" for s in SUITES.values()) + ".", ""]
    for suite in suites:
        out = os.path.join(a.out, "suites", suite.key)
        t0 = time.perf_counter()
        rows = run_benchmark(suite, specs, out, None, a.seed, a.backend, a.workers, progress=True)
        wall = time.perf_counter() - t0
        doc = write_summary(out, rows, suite.name, suite.env_id, a.seed,
                            extra={"suite_version": suite.version, "wall_s": wall})
        if not a.no_figures:
            trajs = record_trajectories(specs, representative_episodes(rows), suite, suite.n_default, a.seed)
            write_figures(out, rows, doc["controllers"], trajs, f"suite {suite.key} on {suite.env_id}")
        parts += [f"## `{suite.key}`: {suite.description}", "",
                  markdown_table(doc["controllers"], suite.key, suite.env_id, a.seed), "",
                  feasibility_table(doc["controllers"]), "", comparison_table(rows, list(doc["controllers"])), ""]
        print(f"{suite.key}: {len(rows)} episodes, {wall:.0f} s (finished episodes of an earlier run are kept)")
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "benchmark.md"), "w") as f:
        f.write("\n".join(parts))
    print(f"written {os.path.join(a.out, 'benchmark.md')}")


if __name__ == "__main__":
    main()
