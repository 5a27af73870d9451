"""What a run writes is checked: episodes.csv rows (on write and on resume), JSON files, output paths.

Oracle: a complete run of the runner itself (rows the metrics code measured), damaged one value
at a time the way an editor or a foreign tool would; the untouched run is the reference that
``--repair`` must give back. A successful episode that reports ``final_error_px = nan`` would
otherwise be taken as it is and move the median final error that the summary reports.

JSON: every committed JSON file and every file of a real vs-bench run parse under a parser that
refuses NaN and Infinity (Python's json with ``parse_constant`` raising, as RFC 8259 and jq do).
Output paths: vs-train and vs-perf refuse an ``--out`` they cannot write before their work starts
(the work's first function is replaced by one that fails the test if it is reached).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess

import numpy as np
import pytest

from benchmarks.run.agents import resolve_controllers
from benchmarks.run.results_file import DamagedResults, canonical, read_rows
from benchmarks.run.runner import run_benchmark
from benchmarks.run.suites import Suite
from test_runner_resume import _key, _set_field  # one way to damage a field, one way to compare rows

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
def run_dir(good, tmp_path):  # a copy of the good run, to damage
    shutil.copytree(good, tmp_path / "run")
    return tmp_path / "run"


def _line_of(d, success: bool) -> int:
    """The 1-based line number of the first successful (or failed) row."""
    rows = read_rows(str(d / "episodes.csv"))
    return 2 + next(i for i, r in enumerate(rows) if (r["success"] == "true") == success)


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


# -- JSON: null for a non-finite number, never NaN -----------------------------------------------------------

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _strict(text: str):
    """json.loads that refuses NaN and +-Infinity, as RFC 8259 (and jq, and browsers) do."""
    def refuse(name):
        raise ValueError(f"{name} is not JSON")

    return json.loads(text, parse_constant=refuse)


def test_every_committed_json_file_is_strict_json():
    files = subprocess.run(["git", "ls-files", "*.json"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    assert any(f.startswith("docs/") for f in files) and "docs/results/learning/summary.json" in files
    for f in files:
        with open(os.path.join(ROOT, f), encoding="utf-8") as fh:
            try:
                _strict(fh.read())
            except ValueError as exc:
                pytest.fail(f"{f}: {exc}")


def test_dumps_json_writes_null_for_non_finite_numbers():
    from vs_env._json import dumps_json

    doc = {"nan": math.nan, "inf": -math.inf, "f32": np.float32(np.inf), "arr": np.array([1.5, np.nan]),
           "nested": [{"x": (math.nan, 2)}], "ok": 0.1, "flag": np.bool_(True), "n": np.int64(3)}
    assert _strict(dumps_json(doc)) == {"nan": None, "inf": None, "f32": None, "arr": [1.5, None],
                                        "nested": [{"x": [None, 2]}], "ok": 0.1, "flag": True, "n": 3}
    with pytest.raises(ValueError):  # allow_nan=False: a NaN that escaped the conversion is refused, not written
        dumps_json({"x": object()}, default=lambda o: math.nan)


def test_the_learning_summary_of_one_seed_reads_back_with_null_intervals():
    from benchmarks.report.learning import _markdown, summarise
    from vs_env._json import dumps_json

    with open(os.path.join(ROOT, "docs", "results", "learning", "summary.json")) as f:
        rec = json.load(f)
    one = summarise({"ppo": {0: {"default": 0.5, "large": 0.25}}})
    assert _strict(dumps_json(one))["ppo"]["iqm_ci"] == [None, None]
    assert "n/a (one seed)" in _markdown(rec)  # the committed file, read back with its nulls


def test_a_bench_run_writes_strict_json(tmp_path):
    from benchmarks.cli import bench_main

    out = tmp_path / "bench"
    assert bench_main(["--suite", "roll", "--controllers", "ibvs", "--episodes", "2", "--backend", "serial",
                       "--out", str(out), "--quiet", "--no-figures"]) == 0
    written = sorted(p.name for p in out.glob("*.json"))
    assert {"run.json", "summary.json", "timing.json"} <= set(written)
    for name in written:
        _strict((out / name).read_text())


# -- output paths checked before any work -----------------------------------------------------------------


class _WorkStarted(Exception):
    pass


def _no_work(*args, **kwargs):
    raise _WorkStarted("the work started before the output path was checked")


def _bad_outs(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return {"a file": (str(a_file), "it is a file"),
            "under a file": (str(a_file / "sub"), f"{str(a_file)!r} is a file, not a folder")}


@pytest.mark.parametrize("case", ["a file", "under a file"])
def test_vs_train_refuses_an_unusable_out_before_training(tmp_path, monkeypatch, capsys, case):
    import benchmarks.train as train

    out, words = _bad_outs(tmp_path)[case]
    monkeypatch.setattr(train, "_check", _no_work)  # the first step of the work: checking and building the env
    with pytest.raises(SystemExit) as exc:
        train.main(["--steps", "1", "--out", out])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"cannot write to --out folder {out!r}: {words}" in err, err
    assert not os.path.exists(os.path.join(out, "")), "the check creates nothing"


def test_vs_train_seeds_checks_every_seed_folder_first(tmp_path, monkeypatch, capsys):
    import benchmarks.train as train

    (tmp_path / "run_s1").write_text("x")  # the second seed's folder is a file
    monkeypatch.setattr(train, "_train", _no_work)
    with pytest.raises(SystemExit):
        train.main(["--steps", "1", "--seeds", "0,1", "--out", str(tmp_path / "run")])
    assert f"cannot write to --out folder {str(tmp_path / 'run_s1')!r}" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_vs_train_refuses_a_read_only_folder(tmp_path, monkeypatch, capsys):
    import benchmarks.train as train

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    monkeypatch.setattr(train, "_check", _no_work)
    with pytest.raises(SystemExit):
        train.main(["--steps", "1", "--out", str(ro / "out")])
    assert "Permission denied" in capsys.readouterr().err


@pytest.mark.parametrize("case", ["a folder", "under a file"])
def test_vs_perf_refuses_an_unusable_out_before_measuring(tmp_path, monkeypatch, capsys, case):
    import benchmarks.perf.main as perf
    from benchmarks.cli import perf_main

    out = str(tmp_path) if case == "a folder" else _bad_outs(tmp_path)["under a file"][0]
    monkeypatch.setattr(perf, "run_all", _no_work)
    with pytest.raises(SystemExit) as exc:
        perf_main(["--out", out])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    want = "is a folder: give a file name" if case == "a folder" else "cannot write to the folder of --out"
    assert want in err, err
