"""The README's benchmark tables are exactly the main job's: the first table of docs/results/default/summary.md
(the default suite) and of docs/results/default/arm/summary.md (the arm), as written from their summary.json
(benchmarks.report.main_job_table)."""

import json
import os
import subprocess
import sys

import pytest

from benchmarks.report.main_job_table import BLOCKS, OUT, README, main, markers, readme_table, replace_table, \
    table_from_summary
from benchmarks.run.suites import MAIN_JOB


@pytest.mark.parametrize("block", BLOCKS)
def test_each_readme_table_is_the_committed_main_job_table(block):
    summary = os.path.join(OUT, block, "summary.json")
    if not os.path.exists(summary):
        pytest.skip(f"{summary} is not generated yet: run `vs-bench --out docs/results/default`, then "
                    "`python -m benchmarks.report.main_job_table`")
    with open(summary) as f:
        doc = json.load(f)
    table = table_from_summary(doc)
    with open(README) as f:
        assert readme_table(f.read(), block) == table
    with open(os.path.join(os.path.dirname(summary), "summary.md")) as f:
        assert table in f.read()  # the very table vs-bench printed and wrote
    # The block holds the suite the main job runs into that folder.
    name = dict((sub, n) for n, sub in MAIN_JOB)[block]
    assert doc["suite"] == name and doc["controllers"]


def test_the_generator_rewrites_only_the_blocks():
    text = "# x\n\nintro\n<!-- main-job-table -->\nold\n<!-- /main-job-table -->\n\nmid\n" \
           "<!-- main-job-table arm -->\nold arm\n<!-- /main-job-table arm -->\nafter\n"
    new = replace_table(replace_table(text, "| a |\n|---|"), "| b |\n|---|", "arm")
    assert new == "# x\n\nintro\n<!-- main-job-table -->\n| a |\n|---|\n<!-- /main-job-table -->\n\nmid\n" \
                  "<!-- main-job-table arm -->\n| b |\n|---|\n<!-- /main-job-table arm -->\nafter\n"
    assert readme_table(new) == "| a |\n|---|" and readme_table(new, "arm") == "| b |\n|---|"
    assert markers("arm") == ("<!-- main-job-table arm -->", "<!-- /main-job-table arm -->")
    with pytest.raises(ValueError, match="needs one"):
        readme_table("no markers")
    with pytest.raises(ValueError, match="needs one <!-- main-job-table arm -->"):
        readme_table(text.replace("<!-- /main-job-table arm -->", ""), "arm")


def test_the_main_job_writes_the_folders_the_tables_are_read_from(tmp_path):
    """``vs-bench`` without ``--suite`` runs every suite of MAIN_JOB into its folder; the generator then writes
    both README blocks from them and ``--check`` agrees; a second run into the same folder resumes (runs nothing)."""
    out = tmp_path / "bench"
    cmd = [sys.executable, "-c", "from benchmarks.cli import bench_main; bench_main()", "--controllers", "ibvs",
           "--episodes", "1", "--backend", "vector", "--no-figures", "--quiet", "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    for name, sub in MAIN_JOB:
        doc = json.loads((out / sub / "summary.json").read_text())
        assert doc["suite"] == name and doc["controllers"]["ibvs"]["episodes"] == 1
    assert json.loads((out / "arm" / "run.json").read_text())["env_id"] == "vs_env/EyeInHand-v2"
    readme = tmp_path / "README.md"
    readme.write_text("".join(f"{b}\nstale\n{e}\n" for b, e in map(markers, BLOCKS)))
    assert main(["--out", str(out), "--readme", str(readme), "--check"]) == 1
    assert main(["--out", str(out), "--readme", str(readme)]) == 0
    assert main(["--out", str(out), "--readme", str(readme), "--check"]) == 0
    text = readme.read_text()
    for sub in BLOCKS:
        assert readme_table(text, sub) in (out / sub / "summary.md").read_text()
    rows = {sub: (out / sub / "episodes.csv").read_text() for sub in BLOCKS}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert {sub: (out / sub / "episodes.csv").read_text() for sub in BLOCKS} == rows


def test_the_main_job_refuses_env_without_a_suite(tmp_path):
    p = subprocess.run([sys.executable, "-c", "from benchmarks.cli import bench_main; bench_main()", "--env",
                        "vs_env/FreeCamera-v2", "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert p.returncode == 2 and "give --suite too" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "o").exists()
