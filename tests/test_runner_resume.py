"""Resume never trusts a damaged episodes.csv: every damage is named (file, line) or repaired visibly.

Each case starts from a complete run, damages its episodes.csv the way a crash,
an editor or a disk would, and checks that resuming refuses it with a message
naming the file and the line, and that ``repair=True`` re-runs exactly the lost
episodes, ending with the same rows as the undamaged run.
"""

import csv
import math
import shutil

import pytest

from benchmarks.report.summary import summarise
from benchmarks.run.agents import resolve_controllers
from benchmarks.run.results_file import COLUMNS, DamagedResults, load_rows, read_rows
from benchmarks.run.runner import run_benchmark
from benchmarks.run.suites import Suite

SMALL = Suite(
    "test-resume", 1, "vs_env/FreeCamera-v0", "test",
    (("roll 120°", {"rotation_deg": 120.0, "axis": (0, 0, 1), "translation": 0.0}),
     ("general 60°", {"rotation_deg": 60.0, "translation": 0.05})),
    env_kwargs={"time_limit": 1.0, "plan_duration": 0.8}, default_episodes=3,
)
CONTROLLERS = ["planned-ibvs", "ibvs"]


def _run(out, repair=False, log=None):
    return run_benchmark(SMALL, resolve_controllers(CONTROLLERS), str(out), seed=1, backend="serial", progress=False,
                         repair=repair, log=log or (lambda m: None))


def _key(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    out = tmp_path_factory.mktemp("good")
    rows = _run(out)
    assert len(rows) == 6
    return out


@pytest.fixture
def run_dir(good, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(good, d)
    return d


def _lines(d):
    return (d / "episodes.csv").read_text().splitlines(keepends=True)


def _set_field(d, line_no, col, value):
    lines = _lines(d)
    fields = next(csv.reader([lines[line_no - 1]]))
    fields[COLUMNS.index(col)] = value
    lines[line_no - 1] = ",".join(fields) + "\n"
    (d / "episodes.csv").write_text("".join(lines))


def _refused(d, *needles):
    with pytest.raises(DamagedResults) as exc:
        _run(d)
    msg = str(exc.value)
    assert str(d / "episodes.csv") in msg and "--repair" in msg and "--out" in msg
    for n in needles:
        assert n in msg, msg
    return msg


def _repairs_to_the_good_rows(d, good):
    notes = []
    rows = _run(d, repair=True, log=notes.append)
    assert notes and any("left out" in n or "empty" in n for n in notes)  # the repair says what it did
    assert _key(rows) == _key(read_rows(good / "episodes.csv"))
    assert _key(load_rows(str(d / "episodes.csv"), SMALL.episodes(None, 1), CONTROLLERS)[0]) == _key(rows)
    return notes


def test_a_complete_file_resumes_without_rerunning(run_dir, good):
    before = (run_dir / "episodes.csv").read_text()
    rows = _run(run_dir)
    assert (run_dir / "episodes.csv").read_text() == before  # wall times included: nothing was re-run
    assert len(rows) == 6


def test_truncated_last_row(run_dir, good):
    text = (run_dir / "episodes.csv").read_text()
    (run_dir / "episodes.csv").write_text(text[: len(text) - 20])  # cut inside the last row, no line end
    _refused(run_dir, "line 7", "truncated")
    _repairs_to_the_good_rows(run_dir, good)


def test_non_numeric_metric(run_dir, good):
    _set_field(run_dir, 3, "final_error_px", "abc")
    _refused(run_dir, "line 3", "final_error_px = 'abc' is not a number")
    _repairs_to_the_good_rows(run_dir, good)


@pytest.mark.parametrize("col, value, needle", [
    ("success", "maybe", "success = 'maybe' is not true or false"),
    ("final_error_px", "-1e9", "final_error_px = '-1e9' is negative"),
    ("max_tracking_error_px", "inf", "is not finite"),
    ("steps", "12.5", "steps = '12.5' is not a count"),
    ("seed", "123", "seed 123"),
    ("episode", "7", "not an episode index"),
    ("controller", "magic", "controller 'magic' is not part of this run"),
    ("plan_ok", "yes", "plan_ok = 'yes'"),
])
def test_out_of_schema_field(run_dir, good, col, value, needle):
    _set_field(run_dir, 2, col, value)
    _refused(run_dir, "line 2", needle)
    _repairs_to_the_good_rows(run_dir, good)


def test_success_contradicting_termination(run_dir, good):
    rows = read_rows(run_dir / "episodes.csv")
    line = 2 + next(i for i, r in enumerate(rows) if r["success"] == "false")
    _set_field(run_dir, line, "termination", "success")
    _refused(run_dir, f"line {line}", "success = false contradicts termination = success")


def test_duplicated_row_is_not_counted_twice(run_dir, good):
    lines = _lines(run_dir)
    (run_dir / "episodes.csv").write_text("".join(lines + [lines[2]]))
    _refused(run_dir, "line 8", "duplicates line 3")
    _repairs_to_the_good_rows(run_dir, good)


def test_contradictory_duplicate_drops_both_copies_and_reruns(run_dir, good):
    lines = _lines(run_dir)
    fields = next(csv.reader([lines[2]]))
    fields[COLUMNS.index("final_error_px")] = "123.0"
    (run_dir / "episodes.csv").write_text("".join(lines) + ",".join(fields) + "\n")
    _refused(run_dir, "line 8", "with different results")
    notes = _repairs_to_the_good_rows(run_dir, good)
    assert any("contradictory" in n for n in notes)


def test_empty_file(run_dir, good):
    (run_dir / "episodes.csv").write_text("")
    _refused(run_dir, "is empty")
    _repairs_to_the_good_rows(run_dir, good)


def test_missing_header(run_dir, good):
    (run_dir / "episodes.csv").write_text("".join(_lines(run_dir)[1:]))
    _refused(run_dir, "line 1", "header line is missing")
    _repairs_to_the_good_rows(run_dir, good)


@pytest.mark.parametrize("where", ["header", "row"])
def test_binary_garbage(run_dir, good, where):
    data = (run_dir / "episodes.csv").read_bytes()
    at = 100 if where == "header" else data.index(b"\n") + 50
    (run_dir / "episodes.csv").write_bytes(data[:at] + b"\x00\xff\xfe\x81garbage\x00\n" + data[at:])
    _refused(run_dir, "line 1" if where == "header" else "line 2", "binary")
    _repairs_to_the_good_rows(run_dir, good)


def test_a_whole_binary_file(run_dir, good):
    (run_dir / "episodes.csv").write_bytes(bytes(range(256)) * 4)
    _refused(run_dir, "line 1")
    _repairs_to_the_good_rows(run_dir, good)


def test_a_file_of_another_version_is_refused_even_with_repair(run_dir):
    lines = _lines(run_dir)
    old_cols = [c for c in COLUMNS if c not in ("error", "plan_ok")]
    (run_dir / "episodes.csv").write_text(",".join(old_cols) + "\n")
    with pytest.raises(DamagedResults, match="another version of vs-bench .*missing: plan_ok, error"):
        _run(run_dir, repair=True)
    assert lines  # the damaged file was not rewritten
    assert (run_dir / "episodes.csv").read_text() == ",".join(old_cols) + "\n"


def test_repair_keeps_the_original_file(run_dir):
    _set_field(run_dir, 4, "success", "maybe")
    damaged = (run_dir / "episodes.csv").read_text()
    _run(run_dir, repair=True)
    assert (run_dir / "episodes.csv.damaged").read_text() == damaged


def test_a_damaged_run_description_is_refused(run_dir):
    (run_dir / "run.json").write_text("{not json")
    with pytest.raises(DamagedResults, match="run.json is not a run description"):
        _run(run_dir)


def test_nothing_is_written_before_the_checks(run_dir):
    _set_field(run_dir, 2, "success", "maybe")
    before = {p.name: p.read_bytes() for p in run_dir.iterdir()}
    with pytest.raises(DamagedResults):
        _run(run_dir)
    assert {p.name: p.read_bytes() for p in run_dir.iterdir()} == before


# -- never-measured episodes ---------------------------------------------------------------


OMNI = Suite("test-omni", 1, "vs_env/OmniEyeInHand-v0", "test",
             (("general 90° + 0.05 m", {"rotation_deg": 90.0, "translation": 0.05}),),
             env_kwargs={"time_limit": 0.5}, default_episodes=2)


def test_controller_error_episodes_record_nan_and_the_reason(tmp_path):
    # PBVS decomposes a planar homography of a pinhole camera: it cannot servo the unified camera.
    rows = run_benchmark(OMNI, resolve_controllers(["pbvs"]), str(tmp_path), backend="serial", progress=False)
    assert [r["termination"] for r in rows] == ["controller_error"] * 2
    for r in rows:
        assert r["success"] == "false" and "pinhole" in r["error"]
        for m in ("final_error_px", "max_tracking_error_px", "mean_tracking_error_px", "path_length_ratio",
                  "path_length_m", "control_effort", "max_retreat_m"):
            assert math.isnan(float(r[m])), (m, r[m])
    s = summarise(rows)["pbvs"]
    assert s["success_rate"] == 0.0 and s["not_measured"] == 2
    assert s["max_tracking_error_px"]["median"] is None and s["path_length_ratio"]["median"] is None
    # The rows read back as valid on resume.
    assert len(load_rows(str(tmp_path / "episodes.csv"), OMNI.episodes(), ["pbvs"])[0]) == 2


def test_summary_leaves_never_measured_episodes_out_of_medians_but_counts_them_as_failures():
    def row(ep, term, fe):
        r = {c: "0" for c in COLUMNS}
        r.update(controller="a", episode=str(ep), termination=term, success=str(term == "success").lower(),
                 final_error_px=fe, error="")
        return r

    # A controller_error row with a (meaningless) 0 error must not pull the median down.
    rows = [row(0, "success", "0.4"), row(1, "success", "0.6"), row(2, "controller_error", "0.0"),
            row(3, "feature_lost", "200")]
    s = summarise(rows)["a"]
    assert s["episodes"] == 4 and s["successes"] == 2 and s["success_rate"] == 0.5
    assert s["final_error_px"]["n"] == 3 and s["final_error_px"]["median"] == 0.6
    assert s["not_measured"] == 1


def test_a_checkpoint_interrupted_mid_write_leaves_the_previous_complete_file(run_dir, monkeypatch):
    import benchmarks.run.results_file as results_file

    path = run_dir / "episodes.csv"
    before = path.read_text()
    rows = read_rows(path)

    def interrupted(fd):
        raise KeyboardInterrupt  # Ctrl-C (or a crash) after the new rows were written, before the rename

    monkeypatch.setattr(results_file.os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        results_file.write_atomic(str(path), results_file.csv_text(rows[:2]))
    monkeypatch.undo()
    assert path.read_text() == before
    assert len(load_rows(str(path), SMALL.episodes(None, 1), CONTROLLERS)[0]) == 6
