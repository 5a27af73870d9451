"""The README's benchmark table is the main job's table: written from ``docs/results/default/summary.json``.

    vs-bench --out docs/results/default                 # the main job (every agent, the default suite)
    python -m benchmarks.report.main_job_table          # README.md's table from its summary.json
    python -m benchmarks.report.main_job_table --check  # exit 1 if README.md's table is not that table

The table is :func:`benchmarks.report.summary.markdown_table` of the run's summary, the first
table of its ``summary.md``, between the README's markers ``<!-- main-job-table -->`` and
``<!-- /main-job-table -->``. ``tests/test_readme_table.py`` checks that they agree.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from benchmarks.report.summary import markdown_table

__all__ = ["table_from_summary", "readme_table", "replace_table", "BEGIN", "END", "SUMMARY", "README"]

BEGIN, END = "<!-- main-job-table -->", "<!-- /main-job-table -->"
_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
#: Where the main job writes (README's first command) and the README the table goes into.
SUMMARY = os.path.join(_ROOT, "docs", "results", "default", "summary.json")
README = os.path.join(_ROOT, "README.md")


def table_from_summary(doc: dict) -> str:
    """The summary.md table of a run from its summary.json (the same function, on the same numbers)."""
    suite = f"{doc['suite']}@v{doc['suite_version']}" if "suite_version" in doc else doc["suite"]
    return markdown_table(doc["controllers"], suite, doc["env_id"], doc["seed"])


def readme_table(text: str) -> str:
    """The table between the markers of a README's text (ValueError if the markers are missing)."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"the README needs one {BEGIN} ... {END} block")
    return text[text.index(BEGIN) + len(BEGIN): text.index(END)].strip("\n")


def replace_table(text: str, table: str) -> str:
    readme_table(text)  # checks the markers
    return text[: text.index(BEGIN) + len(BEGIN)] + "\n" + table + "\n" + text[text.index(END):]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.report.main_job_table", description=__doc__.splitlines()[0])
    ap.add_argument("--summary", default=SUMMARY, help="the main job's summary.json (default: docs/results/default/)")
    ap.add_argument("--readme", default=README, help="the README to write the table into (default: README.md)")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if the README's table differs")
    a = ap.parse_args(argv)
    try:
        with open(a.summary, encoding="utf-8") as f:
            table = table_from_summary(json.load(f))
        with open(a.readme, encoding="utf-8") as f:
            text = f.read()
        current = readme_table(text)
    except (OSError, ValueError, KeyError) as exc:
        print(f"main_job_table: error: {exc}", file=sys.stderr)
        return 2
    if a.check:
        same = current == table
        print("the README's table is the main job's" if same else f"the README's table differs from {a.summary}")
        return 0 if same else 1
    with open(a.readme, "w", encoding="utf-8") as f:
        f.write(replace_table(text, table))
    print(f"{a.readme}: table written from {a.summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
