"""benchmarks.compare_runs: per-metric differences of two vs-bench episodes.csv files."""

import csv

import pytest

from benchmarks.compare_runs import compare, load_episodes, main

HEADER = ["controller", "episode", "seed", "success", "termination", "final_error_px", "convergence_time_s", "steps", "wall_s"]


def _write(path, rows):
    path.mkdir()
    with open(path / "episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(HEADER)
        w.writerows(rows)
    return str(path)


@pytest.fixture
def runs(tmp_path):
    a = _write(tmp_path / "a", [["ibvs", 0, 7, "true", "success", 0.5, 2.0, 200, 0.1],
                                ["ibvs", 1, 8, "false", "time_limit", 3.0, "nan", 1000, 0.2]])
    b = _write(tmp_path / "b", [["ibvs", 0, 7, "true", "success", 0.5 + 1e-9, 2.0, 200, 0.3],
                                ["ibvs", 1, 8, "false", "time_limit", 3.0, "nan", 1000, 0.4]])
    return a, b


def test_identical_runs_apart_from_wall_clock_are_bit_identical(runs, capsys):
    a, _ = runs
    res = compare(load_episodes(a), load_episodes(a))
    assert res["bit_identical"] and res["numeric"]["final_error_px"]["identical"] == 2
    assert "wall_s" not in res["numeric"]  # timings always differ; not a result
    assert main([a, a, "--exact"]) == 0 and main([a, a, "--bitwise"]) == 0


def test_differences_are_measured_per_metric(runs):
    a, b = runs
    res = compare(load_episodes(a), load_episodes(b))
    fe = res["numeric"]["final_error_px"]
    assert fe["identical"] == 1 and fe["max_abs"] == pytest.approx(1e-9, rel=1e-6)
    assert fe["max_rel"] == pytest.approx(1e-9 / (0.5 + 1e-9), rel=1e-6) and fe["worst_episode"] == "ibvs#0"
    assert res["numeric"]["convergence_time_s"]["identical"] == 2  # nan == nan: neither converged
    assert all(v["differ"] == 0 for v in res["discrete"].values())
    # A float metric 1e-9 apart: not bit-identical, but every column exact across backends agrees.
    assert not res["bit_identical"] and res["exact_identical"]
    assert main([a, b, "--bitwise"]) == 1 and main([a, b, "--exact"]) == 0 and main([a, b]) == 0


def test_a_changed_outcome_is_listed(runs, tmp_path):
    a, _ = runs
    c = _write(tmp_path / "c", [["ibvs", 0, 7, "false", "feature_lost", 9.0, "nan", 150, 0.1],
                                ["ibvs", 2, 8, "false", "time_limit", 3.0, "nan", 1000, 0.2]])
    res = compare(load_episodes(a), load_episodes(c))
    assert res["episodes"] == 1 and res["only_in_a"] == [("ibvs", "1")] and res["only_in_b"] == [("ibvs", "2")]
    assert res["discrete"]["termination"]["episodes"] == ["ibvs#0: success vs feature_lost"]
    assert res["discrete"]["steps"]["differ"] == 1
    assert res["numeric"]["convergence_time_s"]["max_abs"] == float("inf")  # converged in one run only
    assert not res["exact_identical"] and main([a, c, "--exact"]) == 1


def test_a_folder_without_episodes_is_a_clear_error(tmp_path, capsys):
    assert main([str(tmp_path), str(tmp_path)]) == 2
    assert "vs-bench --out" in capsys.readouterr().err
