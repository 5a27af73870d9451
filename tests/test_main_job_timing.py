"""The main job's timing files: ``OUT/main_job.json`` (the whole wall time) and each half's ``timing.json``,
read by ``benchmarks.perf.main_job`` into one table per half.

Oracles: the rows of each half's ``episodes.csv`` (the per-agent sums) and the clock around the call.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from benchmarks.cli import bench_main
from benchmarks.perf.main_job import main, main_job_tables
from benchmarks.run import suites
from benchmarks.run.suites import Suite

TINY = Suite("test-main-job", 1, "vs_env/FreeCamera-v1", "test",
             (("general 60°", {"rotation_deg": 60.0, "translation": 0.05}),),
             env_kwargs={"time_limit": 0.3, "plan_duration": 0.3}, default_episodes=2)


def test_the_main_job_records_its_wall_and_the_tables_cover_both_halves(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(suites.SUITE_VERSIONS, TINY.key, TINY)
    monkeypatch.setattr(suites, "MAIN_JOB", ((TINY.key, ""), (TINY.key, "arm")))
    out = tmp_path / "o"
    t0 = time.perf_counter()
    assert bench_main(["--controllers", "ibvs,pbvs", "--backend", "serial", "--out", str(out), "--no-figures",
                       "--quiet"]) == 0
    elapsed = time.perf_counter() - t0
    job = json.loads((out / "main_job.json").read_text())
    assert job["suites"] == [[TINY.key, "."], [TINY.key, "arm"]]
    halves = [json.loads((out / sub / "timing.json").read_text()) for sub in (".", "arm")]
    assert 0 < sum(h["run_s"] for h in halves) <= job["wall_s"] <= elapsed
    capsys.readouterr()
    assert main([str(out)]) == 0
    text = capsys.readouterr().out
    assert text.count("| `pbvs` | 2 |") == 2 and f"{job['wall_s']:.1f} s" in text
    assert main([str(out / "arm")]) == 0 and "| `ibvs` | 2 |" in capsys.readouterr().out


def test_two_named_halves_give_two_tables(tmp_path):
    half = {"run_s": 1.0, "figures_s": 0.5, "episodes": 4, "cpus": 2, "load_1min_start": 1.0, "load_1min_end": 2.0,
            "agents": {"ibvs": {"episodes": 2, "episode_s_sum": 0.2}, "pbvs": {"episodes": 2, "episode_s_sum": 0.6}}}
    (tmp_path / "arm").mkdir()
    for sub in (".", "arm"):
        (tmp_path / sub / "timing.json").write_text(json.dumps(half))
    (tmp_path / "main_job.json").write_text(json.dumps({"wall_s": 3.25, "suites": [["default@v2", "."], ["arm@v3", "arm"]],
                                                        "cpus": 2, "load_1min_start": 1.0, "load_1min_end": 2.0}))
    text = main_job_tables(str(tmp_path))
    assert "**default@v2** (`OUT/`)" in text and "**arm@v3** (`OUT/arm/`)" in text
    assert text.count("| `pbvs` | 2 | 0.6 | 60.0 |") == 2  # slowest first, 200 * 0.6 / 2
    assert "3.2 s" in text or "3.3 s" in text


def test_a_folder_without_timing_is_an_error(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "cannot read" in capsys.readouterr().err
    with pytest.raises(ValueError, match="main_job.json"):
        main_job_tables(str(tmp_path))


def test_figure_trajectories_from_worker_processes_equal_the_serial_ones():
    """The figures' re-runs on two spawn workers give the serial re-runs' trajectories, bit for bit, in the agents' order."""
    from benchmarks.run.agents import resolve_controllers
    from benchmarks.run.runner import record_trajectories

    specs = resolve_controllers(["ibvs", "pbvs", "planned-ibvs"])
    picks = {"ibvs": [0, 1], "pbvs": [1], "planned-ibvs": [0]}
    serial = record_trajectories(specs, picks, TINY, 2, 0)
    pooled = record_trajectories(specs, picks, TINY, 2, 0, workers=2)
    assert list(pooled) == list(serial) == ["ibvs", "pbvs", "planned-ibvs"]
    for name, by_index in serial.items():
        assert sorted(pooled[name]) == sorted(by_index) == picks[name]
        for i, traj in by_index.items():
            for key, value in traj.items():
                assert np.array_equal(np.asarray(pooled[name][i][key]), np.asarray(value)), (name, i, key)
