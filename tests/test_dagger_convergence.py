"""DAgger to convergence and the best checkpoint: ``vs-train --patience`` and ``--keep-best``.

Oracles: the run's own ``eval.csv`` (written from the benchmark runner's outcomes) ranked here with
numpy, independently of :class:`~controllers.learning.imitation.BestScore`; the benchmark runner
re-run on the shipped ``policy.zip``; the saved checkpoints' weights, loaded by SB3.
"""

import csv
import json

import numpy as np
import pytest


def _best_index(rows):
    """Index of the best row: the most successes, then the smallest median final error (first one on a tie)."""
    succ = np.array([float(r["success_rate"]) for r in rows])
    err = np.array([float(r["final_error_px_median"]) for r in rows])
    order = np.lexsort((np.arange(len(rows)), err, -succ))  # last key first: success down, error up, earliest
    return int(order[0])


def test_best_score_ranks_success_first_then_error_and_counts_stale_evaluations():
    from controllers.learning.imitation import BestScore

    rng = np.random.default_rng(3)
    rows = [{"success_rate": float(s), "final_error_px_median": float(e)}
            for s, e in zip(rng.integers(0, 4, 40) / 4, rng.uniform(0.1, 9, 40))]
    tracker = BestScore(patience=3)
    for n, row in enumerate(rows, 1):
        tracker.update(row)
        k = _best_index(rows[:n])
        assert tracker.best == rows[k] and tracker.stale == n - 1 - k
        assert tracker.exhausted == (n - 1 - k >= 3)
    assert not BestScore(0).exhausted
    nan_first = BestScore()
    nan_first.update({"success_rate": 0.0, "final_error_px_median": float("nan")})
    assert nan_first.update({"success_rate": 0.0, "final_error_px_median": 500.0})  # a finite error beats none
    with pytest.raises(ValueError, match="patience"):
        BestScore(-1)


def test_patience_and_keep_best_need_evaluations(tmp_path):
    from benchmarks.train import main

    for extra in (["--patience", "2"], ["--keep-best"], ["--patience", "-1", "--eval-every", "1"]):
        with pytest.raises(SystemExit) as exc:
            main(["--algo", "bc", "--vector", "2", "--out", str(tmp_path / "x"), "--quiet", *extra])
        assert exc.value.code == 2


def test_dagger_stops_after_patience_flat_rounds_and_ships_the_best_round(tmp_path):
    import torch
    from stable_baselines3 import PPO

    from benchmarks.train import evaluate_policy_file, main

    out = tmp_path / "bc"
    patience, rounds = 2, 12
    assert main(["--algo", "bc", "--vector", "4", "--dagger-rounds", str(rounds), "--bc-decisions", "3", "--bc-epochs", "1",
                 "--eval-every", "1", "--eval-episodes", "2", "--eval-backend", "vector", "--patience", str(patience),
                 "--keep-best", "--out", str(out), "--quiet"]) == 0
    with open(out / "eval.csv") as f:
        rows = list(csv.DictReader(f))
    meta = json.loads((out / "train_meta.json").read_text())
    ranked = rows[1:]  # the untrained weights (step 0) are no candidate
    k = _best_index(ranked)
    flat = len(ranked) - 1 - k
    if meta["stopped_by"] == "patience":
        assert flat == patience
    else:  # every round ran without exhausting the patience
        assert meta["stopped_by"] == "dagger_rounds" and len(ranked) == rounds + 1 and flat < patience
    best = ranked[k]
    assert meta["best_eval"]["steps"] == int(best["steps"]) and meta["policy_is"] == "best"
    ck = out / "checkpoints" / f"step_{int(best['steps']):09d}.zip"
    got = PPO.load(out / "policy.zip", device="cpu").policy.state_dict()
    for name, value in PPO.load(ck, device="cpu").policy.state_dict().items():
        assert torch.equal(got[name], value), name
    last = PPO.load(out / "last_policy.zip", device="cpu").policy.state_dict()
    final_ck = out / "checkpoints" / f"step_{int(rows[-1]['steps']):09d}.zip"
    for name, value in PPO.load(final_ck, device="cpu").policy.state_dict().items():
        assert torch.equal(last[name], value), name
    # The shipped file scores what its evaluation recorded (runner re-run on it).
    again = evaluate_policy_file(str(out / "policy.zip"), str(tmp_path / "again"), 2, backend="vector")
    assert again["success_rate"] == float(best["success_rate"])
    assert again["final_error_px_median"] == pytest.approx(float(best["final_error_px_median"]), rel=1e-9)


def test_learning_report_scores_a_kept_best_run_on_its_held_out_default_episodes(tmp_path):
    """The report's held-out figure is the runner's outcome on the default episodes the checkpoint choice did not see."""
    import shutil

    from benchmarks.report import learning as learning_report
    from benchmarks.run.agents import ControllerSpec
    from benchmarks.run.runner import run_benchmark
    from benchmarks.run.suites import get_suite
    from benchmarks.train import main

    out = tmp_path / "train"
    assert main(["--algo", "bc", "--vector", "4", "--dagger-rounds", "1", "--bc-decisions", "3", "--bc-epochs", "1",
                 "--eval-every", "1", "--eval-episodes", "2", "--eval-backend", "vector", "--keep-best",
                 "--out", str(out), "--quiet"]) == 0
    runs = tmp_path / "runs"
    shutil.copytree(out, runs / "bc-dagger_s0", ignore=shutil.ignore_patterns("eval", "checkpoints"))
    assert learning_report.main(["--runs", str(runs), "--episodes", "4", "--backend", "vector"]) == 0
    rec = json.loads((runs / "summary.json").read_text())["runs"]["bc-dagger_s0"]
    assert set(rec["suites"]) == {"default", "large", "calibration"}  # an imitation run also runs calibration
    spec = ControllerSpec("direct", "policy", {}, str(runs / "bc-dagger_s0" / "policy.zip"))
    rows = run_benchmark(get_suite("default"), [spec], str(tmp_path / "direct"), 4, seed=0, backend="serial", progress=False)
    held = rec["suites"]["default"]["held_out"]
    assert held["first_episode"] == 2 and held["n"] == 2
    assert held["successes"] == sum(r["success"] == "true" for r in rows[2:])
    assert "held out (episodes 2+)" in (runs / "summary.md").read_text()
