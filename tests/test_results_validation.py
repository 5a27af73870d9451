"""Every row of episodes.csv is checked for type, range and consistency, when written and when resumed.

Oracle: a complete run of the runner itself (rows the metrics code measured), damaged one value
at a time the way an editor or a foreign tool would; the untouched run is the reference that
``--repair`` must give back. A successful episode that reports ``final_error_px = nan`` would
otherwise be taken as it is and move the median final error that the summary reports.
"""

from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest

from benchmarks.run.agents import resolve_controllers
from benchmarks.run.results_file import COLUMNS, DamagedResults, canonical, read_rows
from benchmarks.run.runner import run_benchmark
from benchmarks.run.suites import Suite

SMALL = Suite(
    "test-validation", 1, "vs_env/FreeCamera-v2", "test",
    (("roll 120°", {"rotation_deg": 120.0, "axis": (0, 0, 1), "translation": 0.0}),
     ("general 20°", {"rotation_deg": 20.0, "translation": 0.02})),
    env_kwargs={"time_limit": 3.0, "plan_duration": 1.0, "success_tol_px": 3.0}, default_episodes=3,
)
CONTROLLERS = ["planned-ibvs", "ibvs"]


def _run(out, repair=False):
    return run_benchmark(SMALL, resolve_controllers(CONTROLLERS), str(out), seed=1, backend="serial", progress=False,
                         repair=repair, log=lambda m: None)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    out = tmp_path_factory.mktemp("good")
    rows = _run(out)
    assert {r["success"] for r in rows} == {"true", "false"}  # the cases below need both kinds of row
    return out


@pytest.fixture
def run_dir(good, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(good, d)
    return d


def _line_of(d, success: bool) -> int:
    """The 1-based line number of the first successful (or failed) row."""
    rows = read_rows(str(d / "episodes.csv"))
    return 2 + next(i for i, r in enumerate(rows) if (r["success"] == "true") == success)


def _set_field(d, line_no, col, value):
    lines = (d / "episodes.csv").read_text().splitlines(keepends=True)
    fields = next(csv.reader([lines[line_no - 1]]))
    fields[COLUMNS.index(col)] = value
    lines[line_no - 1] = ",".join(fields) + "\n"
    (d / "episodes.csv").write_text("".join(lines))


def _key(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_a_resumed_success_row_with_a_nan_final_error_is_refused_naming_the_row_and_column(run_dir, good):
    ln = _line_of(run_dir, success=True)
    row = read_rows(str(run_dir / "episodes.csv"))[ln - 2]
    _set_field(run_dir, ln, "final_error_px", "nan")
    with pytest.raises(DamagedResults) as exc:
        _run(run_dir)
    msg = str(exc.value)
    assert f"episodes.csv, line {ln}: ({row['controller']}, episode {row['episode']}) final_error_px is NaN" in msg, msg
    assert "--repair" in msg
    # --repair re-runs that episode: the rows of the undamaged run come back.
    assert _key(_run(run_dir, repair=True)) == _key(read_rows(str(good / "episodes.csv")))


CASES = [  # (row kind, column, damaged value, words of the refusal)
    (True, "convergence_time_s", "nan", "convergence_time_s is NaN in a successful episode"),
    (True, "control_effort", "nan", "control_effort is NaN in a successful episode"),
    (True, "min_depth_m", "nan", "min_depth_m is NaN"),
    (True, "steps", "0", "steps = 0 with termination = success"),
    (True, "error", "boom", "termination = success with error = 'boom'"),
    (True, "visibility_loss_steps", "100000", "visibility_loss_steps = 100000 exceeds steps"),
    (True, "path_length_m", "-0.1", "path_length_m = '-0.1' is negative"),
    (True, "final_error_px", "inf", "final_error_px = 'inf' is not finite"),
    (True, "wall_s", "nan", "wall_s is NaN"),
    (True, "plan_max_v_ratio", "abc", "plan_max_v_ratio = 'abc' is not a number"),
    (False, "convergence_time_s", "0.5", "convergence_time_s = 0.5 in an episode that did not succeed"),
    (False, "max_tracking_error_px", "nan", "max_tracking_error_px is NaN in a measured episode"),
    (False, "termination", "controller_error", "termination = controller_error with error = ''"),
]


@pytest.mark.parametrize("success, col, value, words", CASES)
def test_every_column_is_checked_on_resume(run_dir, success, col, value, words):
    ln = _line_of(run_dir, success)
    _set_field(run_dir, ln, col, value)
    with pytest.raises(DamagedResults, match=f"line {ln}: .*" + words.replace("(", r"\(").replace(")", r"\)")):
        _run(run_dir)


def test_legitimate_nans_are_kept(good):
    # A pure roll barely moves the camera centre (path_length_ratio NaN) and a failed episode has no
    # convergence time: such rows of the real run pass the checks.
    from benchmarks.run.results_file import check_values

    rows = read_rows(str(good / "episodes.csv"))
    assert any(r["path_length_ratio"] == "nan" for r in rows) and any(r["convergence_time_s"] == "nan" for r in rows)
    assert all(check_values(r) is None for r in rows)


def test_a_row_is_checked_before_it_is_written(good):
    row = dict(next(r for r in read_rows(str(good / "episodes.csv")) if r["success"] == "true"))
    assert canonical([row]) == [row]
    row["final_error_px"] = float("nan")
    with pytest.raises(ValueError, match=rf"row of \({row['controller']}, episode {row['episode']}\).*final_error_px is NaN"):
        canonical([row])
    row.update(final_error_px=np.float64(1.0), steps=np.int64(0))
    with pytest.raises(ValueError, match="steps = 0 with termination = success"):
        canonical([row])
