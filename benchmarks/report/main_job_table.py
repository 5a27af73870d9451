"""The README's benchmark tables are the main job's tables: written from ``docs/results/default/``.

    vs-bench --out docs/results/default                 # the main job: default suite into OUT/, arm into OUT/arm/
    python -m benchmarks.report.main_job_table          # README.md's two tables from their summary.json
    python -m benchmarks.report.main_job_table --check  # exit 1 if a README table is not its run's table

Each table is :func:`benchmarks.report.summary.markdown_table` of one suite's summary, the first
table of its ``summary.md``, between the README's markers: the default suite's (``OUT/summary.json``)
between ``<!-- main-job-table -->`` and ``<!-- /main-job-table -->``, the arm's
(``OUT/arm/summary.json``) between ``<!-- main-job-table arm -->`` and ``<!-- /main-job-table arm -->``
(the folders of :data:`benchmarks.run.suites.MAIN_JOB`). ``tests/test_readme_table.py`` checks that they agree.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from benchmarks.report.summary import markdown_table
from benchmarks.run.suites import MAIN_JOB

__all__ = ["table_from_summary", "readme_table", "replace_table", "markers", "BEGIN", "END", "BLOCKS", "OUT",
           "SUMMARY", "README"]

BEGIN, END = "<!-- main-job-table -->", "<!-- /main-job-table -->"
_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
#: The committed main-job run (README's tables come from it) and the README the tables go into.
OUT = os.path.join(_ROOT, "docs", "results", "default")
SUMMARY = os.path.join(OUT, "summary.json")
README = os.path.join(_ROOT, "README.md")
#: The README's blocks, one per suite of the main job, each named by the sub-folder of OUT its summary.json is in
#: ("" is the default suite's, in OUT itself).
BLOCKS = tuple(sub for _, sub in MAIN_JOB)


def markers(block: str = "", kind: str = "main-job-table") -> tuple[str, str]:
    """The begin and end markers of a generated block of a Markdown page (``block`` "" is the README's default-suite
    table; other pages name their blocks with their own ``kind``)."""
    tag = f"{kind} {block}".strip()
    return f"<!-- {tag} -->", f"<!-- /{tag} -->"


def table_from_summary(doc: dict) -> str:
    """The summary.md table of a run from its summary.json (the same function, on the same numbers)."""
    suite = f"{doc['suite']}@v{doc['suite_version']}" if "suite_version" in doc else doc["suite"]
    return markdown_table(doc["controllers"], suite, doc["env_id"], doc["seed"])


def readme_table(text: str, block: str = "", kind: str = "main-job-table") -> str:
    """The table between a block's markers in a README's text (ValueError if the markers are missing)."""
    begin, end = markers(block, kind)
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"the README needs one {begin} ... {end} block")
    return text[text.index(begin) + len(begin): text.index(end)].strip("\n")


def replace_table(text: str, table: str, block: str = "", kind: str = "main-job-table") -> str:
    readme_table(text, block, kind)  # checks the markers
    begin, end = markers(block, kind)
    return text[: text.index(begin) + len(begin)] + "\n" + table + "\n" + text[text.index(end):]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.report.main_job_table", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=OUT, help="the main job's output folder (default: docs/results/default/)")
    ap.add_argument("--readme", default=README, help="the README to write the tables into (default: README.md)")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a README table differs")
    a = ap.parse_args(argv)
    try:
        with open(a.readme, encoding="utf-8") as f:
            text = f.read()
        tables = {}
        for block in BLOCKS:
            with open(os.path.join(a.out, block, "summary.json"), encoding="utf-8") as f:
                tables[block] = table_from_summary(json.load(f))
            readme_table(text, block)
    except (OSError, ValueError, KeyError) as exc:
        print(f"main_job_table: error: {exc}", file=sys.stderr)
        return 2
    if a.check:
        differ = [os.path.join(a.out, block, "summary.json") for block in BLOCKS
                  if readme_table(text, block) != tables[block]]
        print(f"the README's tables differ from {', '.join(differ)}" if differ else "the README's tables are the main job's")
        return 1 if differ else 0
    for block, table in tables.items():
        text = replace_table(text, table, block)
    with open(a.readme, "w", encoding="utf-8") as f:
        f.write(text)
    print(f"{a.readme}: {len(tables)} tables written from {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
