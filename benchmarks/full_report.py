"""Run every suite and write one benchmark report (Markdown) with each suite's table.

    python -m benchmarks.full_report --out docs/results [--suites default,roll,...] [--controllers all]

Each suite's raw outputs (episodes.csv, summary.json, figures) go to
``OUT/suites/NAME/``; the combined report is ``OUT/benchmark.md``. Reruns resume.
"""

from __future__ import annotations

import argparse
import os
import time

from benchmarks.report import markdown_table, write_figures, write_summary
from benchmarks.runner import resolve_controllers, run_benchmark
from benchmarks.suites import SUITES, get_suite


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/results")
    ap.add_argument("--suites", default=",".join(SUITES))
    ap.add_argument("--controllers", default="all")
    ap.add_argument("--backend", default="process")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    specs = resolve_controllers(a.controllers.split(","))
    parts = ["# vs-env benchmark report", "",
             f"Every suite, seed {a.seed}, controllers: {', '.join(s.name for s in specs)}. "
             "Reproduce with `python -m benchmarks.full_report --out docs/results` "
             "(or one suite with `vs-bench --suite NAME`).", ""]
    for name in a.suites.split(","):
        suite = get_suite(name)
        out = os.path.join(a.out, "suites", name)
        t0 = time.perf_counter()
        rows = run_benchmark(suite, specs, out, None, a.seed, a.backend, a.workers, progress=True)
        doc = write_summary(out, rows, suite.name, suite.env_id, a.seed, extra={"suite_version": suite.version})
        write_figures(out, rows, doc["controllers"])
        parts += [f"## `{name}`: {suite.description}", "",
                  markdown_table(doc["controllers"], suite.name, suite.env_id, a.seed), ""]
        print(f"{name}: {len(rows)} episodes, {time.perf_counter() - t0:.0f} s (finished episodes of an earlier run are kept)")
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "benchmark.md"), "w") as f:
        f.write("\n".join(parts))
    print(f"written {os.path.join(a.out, 'benchmark.md')}")


if __name__ == "__main__":
    main()
