"""The README's benchmark table is exactly the main job's: the first table of docs/results/default/summary.md,
as written from its summary.json (benchmarks.report.main_job_table)."""

import json
import os

import pytest

from benchmarks.report.main_job_table import README, SUMMARY, readme_table, replace_table, table_from_summary


def test_the_readme_table_is_the_committed_main_job_table():
    if not os.path.exists(SUMMARY):
        pytest.skip("docs/results/default/ is not generated yet: run `vs-bench --out docs/results/default`, then "
                    "`python -m benchmarks.report.main_job_table`")
    with open(SUMMARY) as f:
        table = table_from_summary(json.load(f))
    with open(README) as f:
        assert readme_table(f.read()) == table
    with open(os.path.join(os.path.dirname(SUMMARY), "summary.md")) as f:
        assert table in f.read()  # the very table vs-bench printed and wrote


def test_the_generator_rewrites_only_the_block():
    text = "# x\n\nintro\n<!-- main-job-table -->\nold\n<!-- /main-job-table -->\n\nafter\n"
    new = replace_table(text, "| a |\n|---|")
    assert new == "# x\n\nintro\n<!-- main-job-table -->\n| a |\n|---|\n<!-- /main-job-table -->\n\nafter\n"
    assert readme_table(new) == "| a |\n|---|"
    with pytest.raises(ValueError, match="needs one"):
        readme_table("no markers")
